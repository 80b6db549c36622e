"""``avpviz app``'s server: command line, memory guard, kernel bound, host checks, template."""

from __future__ import annotations

import asyncio
import json
import logging
import types
from pathlib import Path

import pytest

from avpviz import AVPDataError, cli
from avpviz.server import guards, launch, process

pytest.importorskip("jupyter_server")

GiB = 1024**3


# --------------------------------------------------------------------------- command line


def test_voila_command_preheats_one_kernel_by_default():
    cmd = launch.voila_command(Path("app.ipynb"), launch.ServeOptions(port=9000))
    assert cmd[1:3] == ["-m", "avpviz.server.launch"]  # Voila with the guards and websocket fix
    assert "--port=9000" in cmd and "--no-browser" in cmd
    assert "--Voila.ip=127.0.0.1" in cmd
    assert "--preheat_kernel=True" in cmd and "--pool_size=1" in cmd
    # no TCP port race between concurrent kernel starts
    assert "--KernelManager.transport=ipc" in cmd


def test_voila_reads_the_shared_settings_file_in_every_way_of_serving():
    """One voila.json (package data): avpviz app puts it on Jupyter's config path, and
    binder/postBuild merges the same file into the server's config."""
    from traitlets.config.loader import JSONFileConfigLoader

    env = launch.child_environment(launch.ServeOptions(), base={"JUPYTER_CONFIG_PATH": "/y"})
    assert env["JUPYTER_CONFIG_PATH"].split(":") == [str(launch.CONFIG_DIR), "/y"]
    config = JSONFileConfigLoader("voila.json", path=str(launch.CONFIG_DIR)).load_config()
    # closed tabs leave kernels behind (voila#1458): the disconnected ones are culled
    assert config.MappingKernelManager.cull_idle_timeout == launch.CULL_IDLE_S == 120
    assert config.KernelRestarter.restart_limit == 0  # a dead page kernel is reported, not revived
    assert config.VoilaExecutor.iopub_timeout == launch.IOPUB_TIMEOUT_S == 60
    assert config.VoilaConfiguration.template == launch.TEMPLATE_NAME == "avpviz"
    assert config.VoilaConfiguration.show_tracebacks is False
    post_build = (Path(__file__).parents[1] / "binder" / "postBuild").read_text()
    assert "launch.VOILA_CONFIG" in post_build and "iopub_timeout" not in post_build


def test_windows_keeps_tcp_kernels(monkeypatch):
    notebook = Path("app.ipynb")  # before os.name changes what Path builds
    monkeypatch.setattr(launch.os, "name", "nt")  # ZeroMQ has no IPC transport there
    cmd = launch.voila_command(notebook)
    assert not any("transport" in c or "connection_dir_root" in c for c in cmd)


def test_voila_command_without_pool_keeps_no_kernel_ready():
    cmd = launch.voila_command(Path("app.ipynb"), launch.ServeOptions(pool=0, open_browser=True))
    assert not any("preheat" in c or "pool_size" in c for c in cmd)
    assert "--no-browser" not in cmd


def test_classroom_options_reach_the_command_and_the_token_stays_off_it():
    options = launch.ServeOptions(
        host="0.0.0.0", pool=4, max_kernels=31, allow_hosts=("lab.school",), token="s3cret-class"
    )
    cmd = launch.voila_command(Path("app.ipynb"), options)
    assert "--Voila.ip=0.0.0.0" in cmd and "--pool_size=4" in cmd
    assert not any("s3cret" in c for c in cmd)  # `ps` shows a command line
    env = launch.child_environment(options, base={"JUPYTER_PATH": "/x", "AVPVIZ_TOKEN": "s3"})
    assert not any("s3" in v for v in env.values())  # the token goes through a pipe
    fd = launch.token_pipe("s3cret-class")
    assert launch.read_token_pipe({launch.TOKEN_FD_VARIABLE: str(fd)}) == "s3cret-class"
    assert env["AVPVIZ_MAX_KERNELS"] == "31" and env["AVPVIZ_ALLOW_HOSTS"] == "lab.school"
    assert env["JUPYTER_PATH"].split(":") == [str(launch.TEMPLATE_ROOT), "/x"]
    no_token = launch.child_environment(launch.ServeOptions(), base={"AVPVIZ_TOKEN": "old-token"})
    assert "AVPVIZ_TOKEN" not in no_token


def test_app_parser_takes_the_classroom_switches(tmp_path):
    (tmp_path / "token").write_text("t0ken-abc\n")
    args = cli.build_parser().parse_args(
        ["app", "--host", "0.0.0.0", "--pool", "3", "--max-kernels", "30", "--token-file"]
        + [str(tmp_path / "token"), "--allow-host", "a.example", "--allow-host", "b.example"]
        + ["--no-preheat"]
    )
    assert (args.host, args.pool, args.max_kernels) == ("0.0.0.0", 3, 30)
    assert args.allow_host == ["a.example", "b.example"] and args.no_preheat
    options, _ = launch.options_from_args(args, None)
    assert options.token == "t0ken-abc"


def test_a_token_is_never_taken_from_the_command_line(tmp_path, capsys):
    assert cli.main(["app", "--token", "s3cret-token-42", "--no-browser"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--token shows the token to every user" in err[0]
    assert "s3cret" not in err[0]
    (tmp_path / "empty").write_text("\n")
    for path, why in ((tmp_path / "empty", "the file is empty"), (tmp_path / "no", "cannot read")):
        with pytest.raises(AVPDataError, match=f"^--token-file {path}: {why}"):
            launch.read_token_file(path)


def test_a_busy_port_is_one_line_and_exit_2(capsys):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert not launch.port_free("127.0.0.1", port)
        assert cli.main(["app", "--port", str(port), "--no-browser"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (
        f"avpviz app: port {port} on 127.0.0.1 is in use (another server?): "
        "stop it or choose another --port"
    )
    assert launch.port_free("127.0.0.1", port)
    cmd = launch.voila_command(Path("app.ipynb"), launch.ServeOptions(port=port))
    assert "--Voila.port_retries=0" in cmd  # no silent move if another takes it meanwhile
    assert launch.served_address(launch.ServeOptions(port=port)) == f"http://127.0.0.1:{port}/"


def test_same_site_pages_of_another_port_start_no_kernel():
    nav = {"Sec-Fetch-Mode": "navigate", "Sec-Fetch-Dest": "document"}
    frame = {"Sec-Fetch-Mode": "navigate", "Sec-Fetch-Dest": "iframe"}
    for site in ("same-site", "cross-site"):
        assert not guards.cross_site_refused({"Sec-Fetch-Site": site, **nav})  # a link
        assert guards.cross_site_refused({"Sec-Fetch-Site": site, **frame})
        assert guards.cross_site_refused({"Sec-Fetch-Site": site, "Sec-Fetch-Mode": "no-cors"})
    assert not guards.cross_site_refused({"Sec-Fetch-Site": "same-origin", **frame})
    assert not guards.cross_site_refused({})


def test_the_query_socket_refuses_browsers_and_other_hosts():
    assert not guards.query_socket_refused({}, "127.0.0.1:8866", ())
    assert guards.query_socket_refused({"Origin": "http://127.0.0.1:9"}, "127.0.0.1:8866", ())
    assert guards.query_socket_refused({}, "evil.example:8866", ())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"port": 0}, "port must be 1-65535, not 0"),
        ({"pool": -1}, "--pool must be 0 or more, not -1"),
        ({"max_kernels": 0}, "--max-kernels must be at least 1, not 0"),
        ({"pool": 3, "max_kernels": 3}, "--pool 3 leaves no kernel for a page"),
        ({"host": "my.host.name"}, "--host must be an IP address"),
        ({"allow_hosts": ("http://x",)}, "--allow-host takes a host name"),
        ({"token": "short"}, "--token must be at least 8 printable characters"),
    ],
)
def test_bad_serve_options_raise_one_specific_error(kwargs, match):
    with pytest.raises(AVPDataError, match=match):
        launch.ServeOptions(**kwargs)


def test_cli_app_bad_option_exits_2_with_one_line(capsys):
    assert cli.main(["app", "--host", "not-an-address", "--no-browser"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--host must be an IP address" in err[0]


def _run_main(monkeypatch, argv, limit):
    started = []

    class Proc:
        def wait(self, timeout=None):
            return 0

    monkeypatch.setattr(process, "memory_limit", lambda: limit)
    monkeypatch.setattr(launch.signal, "signal", lambda *_: None)  # keep pytest's handler
    monkeypatch.setattr(
        launch.subprocess,
        "Popen",
        lambda cmd, cwd, env, **_kw: started.append((cmd, env)) or Proc(),
    )
    assert cli.main(["app", "--no-browser", *argv]) == 0
    (started,) = started
    return started


@pytest.mark.parametrize(("limit", "preheated"), [(1 * GiB, False), (8 * GiB, True)])
def test_app_keeps_no_ready_kernel_on_a_small_machine(monkeypatch, capsys, limit, preheated):
    cmd, env = _run_main(monkeypatch, ["--port", "9002"], limit)
    assert ("--preheat_kernel=True" in cmd) is preheated
    assert ("no preheated kernel" in capsys.readouterr().err) is not preheated
    assert env["AVPVIZ_MAX_KERNELS"] == str(launch.default_max_kernels(limit))


def test_app_bound_follows_the_cgroup_limit_not_the_machine(monkeypatch, tmp_path):
    """A 1 GiB container on a 24 GB machine: one kernel, none preheated."""
    proc, root = _fake_cgroup_v1(tmp_path, {"/": None, "/pod": 1 * GiB})
    real = process.memory_limit
    monkeypatch.setattr(process, "memory_limit", lambda: real(proc, root))
    limit = real(proc, root)
    assert limit == 1 * GiB
    cmd, env = _run_main(monkeypatch, [], limit)
    assert env["AVPVIZ_MAX_KERNELS"] == "1" and "--preheat_kernel=True" not in cmd


# --------------------------------------------------------------------------- memory guard


def _fake_cgroup_v1(tmp_path, limits: dict):
    """/proc/self/cgroup and a v1 memory hierarchy with a limit file per cgroup."""
    root = tmp_path / "cgroup"
    deepest = max(limits, key=len)
    for rel, limit in limits.items():
        d = root / "memory" / rel.lstrip("/")
        d.mkdir(parents=True, exist_ok=True)
        (d / "memory.limit_in_bytes").write_text(
            f"{9223372036854771712 if limit is None else limit}\n"
        )
    proc = tmp_path / "proc-cgroup"
    proc.write_text(f"9:name=systemd:/\n4:memory:{deepest}\n3:cpu,cpuacct:/\n")
    return proc, root


def _fake_cgroup_v2(tmp_path, limits: dict, own: str):
    root = tmp_path / "unified"
    for rel, limit in limits.items():
        d = root / rel.lstrip("/")
        d.mkdir(parents=True, exist_ok=True)
        (d / "memory.max").write_text("max\n" if limit is None else f"{limit}\n")
    proc = tmp_path / "proc-cgroup"
    proc.write_text(f"0::{own}\n")
    return proc, root


def test_cgroup_v1_limit_is_the_process_own_not_the_root(tmp_path):
    proc, root = _fake_cgroup_v1(tmp_path, {"/": None, "/kubepods/pod1": 1 * GiB})
    assert process.cgroup_memory_limit(proc, root) == 1 * GiB


def test_cgroup_v2_limit_of_a_parent_binds_the_child(tmp_path):
    limits = {"/": None, "/user.slice": 3 * GiB, "/user.slice/app": None}
    proc, root = _fake_cgroup_v2(tmp_path, limits, own="/user.slice/app")
    assert process.cgroup_memory_limit(proc, root) == 3 * GiB
    limits["/user.slice/app"] = 2 * GiB
    proc, root = _fake_cgroup_v2(tmp_path, limits, own="/user.slice/app")
    assert process.cgroup_memory_limit(proc, root) == 2 * GiB


def test_cgroup_namespace_root_is_read(tmp_path):
    proc, root = _fake_cgroup_v2(tmp_path, {"/": 1536 * 1024**2}, own="/")
    assert process.cgroup_memory_limit(proc, root) == 1536 * 1024**2


def test_no_cgroup_limit_falls_back_to_ram(tmp_path):
    proc, root = _fake_cgroup_v2(tmp_path, {"/": None, "/a": None}, own="/a")
    assert process.cgroup_memory_limit(proc, root) is None
    assert process.cgroup_memory_limit(tmp_path / "missing", root) is None
    ram = process.memory_limit(tmp_path / "missing", root)
    assert ram is not None and ram > 100 * 1024**2
    # a limit above the machine's RAM binds nothing
    proc, root = _fake_cgroup_v2(tmp_path, {"/": 2**50}, own="/")
    assert process.memory_limit(proc, root) == ram


@pytest.mark.parametrize(
    ("limit", "expected"),
    [
        (None, launch.MAX_KERNELS_CAP),
        (256 * 1024**2, 1),
        (1 * GiB, 1),
        (4 * GiB, 7),
        (64 * GiB, 40),
    ],
)
def test_default_max_kernels_from_memory(limit, expected):
    assert launch.default_max_kernels(limit) == expected


# --------------------------------------------------------------------------- guards


@pytest.mark.parametrize(
    ("host", "ok"),
    [
        ("127.0.0.1:8866", True),
        ("192.168.1.20:8866", True),
        ("[::1]:8866", True),
        ("localhost:8866", True),
        ("LocalHost", True),
        ("teacher-pc:8866", True),  # allow-listed
        ("evil.example:8866", False),  # DNS rebinding arrives under the attacker's name
        ("127.0.0.1.evil.example", False),
        ("", False),
    ],
)
def test_host_header_allow_list(host, ok):
    assert guards.host_allowed(host, ["teacher-pc"]) is ok


@pytest.mark.parametrize(
    ("headers", "refused"),
    [
        ({}, False),  # curl, older browsers
        ({"Sec-Fetch-Site": "same-origin", "Sec-Fetch-Mode": "navigate"}, False),
        ({"Sec-Fetch-Site": "none", "Sec-Fetch-Mode": "navigate"}, False),  # typed URL
        (  # a link from the course page
            {
                "Sec-Fetch-Site": "cross-site",
                "Sec-Fetch-Mode": "navigate",
                "Sec-Fetch-Dest": "document",
            },
            False,
        ),
        (
            {
                "Sec-Fetch-Site": "cross-site",
                "Sec-Fetch-Mode": "no-cors",
                "Sec-Fetch-Dest": "image",
            },
            True,
        ),
        (
            {
                "Sec-Fetch-Site": "cross-site",
                "Sec-Fetch-Mode": "navigate",
                "Sec-Fetch-Dest": "iframe",
            },
            True,
        ),
        (
            {"Sec-Fetch-Site": "cross-site", "Sec-Fetch-Mode": "cors", "Sec-Fetch-Dest": "empty"},
            True,
        ),
    ],
)
def test_cross_site_subrequests_are_refused(headers, refused):
    assert guards.cross_site_refused(headers) is refused


class FakeKernels:
    def __init__(self):
        self.ids = []

    def list_kernel_ids(self):
        return list(self.ids)


def test_kernel_budget_counts_a_rush_before_any_kernel_starts():
    km, budget = FakeKernels(), guards.KernelBudget(2)
    tickets = [budget.admit(km) for _ in range(3)]
    assert tickets[0] and tickets[1] and tickets[2] is None  # the third is refused at once
    budget.claim(tickets[0])
    km.ids.append("k1")  # its kernel now counts instead of the promise
    assert budget.admit(km) is None
    budget.claim(tickets[1])  # the second request gave up before starting a kernel
    budget.claim(tickets[1])  # claiming twice does not free two places
    assert budget.in_use(km) == 1
    assert budget.admit(km) is not None


def test_kernel_budget_lets_a_request_take_a_preheated_kernel_when_full():
    km, budget = FakeKernels(), guards.KernelBudget(2)
    km.ids += ["pool", "page"]
    assert budget.admit(km, pooled=0) is None
    assert budget.admit(km, pooled=1) is not None
    assert budget.room(km, pending=0) == -1  # the refill waits: no kernel past the bound


def test_server_full_page_asks_to_retry_and_starts_nothing():
    page = guards.server_full_page(30)
    assert 'class="avp-server-full"' in page and "All 30 sessions" in page
    assert "The one session this server runs is in use" in guards.server_full_page(1)
    assert 'http-equiv="refresh" content="15"' in page and "avp-reload" in page


# --------------------------------------------------------------------------- template


TEMPLATE = launch.TEMPLATE_ROOT / "voila" / "templates" / "avpviz"


def test_template_loads_nothing_from_outside_the_server():
    for path in TEMPLATE.iterdir():
        text = path.read_text()
        assert "cdn." not in text and 'href="http' not in text and 'src="http' not in text, path
    assert '"base_template": "lab"' in (TEMPLATE / "conf.json").read_text()
    assert 'include "avp_session_watch.html.j2"' in (TEMPLATE / "index.html.j2").read_text()


def test_install_template_copies_it_where_jupyter_server_looks(tmp_path):
    target = launch.install_template(tmp_path)
    assert target == tmp_path / "share/jupyter/voila/templates/avpviz"
    assert sorted(p.name for p in target.iterdir()) == sorted(p.name for p in TEMPLATE.iterdir())


# --------------------------------------------------------------------------- websockets, Binder


def test_kernel_websocket_sets_nodelay_before_opening(monkeypatch):
    from jupyter_server.services.kernels.websocket import KernelWebsocketHandler

    calls = []

    async def original_open(self, kernel_id):
        calls.append(("open", kernel_id))

    monkeypatch.setattr(KernelWebsocketHandler, "open", original_open)
    assert guards.nodelay_kernel_websockets()
    assert guards.nodelay_kernel_websockets()  # a second call does not wrap twice

    class Handler:
        def set_nodelay(self, value):
            calls.append(("nodelay", value))

    asyncio.run(KernelWebsocketHandler.open(Handler(), "k1"))
    assert calls == [("nodelay", True), ("open", "k1")]


def test_server_extension_points_at_this_module():
    assert launch._jupyter_server_extension_points() == [{"module": "avpviz.server.launch"}]


@pytest.mark.parametrize(("configured", "expected"), [(0, launch.CULL_IDLE_S), (900, 900)])
@pytest.mark.slow
def test_server_extension_culls_orphan_kernels_unless_configured(monkeypatch, configured, expected):
    from voila.shutdown_kernel_handler import VoilaShutdownKernelHandler

    monkeypatch.setattr(
        VoilaShutdownKernelHandler,
        "check_xsrf_cookie",
        VoilaShutdownKernelHandler.check_xsrf_cookie,
    )
    km = types.SimpleNamespace(cull_idle_timeout=configured, cull_interval=300)
    app = types.SimpleNamespace(kernel_manager=km, log=logging.getLogger("test"))
    launch._load_jupyter_server_extension(app)
    assert km.cull_idle_timeout == expected
    assert km.cull_interval == (launch.CULL_INTERVAL_S if configured == 0 else 300)


# --------------------------------------------------------------------------- start-up


@pytest.mark.slow
def test_page_kernel_start_does_not_import_xgboost():
    """The app's imports leave xgboost for the first training (about 0.5 s, 20 MB a page)."""
    import subprocess
    import sys

    code = "import sys, avpviz.ui; print('xgboost' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.fixture
def patched(monkeypatch):
    """install_guards on this process's classes, put back after the test."""
    from jupyter_server.base.handlers import JupyterHandler
    from jupyter_server.services.kernels.kernelmanager import AsyncMappingKernelManager
    from jupyter_server.services.kernels.websocket import KernelWebsocketHandler
    from voila.handler import VoilaHandler
    from voila.shutdown_kernel_handler import VoilaShutdownKernelHandler
    from voila.static_file_handler import TemplateStaticFileHandler

    for cls, name in [
        (JupyterHandler, "check_host"),
        (VoilaHandler, "prepare"),
        (VoilaHandler, "on_finish"),
        (TemplateStaticFileHandler, "parse_url_path"),
        (TemplateStaticFileHandler, "get_absolute_path"),
        (VoilaShutdownKernelHandler, "check_xsrf_cookie"),
        (KernelWebsocketHandler, "open"),
        (guards.BoundedKernelManager, "budget"),
    ]:
        monkeypatch.setattr(cls, name, getattr(cls, name))
    return AsyncMappingKernelManager


@pytest.mark.parametrize(("failures", "started"), [(0, True), (1, True), (2, False)])
@pytest.mark.slow
def test_kernel_start_is_retried_once(patched, monkeypatch, failures, started):
    calls = []

    async def flaky_start(self, *args, **kwargs):
        calls.append(kwargs)
        if len(calls) <= failures:
            raise RuntimeError("zmq.error.ZMQError: Address already in use")
        return "k1"

    monkeypatch.setattr(patched, "start_kernel", flaky_start)  # the base class's start
    budget = guards.install_guards(3, [])
    km = guards.BoundedKernelManager()
    if started:
        assert asyncio.run(km.start_kernel(kernel_name="python3")) == "k1"
    else:
        with pytest.raises(RuntimeError, match="Address already in use"):
            asyncio.run(km.start_kernel(kernel_name="python3"))
    assert len(calls) == min(failures, 1) + 1
    assert budget.starting == 0  # counted while starting, not after


def test_voila_is_given_the_bounded_kernel_manager():
    cmd = launch.voila_command(Path("app.ipynb"))
    assert (
        "--VoilaConfiguration.multi_kernel_manager_class="
        "avpviz.server.guards.BoundedKernelManager" in cmd
    )


def test_kernel_budget_refill_waits_when_full(patched):
    budget = guards.install_guards(2, [])
    filled = []

    class Manager:
        kernel_pools_config = {"default": {"pool_size": 1}}

        def __init__(self, ids):
            self._pools = {"app.ipynb": []}
            self.ids = ids

        def list_kernel_ids(self):
            return self.ids

        def fill_if_needed(self, delay=None, notebook_name=None, **kwargs):
            filled.append(notebook_name)

    guards.bound_pool_refill(Manager, budget)

    async def run():
        Manager(["a"]).fill_if_needed(notebook_name="app.ipynb")  # room for one: filled
        Manager(["a", "b"]).fill_if_needed(notebook_name="app.ipynb")  # full: later

    asyncio.run(run())
    assert filled == ["app.ipynb"]


def test_shutdown_beacon_accepted_unless_cross_site(monkeypatch):
    from tornado import web
    from voila.shutdown_kernel_handler import VoilaShutdownKernelHandler

    monkeypatch.setattr(
        VoilaShutdownKernelHandler,
        "check_xsrf_cookie",
        VoilaShutdownKernelHandler.check_xsrf_cookie,
    )
    assert guards.accept_shutdown_beacon()

    def handler(headers):
        return types.SimpleNamespace(request=types.SimpleNamespace(headers=headers))

    VoilaShutdownKernelHandler.check_xsrf_cookie(handler({"Sec-Fetch-Site": "same-origin"}))
    with pytest.raises(web.HTTPError, match="403"):
        VoilaShutdownKernelHandler.check_xsrf_cookie(handler({"Sec-Fetch-Site": "cross-site"}))


# --------------------------------------------------------------------------- forked kernels


def test_voila_command_forks_kernels_on_linux_unless_no_fork(monkeypatch):
    flag = f"--KernelProvisionerFactory.default_provisioner_name={launch.FORK_PROVISIONER}"
    monkeypatch.setattr(launch.sys, "platform", "linux")
    assert flag in launch.voila_command(Path("app.ipynb"))
    assert flag not in launch.voila_command(Path("app.ipynb"), launch.ServeOptions(fork=False))
    for platform in ("win32", "darwin"):  # no fork template there: the ordinary launch
        monkeypatch.setattr(launch.sys, "platform", platform)
        assert flag not in launch.voila_command(Path("app.ipynb"))


def test_app_parser_no_fork_reaches_the_options():
    parser = cli.build_parser()
    args = parser.parse_args(["app", "--no-fork"])
    assert launch.options_from_args(args, 8 * GiB)[0].fork is False
    args = parser.parse_args(["app"])
    assert launch.options_from_args(args, 8 * GiB)[0].fork is True
    assert "--no-fork" in parser._subparsers._group_actions[0].choices["app"].format_help()


def test_the_fork_parent_builds_the_page_ahead_only_for_the_app(tmp_path):
    from avpviz.server import kernel_fork

    assert launch.FORK_WARM_ENV == kernel_fork.WARM_ENV
    assert launch.builds_app_page(launch.find_notebook())  # app.ipynb makes an AppState
    other = tmp_path / "other.ipynb"
    cell = {"cell_type": "code", "metadata": {}, "source": ["x = 1"], "outputs": []}
    other.write_text(json.dumps({"cells": [cell], "metadata": {}, "nbformat": 4}))
    assert not launch.builds_app_page(other)
    broken = tmp_path / "broken.ipynb"
    broken.write_text("{not json")
    assert launch.builds_app_page(broken)  # Voila says what is wrong; the default stays
