"""In the browser: the per-scenario table follows the slider and the verdict is on the page."""

from __future__ import annotations

import os

import pytest

playwright_sync = pytest.importorskip("playwright.sync_api")

from browser import ARTIFACTS, launch_or_skip, open_app_page, serve, set_threshold  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.slow]

TIMEOUT = 120_000  # ms


@pytest.fixture(scope="module")
def page():
    ARTIFACTS.mkdir(exist_ok=True)
    port = int(os.environ.get("AVPVIZ_TEST_PORT", "0")) or None
    with playwright_sync.sync_playwright() as pw:
        browser = launch_or_skip(pw)
        with serve(port=port) as url:
            yield open_app_page(browser, url, TIMEOUT)
        browser.close()


def test_scenarios_follow_the_slider_and_the_verdict_is_shown(page):
    page.wait_for_selector(".avp-scenarios table", timeout=TIMEOUT)
    seen = []
    for T in (0.1, 0.9):
        set_threshold(page, T)
        shown = page.locator(".avp-scenarios").first.inner_text()
        assert shown.index("laser on a moving car") < shown.index("normal driving")
        seen.append(shown)
    assert seen[0] != seen[1]
    verdict = page.locator(".avp-verdict").first.inner_text()
    assert "Verdict." in verdict
    page.locator(".avp-panel").nth(3).screenshot(path=str(ARTIFACTS / "21-scenarios.png"))
