"""Helpers for the browser tests and benchmarks: serve the app, drive Chromium.

Chromium: Debian's ``/usr/bin/chromium`` when present (this machine and CI),
else playwright's own browser (``python -m playwright install chromium`` on a
user's machine). Tests skip when neither is available.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "test-artifacts"

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]


def chromium_path() -> str | None:
    """Debian's Chromium, if installed."""
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url: str, timeout: float = 60.0, proc=None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}")
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status < 500:
                    return
        except urllib.error.HTTPError as exc:  # an answer all the same (e.g. 404, 403)
            if exc.code < 500:
                return
            time.sleep(0.2)
        except OSError:
            time.sleep(0.2)
    raise TimeoutError(f"{url} did not answer within {timeout} s")


@contextlib.contextmanager
def serve(
    notebook: Path | None = None,
    port: int | None = None,
    env: dict | None = None,
    args: tuple[str, ...] = (),
):
    """Run ``avpviz app [args]`` (Voila standalone) on a free port; yield the base URL."""
    port = port or int(os.environ.get("AVPVIZ_TEST_PORT") or 0) or free_port()
    run_env = {**os.environ, **(env or {})}
    if notebook is not None:
        run_env["AVPVIZ_APP"] = str(notebook)
    log = (ARTIFACTS / f"voila-{port}.log").open("w") if ARTIFACTS.is_dir() else subprocess.DEVNULL
    proc = subprocess.Popen(
        [sys.executable, "-m", "avpviz.cli", "app", "--port", str(port), "--no-browser", *args],
        cwd=REPO,
        env=run_env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,  # so teardown can end Voila and its kernels together
    )
    url = f"http://127.0.0.1:{port}/"
    try:
        # /api answers once the server listens; GET / would render a page (a kernel and a
        # whole notebook run that no test asked for)
        wait_http(url + "api", proc=proc)
        yield url
    finally:
        stop_group(proc)


def stop_group(proc, timeout: float = 10.0) -> None:
    """End a server started with ``start_new_session``, and its children: TERM, then KILL."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def launch(playwright):
    """A headless Chromium through playwright."""
    path = chromium_path()
    if path:
        return playwright.chromium.launch(executable_path=path, args=CHROMIUM_FLAGS)
    return playwright.chromium.launch(args=CHROMIUM_FLAGS)


def launch_or_skip(playwright):
    """:func:`launch`, or skip the calling test module when no browser can start here."""
    import pytest

    try:
        return launch(playwright)
    except Exception as exc:  # no browser on this machine
        pytest.skip(f"no Chromium for playwright ({chromium_path() or 'not installed'}): {exc}")


def server_pid(url: str) -> int:
    """The ``avpviz app`` process serving ``url`` (its process group holds Voila and kernels)."""
    port = url.rstrip("/").rsplit(":", 1)[1]
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                cmd = (proc / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"avpviz.cli" in cmd and b"app" in cmd and port.encode() in cmd:
                return int(proc.name)
    raise LookupError(url)


#: The page is ready: every panel present, no lazy panel's placeholder (``avp-lazy``,
#: see :class:`avpviz.ui.panel.LazyGate`) left on screen, every chart's SVG drawn.
ALL_DRAWN_JS = """
() => {
  const charts = document.querySelectorAll('.avp-chart').length;
  const waiting = [...document.querySelectorAll('.avp-lazy')].some(
    (el) => el.getClientRects().length > 0);
  return document.querySelector('.avp-export') !== null && !waiting && charts >= 8
    && document.querySelectorAll('.avp-chart svg.marks').length === charts;
}
"""

#: The first screen is drawn: the Data panel is there and nothing inside the window
#: waits (no lazy placeholder, every chart in view has its SVG). Panels below the window
#: draw when scrolled near (avpviz.ui.panel.LazyGate).
FIRST_SCREEN_JS = """
() => {
  const inView = (el) => {
    const r = el.getBoundingClientRect();
    return r.height > 0 && r.bottom > 0 && r.top < window.innerHeight;
  };
  if (!document.querySelector('.avp-audit')) return false;
  if ([...document.querySelectorAll('.avp-lazy')].some(inView)) return false;
  return [...document.querySelectorAll('.avp-chart')].filter(inView).every(
    (el) => el.querySelector('svg.marks') !== null);
}
"""

# One poll of reveal_panels: bring the first placeholder still on screen into view (its
# IntersectionObserver then asks the kernel to draw the panel; drawn, it is hidden), and
# say whether everything is drawn. A placeholder is scrolled to once, not on every poll.
_REVEAL_JS = (
    """
() => {
  const gate = [...document.querySelectorAll('.avp-lazy')].find(
    (el) => el.getClientRects().length > 0);
  if (gate) {
    if (window.__avpRevealing !== gate) {
      window.__avpRevealing = gate;
      gate.scrollIntoView({ block: 'center' });
    }
    return false;
  }
  return ("""
    + ALL_DRAWN_JS.strip()
    + """)();
}
"""
)


def reveal_panels(page, timeout: float = 180_000, polling: float = 50) -> None:
    """Scroll each lazy panel's placeholder into view in turn; wait until all is drawn.

    Page-ready for the tests and benchmarks: the app's panels draw their
    charts when shown, so "ready" means everything drawn after revealing.
    Scrolls back to the top of the page at the end.

    Parameters
    ----------
    page : playwright Page
    timeout : float
        [ms] for the whole page.
    polling : float
        [ms] between checks.
    """
    page.wait_for_function(_REVEAL_JS, timeout=timeout, polling=polling)
    page.evaluate(
        "() => { const top = document.querySelector('.avp-sharebar, .avp-panel');"
        " if (top) top.scrollIntoView({ block: 'start' }); }"
    )


def open_app_page(browser, url: str, timeout: float):
    """The app's page in a tall viewport (a whole panel fits: Voila scrolls an inner
    container), opened and with every lazy panel drawn."""
    page = browser.new_page(viewport={"width": 1280, "height": 2400})
    page.set_default_timeout(timeout)
    page.goto(url, timeout=timeout)
    page.wait_for_selector(".avp-export", timeout=timeout)
    reveal_panels(page, timeout=timeout)
    return page


def set_threshold(page, value: float) -> None:
    """Type T into the slider's number box and wait for the readout to show it."""
    box = page.locator(".avp-threshold .avp-t-input")  # the slider's number box (0.001 steps)
    box.click()
    box.fill(f"{value}")
    box.press("Enter")
    page.wait_for_function(
        f"document.querySelector('.avp-fpfn').innerText.includes('T = {value:.3f}')"
    )
