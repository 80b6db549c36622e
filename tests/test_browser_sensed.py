"""The Behaviour panel's sensed-log section in a real browser (Voila + playwright).

Uploads a simulated sensed log (two files on separate clocks, gyroscope in deg/s,
known truth: Cf 40 / Cr 60 N/rad, 0.12 s delay), fits it and checks the held-out
table, the unit finding and the chart appear; then a broken file shows one line
and leaves the table as it was.
"""

from __future__ import annotations

import dataclasses
import re

import pytest

playwright_sync = pytest.importorskip("playwright.sync_api")

from browser import ARTIFACTS, launch_or_skip, serve  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.slow]

TIMEOUT = 120_000  # ms; a cold kernel on a busy 2-core machine
PORT = 8873


def test_sensed_log_upload_fit_and_table(tmp_path):
    from avpviz import sensed, vehicle

    truth = dataclasses.replace(vehicle.QCAR_PHYSICAL, Cf=40.0, Cr=60.0)
    paths = []
    for name, frame in sensed.simulate_sensed(truth, duration=60, seed=5, yaw_unit="deg/s").items():
        frame.to_csv(tmp_path / name, index=False)
        paths.append(str(tmp_path / name))
    ARTIFACTS.mkdir(exist_ok=True)
    with playwright_sync.sync_playwright() as pw:
        browser = launch_or_skip(pw)
        try:
            with serve(port=PORT) as url:
                page = browser.new_page(viewport={"width": 1280, "height": 2400})
                page.set_default_timeout(TIMEOUT)
                page.goto(url, timeout=TIMEOUT)
                page.wait_for_selector(".avp-sensed .avp-sensed-upload input[type=file]")
                page.locator(".avp-sensed-upload input[type=file]").set_input_files(paths)
                page.wait_for_function(
                    "document.querySelector('.avp-sensed-map textarea').value"
                    ".includes('yaw_rate=gz')"
                )
                page.locator(".avp-sensed-fit button, button.avp-sensed-fit").first.click()
                page.wait_for_selector(".avp-sensed-table")
                table = page.locator(".avp-sensed-table").inner_text()
                for model in ("textbook (fitted)", "paper (eq. 15)", "kinematic", "previous"):
                    assert model in table
                summary = page.locator(".avp-sensed-summary").inner_text()
                assert "yaw rate looks like deg/s" in summary
                delay = float(re.search(r"delay ([0-9.]+) \+/-", summary).group(1))
                assert abs(delay - 0.12) < 0.02
                page.wait_for_selector(".avp-sensed-chart svg.marks")
                page.locator(".avp-sensed").screenshot(path=str(ARTIFACTS / "sensed-fit.png"))
                # a broken file: one line, the table stays
                bad = tmp_path / "broken.csv"
                bad.write_text("")
                page.locator(".avp-sensed-upload input[type=file]").set_input_files(str(bad))
                page.wait_for_selector(".avp-sensed .avp-error-text")
                assert (
                    page.locator(".avp-sensed .avp-error-text").inner_text()
                    == "broken.csv: file is empty"
                )
                assert page.locator(".avp-sensed-table").inner_text() == table
                assert "Traceback" not in page.content()
        finally:
            browser.close()
