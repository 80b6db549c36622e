"""Serve ``app.ipynb`` with Voila (``avpviz app``)."""

from __future__ import annotations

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


def voila_command(notebook: Path, port: int = 8866, open_browser: bool = False) -> list[str]:
    """The Voila command line that serves the notebook standalone on ``port``."""
    cmd = [
        sys.executable,
        "-m",
        "voila",
        str(notebook),
        f"--port={port}",
        "--Voila.ip=127.0.0.1",
        # Tracebacks stay in the server log; the page shows the app's own messages.
        "--show_tracebacks=False",
    ]
    if not open_browser:
        cmd.append("--no-browser")
    return cmd


def main(args) -> int:
    """Entry point of ``avpviz app``: blocks until Voila stops."""
    notebook = find_notebook()
    if not 0 < args.port < 65536:
        raise AVPDataError(f"port must be 1-65535, not {args.port}", "app")
    cmd = voila_command(notebook, args.port, open_browser=not args.no_browser)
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
