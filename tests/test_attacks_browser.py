"""No silent page (avpviz issue 27): a kernel killed while its page connects is announced.

In the issue, 7 of 11 pages whose kernel died within about 0.3 s of the page
completing showed nothing for 60 s. Here the page's kernel is killed the moment
its page has completed, repeatedly, and each page must show the notice
(``avp-disconnected``) within 2 s. One server for the module, as in
tests/test_launch_browser.py; 127.0.0.1 only.
"""

from __future__ import annotations

import os
import signal
import time

import pytest

playwright_sync = pytest.importorskip("playwright.sync_api")

from browser import stop_group, wait_http  # noqa: E402
from test_attacks import TOKEN, _notebook, _port, _start, _tree  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timing]

NOTICE_S = 2.0
ROUNDS = 4


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("silent")
    token_file = folder / "token"
    token_file.write_text(TOKEN)
    port = _port(3)
    proc = _start(_notebook(folder), port, folder / "server.log", "--pool", "1", token_file=token_file)  # fmt: skip
    url = f"http://127.0.0.1:{port}/"
    try:
        wait_http(url, timeout=120, proc=proc)
        yield url, proc
    finally:
        stop_group(proc)


def _kernel_pid(server_pid: int, kernel_id: str) -> int:
    for pid in _tree(server_pid):
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read()
        except OSError:
            continue
        if b"ipykernel" in cmd and kernel_id.encode() in cmd:
            return pid
    raise LookupError(kernel_id)


def test_a_kernel_killed_while_its_page_connects_is_announced_within_2_s(server, browser):
    url, proc = server
    delays = []
    for _ in range(ROUNDS):
        page = browser.new_page()
        page.set_default_timeout(60_000)
        page.goto(f"{url}?token={TOKEN}", wait_until="commit", timeout=60_000)
        # the kernel id is in the page's head, before the page completes
        page.wait_for_selector("#jupyter-config-data", state="attached")
        kernel_id = page.evaluate(
            "JSON.parse(document.getElementById('jupyter-config-data').textContent).kernelId"
        )
        pid = _kernel_pid(proc.pid, kernel_id)
        page.wait_for_function("window.avpPageComplete === true", polling=20)
        os.kill(pid, signal.SIGKILL)  # as an OOM kill would, while the page connects
        t0 = time.monotonic()
        page.wait_for_selector(".avp-disconnected", state="visible", timeout=NOTICE_S * 1000 + 500)
        delays.append(time.monotonic() - t0)
        assert "session was interrupted" in page.locator(".avp-disconnected").inner_text()
        page.close()
    print(f"notice after {', '.join(f'{d:.2f}' for d in delays)} s")
    assert max(delays) <= NOTICE_S, delays
