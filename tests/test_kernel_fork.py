"""Kernels forked from a pre-imported template (``avpviz.server.kernel_fork``, ``avpviz app`` on Linux).

The forked kernel must be the kernel ``python -m ipykernel_launcher -f CONN`` would
be (environment, folder, command line, ``sys.path``, widgets), independent of its
siblings, interruptible and killable through jupyter_client, and gone with the
server; whatever the template cannot do safely falls back to the ordinary launch.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

pytest.importorskip("jupyter_client")
if not sys.platform.startswith("linux"):
    pytest.skip("kernels are forked on Linux only", allow_module_level=True)

from browser import stop_group
from jupyter_client.manager import AsyncKernelManager
from jupyter_client.provisioning.factory import KernelProvisionerFactory

from avpviz.server import kernel_fork, launch, process

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow

#: What the kernel reports about itself, compared between a forked and an ordinary one.
PROBE = """\
import json as _j, os as _o, sys as _s
print(_j.dumps({"env": dict(_o.environ), "cwd": _o.getcwd(), "argv": _s.argv,
  "path": _s.path, "ppid": _o.getppid(), "pid": _o.getpid(),
  "cmdline": open("/proc/self/cmdline").read().split(chr(0))[:-1],
  "targets": sorted(get_ipython().kernel.comm_manager.targets),
  "sid": _o.getsid(0), "orig": _s.orig_argv,
  "debugger": hasattr(get_ipython().kernel, "debugger"),
  "debugpy": _s.modules.get("debugpy") is not None}))
"""


def _gone(pid: int) -> bool:
    try:
        state = process.stat_fields(pid)[0]
    except (OSError, IndexError):
        return True
    return state == "Z"


def _wait_until(predicate, timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return predicate()


@pytest.fixture(scope="module")
def template():
    kernel_fork.register_provisioner()
    handle = kernel_fork.start_template(cwd=str(REPO))
    handle.wait_ready()
    yield handle
    kernel_fork.use_template(None)
    handle.stop()


@pytest.fixture
def forking(template):
    kernel_fork.use_template(template)
    factory = KernelProvisionerFactory.instance()
    before = factory.default_provisioner_name
    factory.default_provisioner_name = kernel_fork.PROVISIONER_NAME
    yield template
    factory.default_provisioner_name = before
    kernel_fork.use_template(None)


class Kernel:
    """A kernel started by jupyter_client, with a client, for one test."""

    def __init__(self, km, kc):
        self.km, self.kc = km, kc

    async def run(self, code: str, timeout: float = 60) -> tuple[str, dict]:
        out: list[str] = []

        def hook(msg):
            if msg["msg_type"] == "stream":
                out.append(msg["content"]["text"])

        reply = await self.kc.execute_interactive(code, output_hook=hook, timeout=timeout)
        return "".join(out), reply["content"]

    async def probe(self) -> dict:
        text, _ = await self.run(PROBE)
        return json.loads(text)


async def _start(folder: Path, env: dict | None = None, cwd: Path | None = None) -> Kernel:
    km = AsyncKernelManager(transport="ipc", ip=str(folder / "k"))
    await km.start_kernel(env=dict(os.environ if env is None else env), cwd=str(cwd or folder))
    kc = km.client()
    kc.start_channels()
    await kc.wait_for_ready(timeout=60)
    return Kernel(km, kc)


async def _stop(kernel: Kernel, now: bool = False) -> None:
    kernel.kc.stop_channels()
    await kernel.km.shutdown_kernel(now=now)


def _run(coro):
    return asyncio.run(coro)


# --------------------------------------------------------------------------- the kernel


def test_forked_kernel_is_the_kernel_the_launcher_would_start(forking, tmp_path, caplog):
    """Same environment, folder, argv, sys.path, widget targets as an ordinary kernel,
    without the debugger no page can reach.

    The ordinary kernel is the provisioner's fallback when it has no template: that
    launch says so in one line (and the kernel works, as the probe shows).
    """
    cwd = tmp_path / "work dir"
    cwd.mkdir()
    env = {**os.environ, "AVPVIZ_TEST_VAR": "forked \u00e9", "QUERY_STRING": "T=0.4"}
    env.pop("HOME_NOT_SET_ANYWHERE", None)

    async def both():
        forked = await _start(tmp_path, env, cwd)
        ordinary_dir = tmp_path / "o"
        ordinary_dir.mkdir()
        kernel_fork.use_template(None)  # the provisioner's fallback: the ordinary launch
        ordinary = await _start(ordinary_dir, env, cwd)
        try:
            assert forked.km.provisioner.forked and not ordinary.km.provisioner.forked
            # ipywidgets is imported in both, as app.ipynb's first cell does
            await forked.run("import ipywidgets")
            await ordinary.run("import ipywidgets")
            return await forked.probe(), await ordinary.probe()
        finally:
            await _stop(forked)
            await _stop(ordinary)

    with caplog.at_level(logging.WARNING):
        f, o = _run(both())
    assert [r.getMessage() for r in caplog.records if "not forked" in r.getMessage()] == [
        "avpviz: kernel not forked (no template process): ordinary launch"
    ]
    assert f["ppid"] == forking.pid and o["ppid"] == os.getpid()
    assert f["sid"] == f["pid"]  # its own session, as start_new_session=True gives
    # everything else as the ordinary launch gives it; only the connection file differs
    # (debugpy, imported by the ordinary kernel only, sets one variable for pydevd)
    assert f["env"] == {k: v for k, v in o["env"].items() if k != "PYDEVD_USE_FRAME_EVAL"}
    assert f["env"]["AVPVIZ_TEST_VAR"] == "forked \u00e9"
    assert f["env"]["JPY_PARENT_PID"] == str(os.getpid())
    assert f["cwd"] == o["cwd"] == str(cwd)
    assert f["path"] == o["path"], (f["path"], o["path"])
    assert f["argv"][0] == o["argv"][0] and f["argv"][1] == "-f"
    assert (
        f["cmdline"][:4] == o["cmdline"][:4] == [sys.executable, "-m", "ipykernel_launcher", "-f"]
    )
    assert f["orig"][:4] == o["orig"][:4] == f["cmdline"][:4]
    assert f["targets"] == o["targets"] == ["jupyter.widget", "jupyter.widget.control"]
    # The one intended difference: no debugger in the forked kernel (Voila lets no
    # debug_request through), where the ordinary launch imports debugpy for one.
    assert (f["debugger"], f["debugpy"]) == (False, False)
    assert (o["debugger"], o["debugpy"]) == (True, True)


def test_two_forked_kernels_are_independent(forking, tmp_path):
    async def go():
        (tmp_path / "a").mkdir()
        (tmp_path / "b").mkdir()
        a = await _start(tmp_path / "a")
        b = await _start(tmp_path / "b")
        try:
            await a.run("secret = 41 + 1\nimport numpy as np\nnp.seterr(all='raise')")
            out_a, _ = await a.run("print(secret, np.geterr()['divide'])")
            _, reply_b = await b.run("print(secret)")
            out_b, _ = await b.run("import numpy as np\nprint(np.geterr()['divide'])")
            return a.km.provisioner.pid, b.km.provisioner.pid, out_a, reply_b, out_b
        finally:
            await _stop(a)
            await _stop(b)

    pid_a, pid_b, out_a, reply_b, out_b = _run(go())
    assert pid_a != pid_b
    assert out_a.split() == ["42", "raise"]
    assert reply_b["status"] == "error" and reply_b["ename"] == "NameError"
    assert out_b.strip() == "warn"  # numpy's state set in one is not the other's


def test_first_cell_in_a_forked_kernel_sees_the_data_a_fresh_read_gives(forking, tmp_path):
    code = """\
from avpviz.ui import AppState
import avpviz.dataset as d, avpviz.store as e
s = AppState.default()
fresh = d._read_bundled(d.data_dir())
print(s.dataset.fingerprint() == fresh.fingerprint(),
      sorted(s.results) == sorted(e._read_shipped(e.shipped_dir(), fresh.fingerprint())),
      len(s.results) > 0)
"""

    async def go():
        k = await _start(tmp_path, cwd=REPO)
        try:
            return await k.run(code)
        finally:
            await _stop(k)

    out, reply = _run(go())
    assert reply["status"] == "ok", reply
    # the data the fork parent read are the data a fresh read of the files gives
    assert out.split() == ["True", "True", "True"]


def test_preloaded_data_are_kept_only_while_the_files_are_unchanged(tmp_path, monkeypatch):
    import shutil

    import avpviz.dataset
    import avpviz.store

    data = tmp_path / "data"
    shutil.copytree(avpviz.dataset.data_dir(), data)
    monkeypatch.setattr(avpviz.dataset, "data_dir", lambda: data)
    monkeypatch.setattr(avpviz.store, "shipped_dir", lambda: data / "results")
    # the data only: building the default page ahead (the fork parent's warm-up, about
    # 3 s here) is not what this test is about (tests/test_page_cache.py checks it)
    monkeypatch.setenv(kernel_fork.WARM_ENV, "0")
    assert kernel_fork._preload_data()
    first = avpviz.dataset.bundled_dataset()
    assert avpviz.dataset.bundled_dataset() is first  # read once, kept
    fingerprint = first.fingerprint()
    results = avpviz.store.shipped_results(fingerprint=fingerprint)
    assert results and avpviz.store.shipped_results(fingerprint=fingerprint) == results
    assert avpviz.store.shipped_results(fingerprint="0" * 16) == {}  # another fingerprint
    # a changed file on disk is read again, not served from what was kept
    (file, _), *_ = avpviz.dataset.BUNDLED.values()
    (data / file).write_bytes((data / file).read_bytes())
    again = avpviz.dataset.bundled_dataset()
    assert again is not first and again.fingerprint() == fingerprint
    manifest = data / "results" / "manifest.json"
    manifest.write_text(manifest.read_text().replace(fingerprint, "f" * 16))
    assert avpviz.store.shipped_results(fingerprint=fingerprint) == {}


def test_interrupt_shutdown_and_kill_through_the_provisioner(forking, tmp_path):
    async def go():
        k = await _start(tmp_path)
        pid = k.km.provisioner.pid
        assert pid in forking.children()
        # interrupt: SIGINT to the kernel's group stops a running cell (sent once the cell
        # is running: an idle kernel ignores SIGINT)
        # stop_on_error=False: ipykernel aborts requests that arrive just after a failed
        # cell otherwise, and the check below would race with that window under load
        msg_id = k.kc.execute(
            "import time\nprint('started', flush=True)\ntime.sleep(60)", stop_on_error=False
        )
        while True:
            msg = await k.kc.get_iopub_msg(timeout=60)
            if msg["parent_header"].get("msg_id") == msg_id and msg["msg_type"] == "stream":
                break
        await k.km.interrupt_kernel()
        while True:
            reply = await k.kc.get_shell_msg(timeout=30)
            if reply["parent_header"].get("msg_id") == msg_id:
                break
        reply = reply["content"]
        assert reply["status"] == "error" and reply["ename"] == "KeyboardInterrupt"
        # still working: checked on the shell reply (a stream message can trail the
        # interrupted cell's output under load and was missed once)
        reply = await k.kc.execute_interactive(
            "still = 'here'", user_expressions={"v": "still"}, timeout=60
        )
        assert reply["content"]["status"] == "ok"
        assert reply["content"]["user_expressions"]["v"]["data"]["text/plain"] == "'here'"
        # kill: SIGKILL, seen as dead, exit code from the template (-9 as Popen says it)
        proc = k.km.provisioner.process
        k.kc.stop_channels()
        await k.km.shutdown_kernel(now=True)
        assert not await k.km.is_alive()
        assert isinstance(proc, kernel_fork.ForkedKernel) and proc.returncode == -signal.SIGKILL
        # shutdown: a second kernel asked politely
        (tmp_path / "2").mkdir()
        k2 = await _start(tmp_path / "2")
        pid2 = k2.km.provisioner.pid
        await _stop(k2)
        return pid, pid2

    pid, pid2 = _run(go())
    assert _wait_until(lambda: _gone(pid) and _gone(pid2))
    assert pid not in forking.children() and pid2 not in forking.children()


def test_forked_kernel_popen_like_without_a_template():
    """ForkedKernel watches a process it did not start: here a plain child."""
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    kernel = kernel_fork.ForkedKernel(proc.pid, template=None)
    try:
        assert kernel.poll() is None
        with pytest.raises(subprocess.TimeoutExpired, match="timed out after 0.1 seconds"):
            kernel.wait(timeout=0.1)
        kernel.terminate()
        proc.wait(timeout=30)
        assert kernel.wait(timeout=30) == 1  # no template to ask: unknown, said as 1
        kernel.kill()  # after the end: nothing is signalled
    finally:
        proc.kill()
        proc.wait()


# --------------------------------------------------------------------------- refusals


def test_template_refuses_what_it_cannot_fork_exactly(template, tmp_path):
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", str(tmp_path / "c.json")]
    env = dict(os.environ)
    with pytest.raises(kernel_fork.ForkRefused, match=r"not an ipykernel launch: \['/bin/sh'"):
        template.fork(["/bin/sh", "-c", "true"], env, str(tmp_path))
    with pytest.raises(kernel_fork.ForkRefused, match="another Python"):
        template.fork(["/usr/bin/python9", *argv[1:]], env, str(tmp_path))
    with pytest.raises(kernel_fork.ForkRefused, match="start-up variable PYTHONHASHSEED differs"):
        template.fork(argv, {**env, "PYTHONHASHSEED": "123"}, str(tmp_path))
    with pytest.raises(kernel_fork.ForkRefused, match="start-up variable OPENBLAS_NUM_THREADS"):
        template.fork(argv, {**env, "OPENBLAS_NUM_THREADS": "7"}, str(tmp_path))
    with pytest.raises(kernel_fork.ForkRefused, match="no such folder"):
        template.fork(argv, env, str(tmp_path / "absent"))
    # a folder where '' on sys.path would import another numpy than the template's
    shadow = tmp_path / "shadow"
    (shadow / "numpy").mkdir(parents=True)
    (shadow / "numpy" / "__init__.py").write_text("")
    with pytest.raises(kernel_fork.ForkRefused, match="numpy would be imported from another file"):
        template.fork(argv, env, str(shadow))
    assert template.children() == []  # nothing was forked


def test_bad_requests_get_an_error_and_the_template_keeps_serving(template):
    assert kernel_fork._request(template.path, {"op": "status"}) == {
        "ok": False,
        "error": "status needs a pid",
    }
    assert kernel_fork._request(template.path, {"op": "nope"})["error"] == "unknown request 'nope'"
    assert kernel_fork._request(template.path, ["not", "a", "dict"])["error"] == "malformed request"
    with pytest.raises(kernel_fork.ForkRefused, match="request of .* bytes, more than"):
        kernel_fork._request(template.path, {"op": "ping", "pad": "x" * kernel_fork.MAX_MESSAGE})
    assert template.ping()["ok"] and template.ping()["threads"] == 1


def test_a_silent_connection_does_not_hold_the_template(template):
    import socket
    import time

    # any process of this user may connect and say nothing; the template answers one
    # connection at a time, so each silent one must be given up quickly
    silent = []
    for _ in range(3):
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        sock.connect(template.path)
        silent.append(sock)
    start = time.monotonic()
    assert kernel_fork._request(template.path, {"op": "ping"})["ok"]
    waited = time.monotonic() - start
    for sock in silent:
        sock.close()
    # three silent connections ahead: about 3 x FIRST_MESSAGE_TIMEOUT_S, not 3 x 30 s
    assert kernel_fork.FIRST_MESSAGE_TIMEOUT_S <= 2.0
    assert waited < 3 * kernel_fork.FIRST_MESSAGE_TIMEOUT_S + 3.0, waited


def test_threaded_template_refuses_the_kernel_starts_as_usual_and_stopped_it_says_so(
    tmp_path, caplog
):
    """A template with a second thread forks nothing (the kernel is launched the ordinary
    way, one line logged); once stopped, a fork request says it exited and its folder is
    gone. One template for both: the stopped-template report does not depend on why the
    template refused before (each start costs about 2 CPU-s of imports)."""
    helper = tmp_path / "helper_mod"
    helper.mkdir()
    (helper / "avpviz_test_thread.py").write_text(
        "import threading, time\n"
        "threading.Thread(target=time.sleep, args=(3600,), daemon=True).start()\n"
    )
    env = {
        **os.environ,
        kernel_fork.PRELOAD_ENV: "avpviz_test_thread",
        kernel_fork.WARM_ENV: "0",  # about processes, not the page built ahead
        "PYTHONPATH": os.pathsep.join([str(helper), os.environ.get("PYTHONPATH", "")]),
    }
    handle = kernel_fork.start_template(cwd=str(REPO), env=env)
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", str(tmp_path / "c.json")]
    try:
        handle.wait_ready()
        assert handle.ping()["threads"] == 2
        with pytest.raises(kernel_fork.ForkRefused, match="the template has 2 threads"):
            handle.fork(argv, env, str(tmp_path))
        kernel_fork.register_provisioner()
        kernel_fork.use_template(handle)
        factory = KernelProvisionerFactory.instance()
        factory.default_provisioner_name = kernel_fork.PROVISIONER_NAME

        async def go():
            k = await _start(tmp_path, env)  # the template's own start-up variables
            try:
                out, _ = await k.run("import os; print(os.getppid())")
                return k.km.provisioner.forked, int(out)
            finally:
                await _stop(k)

        with caplog.at_level(logging.WARNING):
            forked, ppid = _run(go())
        assert not forked and ppid == os.getpid()  # the ordinary launch, this process's child
        lines = [r.getMessage() for r in caplog.records if "not forked" in r.getMessage()]
        assert lines == ["avpviz: kernel not forked (the template has 2 threads): ordinary launch"]
    finally:
        kernel_fork.use_template(None)
        KernelProvisionerFactory.instance().default_provisioner_name = "local-provisioner"
        handle.stop()
    # the stopped template is reported as such
    with pytest.raises(kernel_fork.ForkRefused, match=r"the template exited \(0\)"):
        handle.fork(argv, dict(os.environ), str(tmp_path))
    assert not Path(handle.folder).exists()


def test_template_needs_its_socket_and_parent(tmp_path):
    # in a child process: main() sets its own parent-death signal
    run = [sys.executable, "-m", "avpviz.server.kernel_fork"]
    usage = subprocess.run(run, capture_output=True, text=True, cwd=REPO, timeout=120)
    assert (
        usage.returncode == 2
        and "usage: python -m avpviz.server.kernel_fork SOCKET" in usage.stderr
    )
    # a parent pid that is not its parent: it ends at once instead of serving as an orphan
    sock = tmp_path / "t.sock"
    wrong = subprocess.run([*run, str(sock), "1"], capture_output=True, cwd=REPO, timeout=120)
    assert wrong.returncode == 1 and not sock.exists()


# --------------------------------------------------------------------------- avpviz app


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _children(pid: int) -> list[int]:
    out = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            with contextlib.suppress(OSError, ValueError, IndexError):
                if process.parent_pid(int(proc.name)) == pid:
                    out.append(int(proc.name))
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _answers(url: str) -> bool:
    """Whether the server answers at all (any HTTP status)."""
    import http.client
    import urllib.parse

    parts = urllib.parse.urlsplit(url)
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=5)
    try:
        conn.request("HEAD", parts.path)
        return conn.getresponse().status > 0
    except OSError:
        return False
    finally:
        conn.close()


@contextlib.contextmanager
def _app(*args: str, notebook: Path | None = None):
    """``avpviz app`` on a free port: yields (url, app process, Voila pid)."""
    port = _free_port()
    env = {**os.environ}
    if notebook is not None:
        env["AVPVIZ_APP"] = str(notebook)
    proc = subprocess.Popen(
        [sys.executable, "-m", "avpviz.cli", "app", "--port", str(port), "--no-browser", *args],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        url = f"http://127.0.0.1:{port}/"
        # /api answers without starting a kernel (GET / would start one)
        assert _wait_until(lambda: _answers(url + "api"), 120), "the server did not start"
        voila = _children(proc.pid)[0]
        yield url, proc, voila
    finally:
        stop_group(proc, timeout=20)


def _template_and_kernels(voila: int) -> tuple[int, list[int]]:
    templates = [p for p in _children(voila) if "avpviz.server.kernel_fork" in _cmdline(p)]
    assert len(templates) == 1
    return templates[0], _children(templates[0])


def _get(url: str, timeout: float = 180) -> str:
    with urllib.request.urlopen(url, timeout=timeout) as r:
        assert r.status == 200
        return r.read().decode()


def _app_shape(html: str) -> dict:
    """What the page shows, without ids: avpviz classes and widget views, by count."""
    classes: dict[str, int] = {}
    for name in re.findall(r"\bavp-[a-z0-9-]+", html):
        classes[name] = classes.get(name, 0) + 1
    return {"classes": classes, "views": html.count("application/vnd.jupyter.widget-view+json")}


def _no_orphan_when_voila_stops(signum: int, proc, voila: int) -> None:
    """Stop Voila with ``signum``: its fork parent (the template), every kernel forked from
    it and the template's private folder must go with it, and ``avpviz app`` must end."""
    template, kernels = _template_and_kernels(voila)
    assert kernels
    folder = next(a for a in _cmdline(template).split() if a.endswith("template.sock")).rsplit(
        "/", 1
    )[0]
    os.kill(voila, signum)
    assert _wait_until(lambda: all(_gone(p) for p in [voila, template, *kernels]), 30)
    proc.wait(timeout=30)
    for pid in (template, *kernels):
        assert _gone(pid), _cmdline(pid)
    assert _wait_until(lambda: not Path(folder).exists(), 10)  # nor its private folder


def test_app_page_is_the_same_with_forked_kernels(tmp_path):
    """The app's page from a forked kernel is the page an ordinary kernel gives.

    Then that server's Voila is SIGKILLed (nothing of its own clean-up runs): the
    template and the page's kernel end with it (``PR_SET_PDEATHSIG``). SIGTERM, with a
    preheated kernel as well, is test_no_orphan_kernel_or_template_when_voila_stops.
    """
    with _app("--pool", "0") as (url, proc, voila):
        forked_html = _get(url)
        template, kernels = _template_and_kernels(voila)
        assert len(kernels) == 1  # the page's kernel is the template's child
        assert "ipykernel_launcher -f" in _cmdline(kernels[0])
        _no_orphan_when_voila_stops(signal.SIGKILL, proc, voila)
    with _app("--pool", "0", "--no-fork") as (url, _proc, voila):
        plain_html = _get(url)
        assert not any("avpviz.server.kernel_fork" in _cmdline(p) for p in _children(voila))
    for html in (forked_html, plain_html):
        assert "avpPageComplete = true" in html
        assert "There was an error when executing cell" not in html
    assert _app_shape(forked_html) == _app_shape(plain_html)
    assert _app_shape(forked_html)["views"] >= 6


def test_no_orphan_kernel_or_template_when_voila_stops(tmp_path):
    """SIGTERM to Voila with a preheated kernel and a page's kernel, both forked: nothing
    is left (SIGKILL: at the end of test_app_page_is_the_same_with_forked_kernels)."""
    one = tmp_path / "one.ipynb"
    one.write_text(
        json.dumps(
            {
                "cells": [
                    {
                        "cell_type": "code",
                        "metadata": {},
                        "source": "x = 1",
                        "outputs": [],
                        "execution_count": None,
                    }
                ],
                "metadata": {"kernelspec": {"name": "python3", "display_name": "Python 3"}},
                "nbformat": 4,
                "nbformat_minor": 5,
            }
        )
    )
    with _app("--pool", "1", notebook=one) as (url, proc, voila):
        # the preheated kernel is forked without any page request
        assert _wait_until(
            lambda: (
                any("avpviz.server.kernel_fork" in _cmdline(p) for p in _children(voila))
                and _template_and_kernels(voila)[1]
            ),
            90,
        )
        _get(url)  # and one page's kernel
        _no_orphan_when_voila_stops(signal.SIGTERM, proc, voila)


def test_serve_starts_no_template_with_no_fork():
    cmd = launch.voila_command(Path("app.ipynb"), launch.ServeOptions(fork=False))
    assert not any("KernelProvisionerFactory" in c for c in cmd)
    assert launch.FORK_PROVISIONER == kernel_fork.PROVISIONER_NAME
