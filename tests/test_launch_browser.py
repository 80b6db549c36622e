"""``avpviz app`` under stress in a real browser: pages that say when they are cut off,
the kernel bound, the security checks that held.

A small notebook (a slider and a label; a cell that ends its kernel when the page's
query asks for it) stands in for the app so each server starts in seconds; the
watcher and the guards do not depend on what the page shows. Three servers: the
module's ``plain`` one (pool 0) for every test that leaves it usable, the kernel-limit
one, and the token one, which the last check stops with a page open.

The notices are bounded by ``$AVPVIZ_NOTICE_BOUND_S`` (default 10 s: the suite runs
on two busy cores; the check is against the 60 s silence a cut-off page used to
keep); ``benchmarks/bench_notice.py`` runs the same tests alone with 2 s, the bound
the user is promised.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import os
import signal
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

playwright_sync = pytest.importorskip("playwright.sync_api")

from browser import ARTIFACTS, serve, server_pid  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.slow]

TIMEOUT = 60_000  # ms: a kernel start on a busy 2-core machine
#: [s] from the cut to the notice on screen: 2 s alone (benchmarks/bench_notice.py);
#: in the suite, beside another worker on two cores, a loose bound far from 60 s.
NOTICE_S = float(os.environ.get("AVPVIZ_NOTICE_BOUND_S") or 10.0)
#: [ms] how long a test waits for it: 10 s past the bound, so a late notice is measured
#: (and printed) rather than only missed.
NOTICE_WAIT_MS = (NOTICE_S + 10.0) * 1000

CELL = """\
import ipywidgets as w
s = w.IntSlider(description="x", value=1)
out = w.Label("1")
out.add_class("avp-echo")
s.observe(lambda ch: setattr(out, "value", str(ch["new"])), "value")
w.VBox([s, out])
"""
#: With ``?avp_die=1`` the kernel dies in the middle of the notebook, as an
#: out-of-memory kill would; the last cell's output then never reaches the page.
DIE = "avp_die=1"
DIE_CELL = f"""\
import os, time
if {DIE!r} in os.environ.get("QUERY_STRING", ""):
    time.sleep(1)
    os._exit(1)
"""
LAST_CELL = "print('rendered to the end')"


@pytest.fixture(scope="module")
def notebook(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("nb") / "one.ipynb"
    nb = {
        "cells": [
            {
                "cell_type": "code",
                "metadata": {},
                "source": c,
                "outputs": [],
                "execution_count": None,
            }
            for c in (CELL, DIE_CELL, LAST_CELL)
        ],
        "metadata": {
            "kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}
        },
        "nbformat": 4,
        "nbformat_minor": 5,
    }
    path.write_text(json.dumps(nb))
    return path


def _ppid(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[1])


def _kernel_id(page) -> str:
    return page.evaluate(
        "JSON.parse(document.getElementById('jupyter-config-data').textContent).kernelId"
    )


def _kernel_pids(server_pid: int, kernel_id: str = "") -> list[int]:
    """ipykernel processes descended from the server (kernels run in their own session),
    only ``kernel_id``'s when given (other pages of the server have theirs)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes()
            if b"ipykernel" not in cmd or kernel_id.encode() not in cmd:
                continue
            pid = parent = int(proc.name)
            while parent > 1 and parent != server_pid:
                parent = _ppid(parent)
        except (OSError, ValueError):
            continue
        if parent == server_pid:
            pids.append(pid)
    return pids


def _open(browser, url):
    page = browser.new_page()
    page.set_default_timeout(TIMEOUT)
    page.goto(url, timeout=TIMEOUT)
    page.wait_for_selector(".avp-echo", timeout=TIMEOUT)
    page.wait_for_function("window.avpPageComplete === true")
    return page


def _slider_echoes(page, value: int) -> None:
    page.locator(".ui-slider-handle, .noUi-handle").first.focus()
    page.keyboard.press("ArrowRight")
    page.wait_for_function(
        f"document.querySelector('.avp-echo').innerText.trim() === '{value}'", timeout=10_000
    )


def _get(url, headers=None):
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=60) as r:
            return r.status, r.headers, r.read().decode()
    except urllib.error.HTTPError as e:
        return e.code, e.headers, e.read().decode()


def test_kernel_limit_answers_server_full_and_security_checks_hold(browser, notebook):
    # One kernel, the page's: the next page request finds the server full.
    with serve(notebook, args=("--pool", "0", "--max-kernels", "1")) as url:
        page = _open(browser, url)
        status, headers, body = _get(url)
        assert status == 503 and headers["Retry-After"] == "15"
        assert 'class="avp-server-full"' in body
        assert len(_kernel_pids(server_pid(url))) == 1  # the refused request started none
        full = browser.new_page()
        full.goto(url)
        assert "The server is full" in full.locator(".avp-server-full").inner_text()
        assert (
            "The one session this server runs is in use"
            in full.locator(".avp-server-full").inner_text()
        )
        full.close()
        # A foreign Host (DNS rebinding) is refused, the page and the kernel API alike.
        kernel_id = _kernel_id(page)
        assert _get(url, {"Host": "evil.example"})[0] == 403
        assert _get(f"{url}api/kernels/{kernel_id}", {"Host": "evil.example"})[0] == 403
        # Anonymous clients cannot start kernels or read the server's files.
        req = urllib.request.Request(f"{url}api/kernels", data=b"{}", method="POST")
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(req, timeout=30)
        assert err.value.code in (403, 404, 405)
        # Malformed template-file paths are not found, not a server error.
        for path in (
            "voila/templates/..%2F..",
            "voila/templates/avpviz/conf.json",
            "voila/templates/avpviz/static/",
        ):
            assert _get(url + path)[0] == 404, path
        for path in (
            "voila/files/pyproject.toml",
            "voila/files/one.ipynb",
            "voila/files/../.git/config",
        ):
            status, _, body = _get(url + path)
            assert status in (403, 404), path
            assert (
                "Traceback" not in body and "/tmp" not in body and str(notebook.parent) not in body
            )
        page.close()


async def _ws_try_execute(ws_url: str, marker: Path) -> list[str]:
    """Send ``kernel_info_request`` then ``execute_request`` over the page's kernel websocket;
    the reply types received within 3 s."""
    import uuid

    from tornado.websocket import websocket_connect

    def msg(msg_type, content):
        return json.dumps(
            {
                "header": {
                    "msg_id": uuid.uuid4().hex,
                    "msg_type": msg_type,
                    "username": "x",
                    "session": uuid.uuid4().hex,
                    "date": "",
                    "version": "5.3",
                },
                "parent_header": {},
                "metadata": {},
                "content": content,
                "channel": "shell",
            }
        )

    ws = await websocket_connect(ws_url)
    await ws.write_message(msg("kernel_info_request", {}))
    code = f"open({str(marker)!r}, 'w').write('ran')"
    await ws.write_message(msg("execute_request", {"code": code, "silent": False}))
    seen = []
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline:
        try:
            raw = await asyncio.wait_for(ws.read_message(), deadline - time.monotonic())
        except TimeoutError:
            break
        if raw is None:
            break
        if isinstance(raw, str):
            seen.append(json.loads(raw)["header"]["msg_type"])
    ws.close()
    return seen


@pytest.fixture(scope="module")
def plain(notebook):
    """One ``avpviz app --pool 0`` server for the tests that leave it usable (a kernel
    killed or dying is that page's; the next page gets a kernel of its own)."""
    with serve(notebook, args=("--pool", "0")) as url:
        yield url


def test_kernel_websocket_refuses_code_from_the_client(browser, plain, tmp_path):
    url = plain
    page = _open(browser, url)
    ws_url = url.replace("http", "ws", 1) + f"api/kernels/{_kernel_id(page)}/channels"
    marker = tmp_path / "ran.txt"
    # In a thread: playwright's sync API keeps an event loop running in this one.
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        seen = pool.submit(asyncio.run, _ws_try_execute(ws_url, marker)).result(timeout=30)
    assert "kernel_info_reply" in seen  # the channel works: the refusal is real
    assert "execute_reply" not in seen and not marker.exists()
    page.close()


def test_closing_a_tab_ends_its_kernel_at_once(browser, plain):
    """Voila's shutdown beacon is accepted: the kernel bound frees without waiting for culling."""
    url = plain
    page = _open(browser, url)
    server, kernel_id = server_pid(url), _kernel_id(page)
    assert len(_kernel_pids(server, kernel_id)) == 1
    page.goto("about:blank")  # leaving the page, as a tab closing does
    deadline = time.monotonic() + 10
    while _kernel_pids(server, kernel_id) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _kernel_pids(server, kernel_id) == []


def test_killed_kernel_is_announced_within_the_notice_bound(browser, plain):
    url = plain
    page = _open(browser, url)
    assert "rendered to the end" in page.content()  # what a page cut off never shows
    _slider_echoes(page, 2)
    time.sleep(1.0)  # a healthy page stays quiet
    assert page.locator(".avp-disconnected").count() == 0
    (kernel,) = _kernel_pids(server_pid(url), _kernel_id(page))
    os.kill(kernel, signal.SIGKILL)  # as the kernel OOM killer would
    t0 = time.monotonic()
    page.wait_for_selector(".avp-disconnected", state="visible", timeout=NOTICE_WAIT_MS)
    elapsed = time.monotonic() - t0
    page.screenshot(path=str(ARTIFACTS / "serve-kernel-killed.png"))
    box = page.locator(".avp-disconnected")
    assert "session was interrupted" in box.inner_text()
    assert "kernel stopped" in box.inner_text()
    print(f"kernel killed -> notice after {elapsed:.2f} s (bound {NOTICE_S:g} s)")
    assert elapsed <= NOTICE_S, elapsed
    # The reload control reloads this address, query included, into a working page.
    page.goto(url + "?lesson=threshold", timeout=TIMEOUT)
    page.wait_for_selector(".avp-echo", timeout=TIMEOUT)
    assert page.locator(".avp-disconnected").count() == 0
    page.evaluate("window.avpShowDisconnected('test')")
    with page.expect_navigation(timeout=TIMEOUT):
        page.locator(".avp-disconnected .avp-reload").click()
    assert page.url.endswith("?lesson=threshold")
    page.wait_for_selector(".avp-echo", timeout=TIMEOUT)
    assert page.locator(".avp-disconnected").count() == 0
    _slider_echoes(page, 2)
    page.close()


def test_kernel_dying_while_the_page_renders_is_announced(browser, plain):
    """As an out-of-memory kill in the middle of the notebook: the page says so."""
    page = browser.new_page()
    page.set_default_timeout(TIMEOUT)
    page.goto(f"{plain}?{DIE}", timeout=TIMEOUT)
    page.wait_for_selector(".avp-disconnected", state="visible", timeout=TIMEOUT)
    page.screenshot(path=str(ARTIFACTS / "serve-kernel-died-rendering.png"))
    assert "session was interrupted" in page.locator(".avp-disconnected").inner_text()
    assert "rendered to the end" not in page.content()
    page.close()


def test_token_gates_the_page_and_its_server_stopping_is_announced(browser, notebook):
    token = "class-token-123"
    with serve(notebook, args=("--pool", "0"), env={"AVPVIZ_TOKEN": token}) as url:
        status, _, body = _get(url)
        assert status in (401, 403) or "login" in body.lower()
        assert "avp-echo" not in body  # no page, so no kernel, without the token
        status, _, body = _get(f"{url}?token={token}")
        assert status == 200 and "avpPageComplete = true" in body
        # The server stopped with a page open (its terminal closed): the page says so.
        page = _open(browser, f"{url}?token={token}")
        os.killpg(server_pid(url), signal.SIGTERM)
        t0 = time.monotonic()
        page.wait_for_selector(".avp-disconnected", state="visible", timeout=NOTICE_WAIT_MS)
        elapsed = time.monotonic() - t0
        assert "connection to the server was lost" in page.locator(".avp-disconnected").inner_text()
        print(f"server stopped -> notice after {elapsed:.2f} s (bound {NOTICE_S:g} s)")
        assert elapsed <= NOTICE_S, elapsed
        page.screenshot(path=str(ARTIFACTS / "serve-server-stopped.png"))
        page.close()
