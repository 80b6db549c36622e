"""``avpviz app``'s server: the Voila command line and the kernel-websocket fix."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from avpviz import cli, serve

pytest.importorskip("jupyter_server")


def test_voila_command_preheats_one_kernel_by_default():
    cmd = serve.voila_command(Path("app.ipynb"), port=9000)
    assert cmd[1:3] == ["-m", "avpviz.serve"]  # Voila with the websocket fix
    assert "--port=9000" in cmd and "--no-browser" in cmd
    assert "--preheat_kernel=True" in cmd and "--pool_size=1" in cmd
    # closed tabs leave kernels behind (voila#1458): the disconnected ones are culled
    assert "--MappingKernelManager.cull_idle_timeout=120" in cmd


def test_voila_command_without_preheat_keeps_no_kernel_ready():
    cmd = serve.voila_command(Path("app.ipynb"), preheat=False, open_browser=True)
    assert not any("preheat" in c or "pool_size" in c for c in cmd)
    assert "--no-browser" not in cmd


def test_app_parser_has_no_preheat_switch():
    args = cli.build_parser().parse_args(["app", "--no-preheat", "--port", "9001"])
    assert args.no_preheat and args.port == 9001


def test_kernel_websocket_sets_nodelay_before_opening(monkeypatch):
    from jupyter_server.services.kernels.websocket import KernelWebsocketHandler

    calls = []

    async def original_open(self, kernel_id):
        calls.append(("open", kernel_id))

    monkeypatch.setattr(KernelWebsocketHandler, "open", original_open)
    assert serve.nodelay_kernel_websockets()
    assert serve.nodelay_kernel_websockets()  # a second call does not wrap twice

    class Handler:
        def set_nodelay(self, value):
            calls.append(("nodelay", value))

    asyncio.run(KernelWebsocketHandler.open(Handler(), "k1"))
    assert calls == [("nodelay", True), ("open", "k1")]


def test_server_extension_points_at_this_module():
    assert serve._jupyter_server_extension_points() == [{"module": "avpviz.serve"}]


@pytest.mark.parametrize(("configured", "expected"), [(0, serve.CULL_IDLE_S), (900, 900)])
def test_server_extension_culls_orphan_kernels_unless_configured(configured, expected):
    import logging
    import types

    km = types.SimpleNamespace(cull_idle_timeout=configured, cull_interval=300)
    app = types.SimpleNamespace(kernel_manager=km, log=logging.getLogger("test"))
    serve._load_jupyter_server_extension(app)
    assert km.cull_idle_timeout == expected
    assert km.cull_interval == (serve.CULL_INTERVAL_S if configured == 0 else 300)


@pytest.mark.parametrize(("limit", "preheated"), [(1 * 1024**3, False), (8 * 1024**3, True)])
def test_app_keeps_no_ready_kernel_on_a_small_machine(monkeypatch, capsys, limit, preheated):
    started = []

    class Proc:
        def wait(self, timeout=None):
            return 0

    monkeypatch.setattr(serve, "memory_limit", lambda: limit)
    monkeypatch.setattr(serve.signal, "signal", lambda *_: None)  # keep pytest's handler
    monkeypatch.setattr(serve.subprocess, "Popen", lambda cmd, cwd: started.append(cmd) or Proc())
    assert cli.main(["app", "--no-browser", "--port", "9002"]) == 0
    (cmd,) = started
    assert ("--preheat_kernel=True" in cmd) is preheated
    assert ("no preheated kernel" in capsys.readouterr().err) is not preheated
