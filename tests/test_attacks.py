"""Attacks on a running ``avpviz app``, scripted (avpviz issue 27): 127.0.0.1 only, bounded.

One server per module (a one-cell notebook whose panel has a slider guarded as
the app's are), started with ``--token-file`` and a preheated kernel; the
attacks talk HTTP and the kernel websocket to it as a hostile local user or a
rough classroom would. The port, SIGKILL and fork-socket attacks start their
own short-lived processes. ``$AVPVIZ_TEST_PORT`` chooses the first of the
ports used (default: free ones). The last test drives the module's server from
Chromium: pages whose kernel is killed as they connect must say so, within
``$AVPVIZ_NOTICE_BOUND_S`` (default 10 s in the suite; ``benchmarks/bench_notice.py``
runs it alone with 2 s).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
import uuid
from pathlib import Path

import pytest
from browser import REPO, free_port, stop_group, wait_http

pytestmark = [pytest.mark.slow]

TOKEN = "class-token-attack-27"
#: [s] from a kernel's kill to its page's notice (tests/test_launch_browser.py's NOTICE_S).
NOTICE_S = float(os.environ.get("AVPVIZ_NOTICE_BOUND_S") or 10.0)
NOTICE_WAIT_MS = (NOTICE_S + 10.0) * 1000  # [ms] a late notice is measured, not only missed

CELL = """\
import ipywidgets as W
from avpviz.ui.panel import Panel

class Echo(Panel):
    def __init__(self):
        super().__init__(None)
        self.slider = W.FloatSlider(description="Threshold", min=0.0, max=1.0, value=0.5)
        self.out = W.Label("0.5")
        self.out.add_class("avp-echo")
        self.slider.observe(self.guard(self._moved), "value")
        self.children = [self.slider, self.out, self.error]
        self._finish()

    def _moved(self, change):
        if change["new"] > 0.9:  # an internal error, a path in its message
            raise RuntimeError("/secret/install/path/model.py exploded")
        self.out.value = str(change["new"])

Echo()
"""

# What must never reach a client: a traceback, a stack frame, an install path.
LEAKS = re.compile(r"Traceback|File \"|site-packages|/secret/install|\.py\", line")


def _port(offset: int) -> int:
    base = os.environ.get("AVPVIZ_TEST_PORT")
    return int(base) + offset if base else free_port()


def _notebook(folder: Path) -> Path:
    path = folder / "attack.ipynb"
    nb = {
        "cells": [
            {"cell_type": "code", "metadata": {}, "source": CELL, "outputs": []}
            | {"execution_count": None}
        ],
        "metadata": {"kernelspec": {"name": "python3", "display_name": "Python 3"}},
        "nbformat": 4,
        "nbformat_minor": 5,
    }
    path.write_text(json.dumps(nb))
    return path


def _start(notebook: Path, port: int, log: Path, *args: str, token_file: Path | None = None):
    # Kernels as in a classroom: ipykernel redirects their stderr to the page unless it
    # sees pytest (PYTEST_CURRENT_TEST).
    env = {k: v for k, v in os.environ.items() if k not in ("AVPVIZ_TOKEN", "PYTEST_CURRENT_TEST")}
    env["AVPVIZ_APP"] = str(notebook)
    cmd = [sys.executable, "-m", "avpviz.cli", "app", "--port", str(port), "--no-browser"]
    if token_file is not None:
        cmd += ["--token-file", str(token_file)]
    return subprocess.Popen(
        [*cmd, *args],
        cwd=REPO,
        env=env,
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("attack")
    notebook = _notebook(folder)
    token_file = folder / "token"
    token_file.write_text(TOKEN + "\n")
    port = _port(0)
    log = folder / "server.log"
    proc = _start(notebook, port, log, "--pool", "1", token_file=token_file)
    url = f"http://127.0.0.1:{port}/"
    try:
        wait_http(url, timeout=120, proc=proc)
        yield {"url": url, "port": port, "proc": proc, "log": log, "folder": folder}
    finally:
        stop_group(proc)


def _get(url, headers=None, method="GET"):
    req = urllib.request.Request(url, headers=headers or {}, method=method)
    try:
        with urllib.request.urlopen(req, timeout=60) as r:
            return r.status, r.headers, r.read().decode()
    except urllib.error.HTTPError as e:
        return e.code, e.headers, e.read().decode()


def _page(server) -> tuple[str, str]:
    """A page of the app (with the token): its kernel id and the view's model id."""
    status, _, body = _get(f"{server['url']}?token={TOKEN}")
    assert status == 200, body[:300]
    kernel_id = json.loads(
        re.search(r'id="jupyter-config-data"[^>]*>(.*?)</script>', body, re.S).group(1)
    )["kernelId"]
    model_id = re.search(r'"model_id": "([0-9a-f]+)"', body).group(1)
    return kernel_id, model_id


@pytest.fixture(scope="module")
def page(server) -> tuple[str, str]:
    """One page of the app for the module's tests (each new page waits for a kernel)."""
    return _page(server)


def _tree(pid: int) -> list[int]:
    """``pid`` and every process descended from it."""
    children: dict[int, list[int]] = {}
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            with contextlib.suppress(OSError, ValueError, IndexError):
                stat = (proc / "stat").read_text()
                ppid = int(stat.rsplit(")", 1)[1].split()[1])
                children.setdefault(ppid, []).append(int(proc.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += children.get(p, [])
    return out


# --------------------------------------------------------------------------- the kernel websocket


class Client:
    """The page's kernel websocket, as a hostile script opens it (JSON messages)."""

    def __init__(self, ws):
        self.ws = ws
        self.session = uuid.uuid4().hex
        self.seen: list[dict] = []
        self.raw: list[str] = []

    @classmethod
    async def open(cls, server, kernel_id: str, headers: dict | None = None):
        from tornado.httpclient import HTTPRequest
        from tornado.websocket import websocket_connect

        url = server["url"].replace("http", "ws", 1)
        req = HTTPRequest(
            f"{url}api/kernels/{kernel_id}/channels?token={TOKEN}", headers=headers or {}
        )
        return cls(await websocket_connect(req))

    async def send(self, msg_type: str, content, channel: str = "shell", metadata=None) -> str:
        header = {
            "msg_id": uuid.uuid4().hex,
            "msg_type": msg_type,
            "username": "x",
            "session": self.session,
            "date": "",
            "version": "5.3",
        }
        msg = {"header": header, "parent_header": {}, "metadata": metadata or {}}
        await self.ws.write_message(json.dumps({**msg, "content": content, "channel": channel}))
        return header["msg_id"]

    async def comm(self, comm_id: str, data) -> str:
        return await self.send("comm_msg", {"comm_id": comm_id, "data": data})

    async def read(self, seconds: float, until=None) -> list[dict]:
        """Messages received for ``seconds`` [s] (or until ``until(msg)``)."""
        got = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                raw = await asyncio.wait_for(self.ws.read_message(), deadline - time.monotonic())
            except TimeoutError:
                break
            if raw is None:
                break
            if isinstance(raw, bytes):
                raw = raw.decode("utf-8", "replace")
            self.raw.append(raw)
            msg = json.loads(raw)
            got.append(msg)
            if until is not None and until(msg):
                break
        self.seen += got
        return got

    async def state(self, model_id: str) -> dict:
        await self.comm(model_id, {"method": "request_state"})
        got = await self.read(10, until=lambda m: _comm_id(m) == model_id and _state(m))
        return next(_state(m) for m in got if _comm_id(m) == model_id and _state(m))

    async def find(self, model_id: str, model_name: str) -> tuple[str, dict]:
        """The first widget of ``model_name`` under ``model_id`` (its id and state)."""
        state = await self.state(model_id)
        if state.get("_model_name") == model_name:
            return model_id, state
        for child in state.get("children", []):
            with contextlib.suppress(LookupError):
                return await self.find(child.removeprefix("IPY_MODEL_"), model_name)
        raise LookupError(model_name)


def _idle_after(msg_id: str):
    """True of the kernel's "idle" status after it handled message ``msg_id``: whatever
    that message made it send was sent before."""

    def done(msg) -> bool:
        return (
            msg["header"]["msg_type"] == "status"
            and (msg.get("parent_header") or {}).get("msg_id") == msg_id
            and (msg.get("content") or {}).get("execution_state") == "idle"
        )

    return done


def _comm_id(msg) -> str | None:
    return (msg.get("content") or {}).get("comm_id")


def _state(msg) -> dict | None:
    data = (msg.get("content") or {}).get("data") or {}
    return data.get("state") if data.get("method") == "update" else None


def _run(coro, timeout: float = 60):
    """Run ``coro`` to its end, in a thread of its own: once the module's browser has
    started, playwright's sync API keeps an event loop running in this one."""
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, asyncio.wait_for(coro, timeout)).result()


# --------------------------------------------------------------------------- 1. the port


def test_a_busy_port_is_refused_with_one_line_not_moved(tmp_path):
    notebook = _notebook(tmp_path)
    with socket.socket() as squatter:  # another process holds the port
        squatter.bind(("127.0.0.1", _port(1)))
        squatter.listen()
        port = squatter.getsockname()[1]
        proc = _start(notebook, port, tmp_path / "busy.log")
        try:
            code = proc.wait(timeout=60)
        finally:
            stop_group(proc)
    lines = (tmp_path / "busy.log").read_text().strip().splitlines()
    assert code == 2 and len(lines) == 1
    assert lines[0] == (
        f"avpviz app: port {port} on 127.0.0.1 is in use (another server?): "
        "stop it or choose another --port"
    )
    with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port + 1), 1):
        pytest.fail("the server moved to the next port")


def test_a_sigkilled_app_takes_its_children_and_frees_the_port(tmp_path):
    notebook = _notebook(tmp_path)
    port = _port(2)
    proc = _start(notebook, port, tmp_path / "kill.log", "--pool", "0", "--no-fork")
    try:
        _wait_listening(port, proc)
        tree = _tree(proc.pid)
        assert len(tree) >= 2  # avpviz app and its Voila child
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 15
        alive = tree
        while alive and time.monotonic() < deadline:
            time.sleep(0.2)
            alive = [p for p in tree if Path(f"/proc/{p}").exists() and not _zombie(p)]
        assert alive == [], "orphans keep running"
        with socket.socket() as again:  # the port is free for a restart
            again.bind(("127.0.0.1", port))
    finally:
        stop_group(proc)


def _wait_listening(port: int, proc, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the server exited"
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 1):
            return
        time.sleep(0.2)
    raise TimeoutError(port)


def _zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def test_the_printed_address_is_the_one_served(server):
    log = server["log"].read_text()
    (line,) = [x for x in log.splitlines() if x.startswith("serving ")]
    assert line == f"serving attack.ipynb on {server['url']}?token={TOKEN}"
    assert log.count(TOKEN) == 1  # printed once, to the teacher's terminal
    assert _get(f"{server['url']}?token={TOKEN}")[0] == 200


# --------------------------------------------------------------------------- 2. the token


def test_the_token_is_in_no_process_arguments_or_environment(server, page):
    # page: a kernel in use, the pool refilled: every kind of process exists
    tree = _tree(server["proc"].pid)
    assert len(tree) >= 3  # avpviz app, Voila, kernels (and the fork template)
    for pid in tree:
        with contextlib.suppress(FileNotFoundError, ProcessLookupError):
            assert TOKEN.encode() not in Path(f"/proc/{pid}/cmdline").read_bytes(), pid
            assert TOKEN.encode() not in Path(f"/proc/{pid}/environ").read_bytes(), pid


def test_the_websockets_refuse_browsers_foreign_hosts_and_no_token(server, page):
    kernel_id, _ = page
    base = server["url"].replace("http", "ws", 1)

    async def attempt(headers, url=f"{base}voila/query/{kernel_id}"):
        from tornado.httpclient import HTTPClientError, HTTPRequest
        from tornado.websocket import websocket_connect

        req = HTTPRequest(url, headers=headers)
        try:
            ws = await websocket_connect(req)
        except HTTPClientError as exc:
            return exc.code
        ws.close()
        return 101

    assert _run(attempt({"Host": "evil.example"})) == 403
    assert _run(attempt({"Origin": f"http://127.0.0.1:{server['port'] + 1}"})) == 403
    assert _run(attempt({})) == 101  # what the kernel itself opens still works
    # the page's kernel websocket: the token and the Host header both checked
    kernels = f"{base}api/kernels/{kernel_id}/channels"
    for query, headers in (("", {}), (f"?token={TOKEN}", {"Host": "evil.example"})):
        path = kernels + query
        assert _run(attempt(headers, path)) in (401, 403), (query, headers)
    assert _run(attempt({}, f"{kernels}?token={TOKEN}")) == 101


# --------------------------------------------------------------------------- 5. errors


def test_hostile_values_and_errors_reach_the_page_as_sentences_and_the_log_as_tracebacks(
    server, page
):
    kernel_id, model_id = page

    async def attack():
        client = await Client.open(server, kernel_id)
        slider_id, state = await client.find(model_id, "FloatSliderModel")
        for value in (float("nan"), float("inf"), "0.5", True, "9" * 2_000_000, [1, 2]):
            sent = await client.comm(slider_id, {"method": "update", "state": {"value": value}})
            # until handled (inf repeats NaN's line, which is not sent again)
            await client.read(10.0, until=_idle_after(sent))
        refused = [m for m in client.seen if "the value was not changed" in json.dumps(m)]
        # the internal error: logged with an id, a sentence on the page
        await client.comm(slider_id, {"method": "update", "state": {"value": 0.95}})
        await client.read(2.0, until=lambda m: "logged on the server" in json.dumps(m))
        # malformed kernel and comm messages
        await client.comm(slider_id, {"nomethod": 1})
        await client.comm(slider_id, "not a dict")
        await client.comm("no-such-comm", {"method": "update", "state": {}})
        # a widget opened by the client, without the protocol version metadata
        opened = {"comm_id": uuid.uuid4().hex, "target_name": "jupyter.widget"}
        sent = await client.send("comm_open", {**opened, "data": {"state": {"_model_name": "X"}}})
        await client.read(10.0, until=_idle_after(sent))  # it and the messages before, handled
        await client.send("comm_info_request", {})
        await client.read(20.0, until=lambda m: m["header"]["msg_type"] == "comm_info_reply")
        client.ws.close()
        return client, refused

    client, refused = _run(attack())
    # each hostile value answered with the slider's own message (NaN and inf arrive as
    # null, the same message: the line does not change, so it is sent once)
    said = json.dumps(refused)
    assert len(refused) >= 5, said
    for text in ("an empty value is not a number", "&#x27;0.5&#x27; is not a number"):
        assert f"Threshold: {text}; the value was not changed" in said, text
    assert "Threshold: True is not a number" in said and "Threshold: [1, 2] is not" in said
    leaks = [r for r in client.raw if LEAKS.search(r)]
    assert leaks == [], json.loads(leaks[0])["content"]
    types = {m["header"]["msg_type"] for m in client.seen}
    assert "error" not in types
    streams = [m for m in client.seen if m["header"]["msg_type"] == "stream"]
    assert streams == []  # nothing printed to the page's stderr
    shown = next(r for r in client.raw if "logged on the server" in r)
    incident = re.search(r"error ([0-9a-f]{6}), logged on the server", shown).group(1)
    # comm_info_request without a target: no comm listed
    (info,) = [m for m in client.seen if m["header"]["msg_type"] == "comm_info_reply"]
    assert info["content"]["comms"] == {}
    # the server's log has the traceback under the id the page showed, and the rest
    deadline = time.monotonic() + 10
    while incident not in server["log"].read_text() and time.monotonic() < deadline:
        time.sleep(0.2)
    log = server["log"].read_text()
    assert f"[{incident}] panel callback failed" in log and "Traceback" in log
    assert "/secret/install/path/model.py exploded" in log
    assert log.count("refused a client's update: Threshold: ") == 6  # each one, on the server
    assert "refused a widget the browser asked to create" in log
    # the client-made widget was closed at once, never created (no state to ask for)
    closed = [m for m in client.seen if m["header"]["msg_type"] == "comm_close"]
    assert closed


def test_the_widget_managers_own_comm_info_request_still_lists_its_widgets(server, page):
    kernel_id, model_id = page

    async def ask():
        client = await Client.open(server, kernel_id)
        await client.send("comm_info_request", {"target_name": "jupyter.widget"})
        got = await client.read(10, until=lambda m: m["header"]["msg_type"] == "comm_info_reply")
        client.ws.close()
        return got[-1]["content"]["comms"]

    assert model_id in _run(ask())


# --------------------------------------------------------------------------- 6. smaller


def test_logout_answers_and_same_site_pages_start_no_kernel(server):
    status, _, body = _get(f"{server['url']}logout?token={TOKEN}")
    assert status == 200 and "Signed out" in body and "Traceback" not in body
    status, _, body = _get(f"{server['url']}logout")  # not signed in: to the login page
    assert status == 200 and "Traceback" not in body
    # another localhost port's page framing or fetching this one: same-site, refused
    for dest, mode in (("iframe", "navigate"), ("empty", "cors"), ("image", "no-cors")):
        headers = {"Sec-Fetch-Site": "same-site", "Sec-Fetch-Dest": dest, "Sec-Fetch-Mode": mode}
        headers["Origin"] = f"http://localhost:{server['port'] + 1}"
        assert _get(f"{server['url']}?token={TOKEN}", headers)[0] == 403, dest
    link = {"Sec-Fetch-Site": "same-site", "Sec-Fetch-Dest": "document"}
    assert _get(f"{server['url']}?token={TOKEN}", {**link, "Sec-Fetch-Mode": "navigate"})[0] == 200


# --------------------------------------------------------------------------- 7. no silent page


def _kernel_pid(server_pid: int, kernel_id: str) -> int:
    for pid in _tree(server_pid):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if b"ipykernel" in cmd and kernel_id.encode() in cmd:
            return pid
    raise LookupError(kernel_id)


@pytest.mark.browser
def test_a_kernel_killed_while_its_page_connects_is_announced(server, browser):
    """In the issue, 7 of 11 pages whose kernel died within about 0.3 s of the page
    completing showed nothing for 60 s. Here the page's kernel is killed the moment its
    page has completed, repeatedly, and each page must show the notice
    (``avp-disconnected``) within the bound."""
    url, proc = server["url"], server["proc"]
    delays = []
    for _ in range(4):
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
        page.wait_for_selector(".avp-disconnected", state="visible", timeout=NOTICE_WAIT_MS)
        delays.append(time.monotonic() - t0)
        assert "session was interrupted" in page.locator(".avp-disconnected").inner_text()
        page.close()
    said = ", ".join(f"{d:.2f}" for d in delays)
    print(f"kernel killed as its page connects -> notice after {said} s (bound {NOTICE_S:g} s)")
    assert max(delays) <= NOTICE_S, delays
