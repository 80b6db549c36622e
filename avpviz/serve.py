"""Serve ``app.ipynb`` with Voila (``avpviz app``)."""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
from pathlib import Path

from avpviz.errors import AVPDataError


def find_notebook() -> Path:
    """``app.ipynb``: ``$AVPVIZ_APP``, beside the package (a checkout), or in the current folder."""
    env = os.environ.get("AVPVIZ_APP")
    candidates = [Path(env)] if env else []
    candidates += [Path(__file__).resolve().parents[1] / "app.ipynb", Path.cwd() / "app.ipynb"]
    for path in candidates:
        if path.is_file():
            return path
    raise AVPDataError("app.ipynb not found (run from the avpviz checkout)", "app")


# Kernels no page is connected to are shut down after this long idle [s], checked every
# CULL_INTERVAL_S [s]: a closed Voila tab leaves its kernel (about 300 MB) behind.
CULL_IDLE_S = 120
CULL_INTERVAL_S = 30


# Below this much memory [bytes] `avpviz app` keeps no preheated kernel: the page's kernel
# after training all seven models (about 460 MB), the ready one (about 320 MB) and Voila
# (about 100 MB) would not fit in a 1 GB Binder-sized machine with room to spare.
PREHEAT_MIN_MEMORY = 2 * 1024**3


def memory_limit() -> int | None:
    """The memory this process may use [bytes]: the cgroup limit, else physical RAM.

    None when neither can be read.
    """
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(path).read_text().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < 2**60:  # "max" or a huge number: no limit
            return int(text)
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def nodelay_kernel_websockets() -> bool:
    """Send kernel messages to the browser at once: ``TCP_NODELAY`` on kernel websockets.

    Tornado leaves Nagle's algorithm on for websockets (see
    ``tornado.websocket.WebSocketHandler.set_nodelay``) and Jupyter Server does
    not turn it off. A widget update is several small messages; with Nagle each
    one after the first waits for the browser's delayed ACK (40 ms on Linux), so
    a slider -> kernel -> text round trip measured 50 ms on localhost instead of
    13 ms. Tornado's documented remedy is ``set_nodelay(True)`` once the socket
    is open, which this adds to the kernel websocket handler (Voila's subclasses
    it). Returns False when that handler is not found (other Jupyter Server).
    """
    try:
        from jupyter_server.services.kernels.websocket import KernelWebsocketHandler
    except ImportError:
        return False
    original = KernelWebsocketHandler.open
    if getattr(original, "_avpviz_nodelay", False):
        return True

    @functools.wraps(original)
    async def open(self, *args, **kwargs):
        self.set_nodelay(True)
        return await original(self, *args, **kwargs)

    open._avpviz_nodelay = True
    KernelWebsocketHandler.open = open
    return True


def _jupyter_server_extension_points():
    """The Jupyter Server extension (Binder's postBuild turns it on): the fixes below."""
    return [{"module": "avpviz.serve"}]


def _load_jupyter_server_extension(serverapp) -> None:
    """Both fixes of ``avpviz app`` under Jupyter Server (Binder): no Nagle, culling."""
    if nodelay_kernel_websockets():
        serverapp.log.info("avpviz: kernel websockets send without Nagle delay (TCP_NODELAY)")
    km = serverapp.kernel_manager
    if getattr(km, "cull_idle_timeout", None) == 0:  # an explicit setting is left alone
        km.cull_idle_timeout, km.cull_interval = CULL_IDLE_S, CULL_INTERVAL_S
        serverapp.log.info(
            f"avpviz: kernels with no page connected culled after {CULL_IDLE_S} s idle"
        )


def voila_command(
    notebook: Path, port: int = 8866, open_browser: bool = False, preheat: bool = True
) -> list[str]:
    """The command line that serves the notebook with Voila, standalone, on ``port``.

    It runs this module (Voila with :func:`nodelay_kernel_websockets`). With
    ``preheat``, Voila keeps one kernel that has already run the notebook
    (Voila's preheated-kernel pool), so a page request gets a ready app instead
    of waiting about 6 s for imports, data and charts (benchmarks/README.md); it
    costs one idle kernel (about 320 MB) and is refilled 5 s after each page load.
    """
    cmd = [
        sys.executable,
        "-m",
        "avpviz.serve",
        str(notebook),
        f"--port={port}",
        "--Voila.ip=127.0.0.1",
        # Tracebacks stay in the server log; the page shows the app's own messages.
        "--show_tracebacks=False",
    ]
    # A closed tab leaves its kernel running (about 300 MB): Voila's shutdown beacon is
    # refused for want of an _xsrf cookie (voila-dashboards/voila#1458). Kernels that no
    # page is connected to are shut down after 2 idle minutes; a connected page's never,
    # nor the preheated one.
    cmd += [
        f"--MappingKernelManager.cull_idle_timeout={CULL_IDLE_S}",
        f"--MappingKernelManager.cull_interval={CULL_INTERVAL_S}",
    ]
    if preheat:
        # The refill waits 5 s so it does not compete with the browser drawing the page
        # it just served (two cores).
        cmd += ["--preheat_kernel=True", "--pool_size=1", "--VoilaKernelManager.fill_delay=5"]
    if not open_browser:
        cmd.append("--no-browser")
    return cmd


def main(args) -> int:
    """Entry point of ``avpviz app``: blocks until Voila stops."""
    notebook = find_notebook()
    if not 0 < args.port < 65536:
        raise AVPDataError(f"port must be 1-65535, not {args.port}", "app")
    preheat = not args.no_preheat
    limit = memory_limit()
    if preheat and limit is not None and limit < PREHEAT_MIN_MEMORY:
        preheat = False
        print(
            f"{limit / 2**30:.1f} GiB of memory: no preheated kernel "
            "(each page load runs the notebook, about 6 s)",
            file=sys.stderr,
        )
    cmd = voila_command(notebook, args.port, open_browser=not args.no_browser, preheat=preheat)
    print(f"serving {notebook.name} on http://localhost:{args.port}", file=sys.stderr)
    proc = subprocess.Popen(cmd, cwd=notebook.parent)

    def stop(_signum, _frame):
        raise KeyboardInterrupt

    # Stopping `avpviz app` stops Voila (and Voila its kernels): no orphans.
    signal.signal(signal.SIGTERM, stop)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        return 0


if __name__ == "__main__":  # what voila_command runs
    nodelay_kernel_websockets()
    from voila.app import main as voila_main

    sys.exit(voila_main())
