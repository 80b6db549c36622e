"""Kernels forked from a pre-imported template process (``avpviz app`` on Linux).

A page's kernel spent about 1.9 s of CPU starting (benchmarks/README.md), most
of it on work that is the same for every page: starting Python, importing
ipykernel, numpy, pandas, ipywidgets and :mod:`avpviz.ui`, reading the bundled
data and the shipped results. Here that work is done once per server, in a
*template* process, and each kernel is a ``fork()`` of it: the child starts
with the modules imported and the data read, and their memory pages are shared
copy-on-write with the template and the other kernels until written.

How it fits together:

- the Voila child of ``avpviz app`` starts the template (:func:`start_template`,
  ``python -m avpviz.server.kernel_fork``) before Voila starts; the template imports
  :data:`PRELOAD_MODULES`, reads the bundled data (:func:`_preload_data`), and
  waits on a Unix socket in a private (0700) folder for requests;
- Voila's kernel manager launches kernels through :class:`ForkingProvisioner`
  (a :class:`jupyter_client.provisioning.LocalProvisioner`), which sends the
  kernel's command line, environment and working folder to the template and
  gets back the pid of the forked kernel (:class:`ForkedKernel`, Popen-like);
- the forked child becomes exactly what ``python -m ipykernel_launcher -f CONN``
  would be: its own session (``setsid``), the environment cleared and set to
  the one asked, the working folder asked, signal dispositions of a fresh
  interpreter, ``sys.argv`` and ``/proc/<pid>/cmdline`` of the launcher, then
  :class:`ipykernel.kernelapp.IPKernelApp` on the connection file.

When anything is off, the provisioner launches the kernel the ordinary way and
logs one line: no template, a template with more than one thread (``fork`` of
a threaded process can deadlock the child), a command line that is not
``<this python> -m ipykernel_launcher ...``, an environment whose start-up
variables (:data:`STARTUP_ENV_PREFIXES`) differ from the template's (the
modules were imported under the template's), a working folder from which a
preloaded module would resolve to another file, a timeout.

No orphans: the template dies with the process that started it
(``PR_SET_PDEATHSIG``, plus a check of ``getppid``), and each forked kernel
dies with the template (``PR_SET_PDEATHSIG`` ``SIGKILL``, as ipykernel's own
parent poller ends a kernel whose server is gone).
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import gc
import importlib.machinery
import json
import os
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from avpviz.server import process

#: The provisioner's name (the ``jupyter_client.kernel_provisioners`` entry point).
PROVISIONER_NAME = "avpviz-fork"
#: What the template imports once: what every page's kernel imports before its first
#: cell's output (ipykernel and what ``app.ipynb``'s first cell imports).
PRELOAD_MODULES = (
    "ipykernel.kernelapp",
    "ipykernel.ipkernel",
    "numpy",
    "pandas",
    "ipywidgets",
    "avpviz.ui",
    "avpviz.evaluate",
    # what the lazy panels import when shown (about 0.5 s of CPU per page): every page
    # shows them, so the template imports them once and the kernels share the pages
    "altair",
    "avpviz.charts",
    # what a preheated kernel uses to wait for its page's request (avpviz.ui.state)
    "websockets",
)
#: "0": the template does not build the default page ahead (:func:`avpviz.ui.warm.warm_page`).
WARM_ENV = "AVPVIZ_FORK_WARM"
#: Further modules for the template to import, comma-separated (for another notebook).
PRELOAD_ENV = "AVPVIZ_FORK_PRELOAD"
#: Environment variables read when Python starts or when the preloaded modules are
#: imported (interpreter, locale, BLAS and OpenMP thread counts, dynamic loader, time
#: zone): a kernel asked for with other values than the template's is not forked.
STARTUP_ENV_PREFIXES = (
    "PYTHON",
    "LC_",
    "LANG",
    "OPENBLAS_",
    "OMP_",
    "MKL_",
    "GOTO",
    "BLIS_",
    "NUMEXPR_",
    "NUMPY_",
    "LD_",
    "MALLOC_",
    "TZ",
)
#: How long a kernel launch waits for the template to start [s] (it imports for
#: about 2 s of CPU; a loaded 2-core machine stretches that).
READY_TIMEOUT_S = 60.0
#: How long one request to a started template may take [s]: a fork takes milliseconds;
#: this covers waiting behind a rush of other requests.
REQUEST_TIMEOUT_S = 30.0
#: How long the template waits for a new connection's request [s]: the client sends it
#: right after connecting, and the template answers one connection at a time, so a
#: connection that sends nothing (any process of this user can open one) held every
#: fork for REQUEST_TIMEOUT_S.
FIRST_MESSAGE_TIMEOUT_S = 2.0
#: Largest request or reply [bytes] (a kernel's environment with the HTTP headers Voila
#: adds is a few KiB).
MAX_MESSAGE = 1 << 20


class ForkRefused(RuntimeError):
    """The template did not fork a kernel (the reason in the message)."""


# --------------------------------------------------------------------------- small helpers


def _shutdown_blas_threads() -> None:
    """Stop OpenBLAS's thread pool (started when numpy loads it).

    OpenBLAS shuts its pool down before any ``fork`` (its ``pthread_atfork``
    handler) and restarts it on the next call; calling the same function now
    makes the template single-threaded, so the check before each fork holds.
    A forked kernel's first BLAS call starts the pool as a fresh kernel's would.
    """
    try:
        maps = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return
    libs = sorted({line.split()[-1] for line in maps if "openblas" in line.lower() and "/" in line})
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
            shutdown = lib.blas_thread_shutdown_
        except (OSError, AttributeError):
            continue
        shutdown()


# --------------------------------------------------------------------------- preloaded data


def _preload_data() -> bool:
    """Read the bundled data and its shipped results as the first cell would; build the page.

    Both readers keep what they read while the files are unchanged
    (:func:`avpviz.dataset.bundled_dataset`, :func:`avpviz.store.shipped_results`), so
    a forked kernel finds them read already, in memory pages it shares with the fork
    parent until it writes to them. False when reading failed: each kernel then reads
    the files itself (and reports what is wrong), as without a fork parent.

    Then the app's page is built once, every panel drawn, and its widgets dropped
    (:func:`avpviz.ui.warm.warm_page`, unless :data:`WARM_ENV` is "0"): the charts of the
    default state and their specs stay memoized, and a kernel's page finds them built
    (docs/serving.md, "What a page costs the server": 1.74 s -> 1.29-1.38 s of a page's kernel CPU).
    """
    try:
        from avpviz import store
        from avpviz.dataset import bundled_dataset

        dataset = bundled_dataset()
        if len(dataset):
            store.shipped_results(fingerprint=dataset.fingerprint())
    except Exception as exc:
        print(f"avpviz kernel fork: bundled data not preloaded ({exc})", file=sys.stderr)
        return False
    if os.environ.get(WARM_ENV, "1") != "0":
        try:
            from avpviz.ui.warm import warm_page

            warm_page()
        except Exception as exc:  # each kernel builds its page itself, as without it
            print(f"avpviz kernel fork: page not built ahead ({exc!r})", file=sys.stderr)
    return True


# --------------------------------------------------------------------------- template


@dataclass
class _KernelRequest:
    """What a forked child becomes: a kernel with this command line, environment and folder."""

    argv: list[str]
    env: dict
    cwd: str


class _Template:
    """The template's state: its children and the request checks."""

    def __init__(self, parent: int):
        self.parent = parent
        self.pid = os.getpid()
        self.children: dict[int, str] = {}  # running kernels: pid -> connection file
        self.returncodes: dict[int, int] = {}  # ended, not yet asked for
        self.env = dict(os.environ)
        self.cwd = os.getcwd()
        self.preloaded = False

    # signals -------------------------------------------------------------

    def reap(self, *_args) -> None:
        while True:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            self._ended(pid, status)

    def _ended(self, pid: int, status: int) -> None:
        self.children.pop(pid, None)
        self.returncodes[pid] = os.waitstatus_to_exitcode(status)
        while len(self.returncodes) > 1000:  # never asked for: keep the newest
            self.returncodes.pop(next(iter(self.returncodes)))

    def returncode(self, pid: int) -> int | None:
        if pid in self.children:
            try:
                got, status = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                got = 0
            if got == pid:
                self._ended(pid, status)
        return self.returncodes.pop(pid, None)

    # checks --------------------------------------------------------------

    def refusal(self, argv, env, cwd) -> str | None:
        """Why a kernel with this command line, environment and folder is not forked; None if it is."""
        if not (isinstance(argv, list) and all(isinstance(a, str) for a in argv)):
            return "the command line is not a list of strings"
        if len(argv) < 3 or argv[1:3] != ["-m", "ipykernel_launcher"]:
            return f"not an ipykernel launch: {argv[:3]}"
        exe = argv[0] if os.sep in argv[0] else (shutil.which(argv[0]) or argv[0])
        if exe != sys.executable:
            return f"another Python ({argv[0]}, not {sys.executable})"
        if not isinstance(env, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in env.items()
        ):
            return "the environment is not a mapping of strings"
        for key in sorted(set(env) | set(self.env)):
            if key.startswith(STARTUP_ENV_PREFIXES) and env.get(key) != self.env.get(key):
                return f"start-up variable {key} differs from the template's"
        if not isinstance(cwd, str) or not os.path.isdir(cwd):
            return f"no such folder: {cwd!r}"
        if os.path.realpath(cwd) != os.path.realpath(self.cwd) and "" in sys.path:
            moved = self._moved_modules(cwd)
            if moved:
                return f"{moved} would be imported from another file in {cwd}"
        return None

    def _moved_modules(self, cwd: str) -> str | None:
        """A preloaded package that ``sys.path`` (with ``''``) would find elsewhere from ``cwd``."""
        here = os.getcwd()
        try:
            os.chdir(cwd)
            for name in sorted({m.split(".")[0] for m in _PRELOAD_NAMES}):
                module = sys.modules.get(name)
                spec = importlib.machinery.PathFinder.find_spec(name, sys.path)
                if module is None or spec is None:
                    continue
                if os.path.realpath(spec.origin or "") != os.path.realpath(
                    getattr(module, "__file__", "") or ""
                ):
                    return name
        finally:
            os.chdir(here)
        return None

    # requests ------------------------------------------------------------

    def handle(self, conn: socket.socket) -> _KernelRequest | None:
        """Answer one request; returns in a forked child only (with what it must become)."""
        try:
            msg, fds, _flags, _addr = socket.recv_fds(conn, MAX_MESSAGE, 3)
        except OSError:
            return None
        conn.settimeout(REQUEST_TIMEOUT_S)  # the answer may take longer than the question
        try:
            uid = struct.unpack("3i", conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, 12))[1]
            if uid != os.getuid():
                self._reply(conn, {"ok": False, "error": "another user"})
                return None
            try:
                request = json.loads(msg.decode())
                op = request["op"]
            except (ValueError, KeyError, TypeError, UnicodeDecodeError):
                self._reply(conn, {"ok": False, "error": "malformed request"})
                return None
            if op == "ping":
                self._reply(conn, {"ok": True, "pid": self.pid, "threads": process.thread_count()})
            elif op == "children":
                self.reap()
                self._reply(conn, {"ok": True, "pids": sorted(self.children)})
            elif op == "status":
                try:
                    pid = int(request["pid"])
                except (KeyError, TypeError, ValueError):
                    self._reply(conn, {"ok": False, "error": "status needs a pid"})
                    return None
                self._reply(conn, {"ok": True, "returncode": self.returncode(pid)})
            elif op == "abandon":
                self._abandon(str(request.get("conn", "")))
                self._reply(conn, {"ok": True})
            elif op == "fork":
                return self._fork(conn, request, fds)
            else:
                self._reply(conn, {"ok": False, "error": f"unknown request {op!r}"})
            return None
        finally:
            if os.getpid() == self.pid:
                for fd in fds:
                    os.close(fd)

    def _abandon(self, conn_file: str) -> None:
        for pid, conn in list(self.children.items()):
            if conn == conn_file:
                with contextlib.suppress(OSError):
                    os.killpg(pid, signal.SIGKILL)

    @staticmethod
    def _reply(conn: socket.socket, reply: dict) -> None:
        conn.sendall(json.dumps(reply).encode())

    def _fork(self, conn, request, fds) -> _KernelRequest | None:
        argv, env, cwd = request.get("argv"), request.get("env"), request.get("cwd")
        reason = self.refusal(argv, env, cwd)
        if reason is None and len(fds) != 3:
            reason = "standard streams not passed"
        threads = process.thread_count()
        if reason is None and threads != 1:
            # fork copies only the calling thread; a lock another thread held would
            # stay held in the child for ever.
            reason = f"the template has {threads} threads"
        if reason is not None:
            self._reply(conn, {"ok": False, "error": reason})
            return None
        sys.stdout.flush()
        sys.stderr.flush()
        # Objects made so far are left alone by the child's collector, so its collections
        # do not write to (and copy) the shared pages; the collection first keeps the
        # template's own request garbage out of the frozen set (it scans only unfrozen
        # objects: cheap).
        gc.collect()
        gc.freeze()
        # SIGCHLD waits until the child is listed: a kernel that ended at once would
        # otherwise be reaped before it is listed, and listed as running for ever.
        signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGCHLD])
        try:
            pid = os.fork()
            if pid == 0:
                try:
                    return self._in_child(request, fds)
                except BaseException:  # a child must never go back to serving
                    os._exit(1)
            self.children[pid] = next((a for a in argv[4:5]), "")
        finally:
            if os.getpid() == self.pid:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGCHLD])
        try:
            self._reply(conn, {"ok": True, "pid": pid})
        except OSError:  # the caller gave up (timeout): nobody manages this kernel
            with contextlib.suppress(OSError):
                os.killpg(pid, signal.SIGKILL)
        return None

    def _in_child(self, request, fds) -> _KernelRequest:
        # First: the template's SIGCHLD handler would reap the kernel's own subprocesses.
        for signum, handler in _ORIGINAL_SIGNALS.items():
            signal.signal(signum, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, _ORIGINAL_MASK)
        os.setsid()  # as Popen(start_new_session=True): interrupts reach the kernel's group
        process.set_pdeathsig(signal.SIGKILL)
        if os.getppid() != self.pid:  # the template died before the line above
            os._exit(1)
        for target, fd in enumerate(fds):
            os.dup2(fd, target)
            os.close(fd)
        return _KernelRequest(list(request["argv"]), dict(request["env"]), str(request["cwd"]))


_ORIGINAL_SIGNALS: dict = {}
_ORIGINAL_MASK: set = set()
#: Modules of the template once ipykernel is imported (what a fresh kernel has when it
#: starts), and once everything is preloaded.
_KERNEL_MODULES: set = set()
_PRELOAD_NAMES: list = []
_PRELOADED_MODULES: set = set()


def _serve(sock_path: str, parent: int) -> _KernelRequest | None:
    """The template's life: preload, listen, fork. Returns only in a forked child."""
    template = _Template(parent)
    for signum in (signal.SIGCHLD, signal.SIGTERM, signal.SIGINT):
        _ORIGINAL_SIGNALS[signum] = signal.getsignal(signum)
    _ORIGINAL_MASK.update(signal.pthread_sigmask(signal.SIG_BLOCK, []))

    def stop(*_args):
        _remove(sock_path)
        os._exit(0)

    signal.signal(signal.SIGTERM, stop)
    # Ctrl-C in the terminal reaches the whole process group: the template ends with
    # its parent, not before it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    extra = [m.strip() for m in os.environ.get(PRELOAD_ENV, "").split(",") if m.strip()]
    _PRELOAD_NAMES[:] = [*PRELOAD_MODULES, *extra]
    for name in _PRELOAD_NAMES:
        try:
            __import__(name)
        except Exception as exc:  # a kernel that needs it imports it (and fails) itself
            print(f"avpviz forkserver: {name} not preloaded ({exc})", file=sys.stderr)
        if name.startswith("ipykernel."):
            _KERNEL_MODULES.update(sys.modules)
    template.preloaded = _preload_data()
    _PRELOADED_MODULES.update(sys.modules)
    _shutdown_blas_threads()
    # the warm-up page's garbage, freed, would stay resident here and so in every kernel
    # forked from here (about 15 MB each): collected and handed back first
    process.release_memory()
    gc.freeze()
    signal.signal(signal.SIGCHLD, template.reap)
    with socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET) as listener:
        listener.bind(sock_path + ".tmp")
        os.chmod(sock_path + ".tmp", 0o600)
        listener.listen(64)
        listener.settimeout(1.0)
        os.rename(sock_path + ".tmp", sock_path)  # appears only when ready
        try:
            while True:
                if os.getppid() != parent:
                    return None
                try:
                    conn, _ = listener.accept()
                except TimeoutError:
                    continue
                with conn:
                    conn.settimeout(FIRST_MESSAGE_TIMEOUT_S)
                    try:
                        child = template.handle(conn)
                    except Exception as exc:  # one bad request does not end the template
                        if os.getpid() != template.pid:
                            os._exit(1)
                        print(f"avpviz forkserver: request failed ({exc!r})", file=sys.stderr)
                        child = None
                if child is not None:
                    return child
        finally:
            if os.getpid() == template.pid:
                _remove(sock_path)


def _remove(sock_path: str) -> None:
    """Remove the socket and its private folder (when nothing else is in it)."""
    with contextlib.suppress(OSError):
        os.unlink(sock_path)
    with contextlib.suppress(OSError):
        os.rmdir(os.path.dirname(sock_path))


def _without_debugger() -> None:
    """Start the kernel without ipykernel's debugger (debugpy).

    Voila passes only the comm, kernel-info and shutdown messages of a page to its kernel
    (its ``allowed_message_types``), so a ``debug_request`` never arrives. Importing
    debugpy and pydevd for it took about a sixth of a page's kernel CPU (0.24 of 1.9 s
    profiled) and memory of its own in every kernel. ipykernel offers no switch: it makes
    the debugger whenever ``import debugpy`` works, and ``None`` in :data:`sys.modules`
    is how Python makes an import fail on purpose. Only this forked kernel is touched.
    """
    if "ipykernel.debugger" not in sys.modules:  # the template never imports it
        sys.modules["debugpy"] = None  # type: ignore[assignment]


def _become_kernel(request: _KernelRequest) -> None:
    """Run the kernel as ``python -m ipykernel_launcher ...`` would, in this forked child."""
    os.environ.clear()
    os.environ.update(request.env)
    os.chdir(request.cwd)
    time.tzset()
    import ipykernel_launcher  # its path is the launcher's argv[0]

    sys.argv = [ipykernel_launcher.__file__, *request.argv[3:]]
    sys.orig_argv = list(request.argv)
    process.set_cmdline(request.argv)
    try:
        import numpy

        numpy.random.seed()  # noqa: NPY002  the legacy global one, seeded from the OS in a fresh kernel
    except ImportError:
        pass
    from ipykernel.kernelapp import IPKernelApp

    _without_debugger()
    # IPKernelApp's defaults for these two are read from the environment when ipykernel is
    # imported, which in the template was before this kernel's environment existed.
    app = IPKernelApp.instance(
        parent_handle=int(os.environ.get("JPY_PARENT_PID") or 0),
        interrupt=int(os.environ.get("JPY_INTERRUPT_EVENT") or 0),
    )
    # The kernel lists the files of every module in sys.modules when it starts (for its
    # debugger), with hasattr(): that loads each not-yet-loaded lazy module (avpviz's
    # charts and models: scikit-learn, Altair, about 2.5 s of CPU), which a fresh kernel
    # does not have yet. They are set aside while it starts, and the list keeps the
    # modules a fresh kernel would have (the ipykernel ones), not the preloaded ones.
    lazy = {n: m for n, m in list(sys.modules.items()) if type(m).__name__ == "_LazyModule"}
    for name in lazy:
        del sys.modules[name]
    try:
        app.initialize(sys.argv[1:])
        kernel = getattr(app, "kernel", None)
        if kernel is not None and hasattr(kernel, "_kernel_modules"):
            kernel._kernel_modules = [
                m.__file__
                for n, m in sys.modules.copy().items()
                if (n in _KERNEL_MODULES or n not in _PRELOADED_MODULES)
                and getattr(m, "__file__", None)
            ]
    finally:
        sys.modules.update(lazy)
    # ipywidgets registers its comm targets when imported inside a kernel; the template
    # imported it before any kernel existed.
    widgets = sys.modules.get("ipywidgets")
    if widgets is not None and hasattr(widgets, "_handle_ipython"):
        widgets._handle_ipython()
    app.start()


def main(argv: list[str] | None = None) -> int:
    """``python -m avpviz.server.kernel_fork SOCKET PARENT_PID [PADDING]``: the template process."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) < 2:
        print("usage: python -m avpviz.server.kernel_fork SOCKET PARENT_PID", file=sys.stderr)
        return 2
    sock_path, parent = args[0], int(args[1])
    # Die with the process that started this one (it may be SIGKILLed).
    process.set_pdeathsig(signal.SIGTERM)
    if os.getppid() != parent:
        return 1
    # As ipykernel_launcher: the script's folder off sys.path while importing; then ''
    # where IPython's init_path puts it in a kernel (before the first site-packages).
    if sys.path and (sys.path[0] == "" or Path(sys.path[0]) == Path.cwd()):
        del sys.path[0]
    where = next(
        (
            i
            for i, p in enumerate(sys.path)
            if os.path.basename(p) in ("site-packages", "dist-packages")
        ),
        0,
    )
    sys.path.insert(where, "")
    request = _serve(sock_path, parent)
    if request is None:
        return 0
    _become_kernel(request)
    return 0


# --------------------------------------------------------------------------- client


def _request(path: str, message: dict, fds: list[int] | None = None, timeout=REQUEST_TIMEOUT_S):
    """Send one request to the template at ``path``; its reply (a dict)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET) as sock:
        sock.settimeout(timeout)
        sock.connect(path)
        data = json.dumps(message).encode()
        if len(data) > MAX_MESSAGE:
            raise ForkRefused(f"request of {len(data)} bytes, more than {MAX_MESSAGE}")
        socket.send_fds(sock, [data], fds or [])
        reply = sock.recv(MAX_MESSAGE)
    if not reply:
        raise ForkRefused("the template closed the connection")
    return json.loads(reply.decode())


class TemplateHandle:
    """A started template process (see :func:`start_template`), and requests to it."""

    def __init__(self, proc: subprocess.Popen, folder: str):
        self.proc = proc
        self.folder = folder
        self.path = os.path.join(folder, "template.sock")

    @property
    def pid(self) -> int:
        return self.proc.pid

    def wait_ready(self, timeout: float = READY_TIMEOUT_S) -> None:
        """Block until the template listens; :class:`ForkRefused` if it died or is late."""
        deadline = time.monotonic() + timeout
        while not os.path.exists(self.path):
            if self.proc.poll() is not None:
                raise ForkRefused(f"the template exited ({self.proc.returncode})")
            if time.monotonic() > deadline:
                raise ForkRefused(f"the template was not ready after {timeout:.0f} s")
            time.sleep(0.05)

    def call(self, message: dict, fds=None, timeout=REQUEST_TIMEOUT_S) -> dict:
        self.wait_ready()
        try:
            return _request(self.path, message, fds, timeout)
        except (OSError, ValueError) as exc:
            raise ForkRefused(f"the template did not answer ({exc})") from None

    def fork(self, argv: list[str], env: dict, cwd: str) -> int:
        """Fork a kernel; its pid. :class:`ForkRefused` with the reason when not forked."""
        devnull = os.open(os.devnull, os.O_RDONLY)  # the ordinary launch's stdin is closed
        try:
            try:
                reply = self.call(
                    {"op": "fork", "argv": argv, "env": env, "cwd": cwd},
                    [devnull, sys.stdout.fileno(), sys.stderr.fileno()],
                )
            except ForkRefused as exc:
                if "timed out" in str(exc) and len(argv) > 4:
                    with contextlib.suppress(ForkRefused):
                        self.call({"op": "abandon", "conn": argv[4]}, timeout=5)
                raise
        finally:
            os.close(devnull)
        if not reply.get("ok"):
            raise ForkRefused(str(reply.get("error", "refused")))
        return int(reply["pid"])

    def returncode(self, pid: int) -> int | None:
        """The exit code of an ended kernel (negative: killed by that signal), as Popen's."""
        return self.call({"op": "status", "pid": pid}, timeout=5).get("returncode")

    def children(self) -> list[int]:
        """Pids of the kernels forked and still running."""
        return list(self.call({"op": "children"}, timeout=5)["pids"])

    def ping(self) -> dict:
        return self.call({"op": "ping"}, timeout=5)

    def stop(self) -> None:
        """End the template (its kernels end with it) and remove its folder."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        shutil.rmtree(self.folder, ignore_errors=True)


def start_template(cwd: str | None = None, env: dict | None = None) -> TemplateHandle:
    """Start the template process (a child of this process); returns at once.

    Its socket is in a new 0700 folder under ``/tmp`` (a socket path must stay
    short). The padding argument leaves room for a kernel's command line in
    ``/proc/<pid>/cmdline`` (:func:`set_cmdline`).
    """
    root = "/tmp" if os.path.isdir("/tmp") else None
    folder = tempfile.mkdtemp(prefix="avpviz-fork-", dir=root)
    path = os.path.join(folder, "template.sock")
    proc = subprocess.Popen(
        [sys.executable, "-m", "avpviz.server.kernel_fork", path, str(os.getpid()), " " * 1024],
        cwd=cwd,
        env=env,
        stdin=subprocess.DEVNULL,
    )
    return TemplateHandle(proc, folder)


#: The template of this process (set by :func:`use_template`); None: kernels launch as usual.
_TEMPLATE: TemplateHandle | None = None


def use_template(template: TemplateHandle | None) -> None:
    """Make :class:`ForkingProvisioner` in this process fork from ``template`` (None: never)."""
    global _TEMPLATE
    _TEMPLATE = template


def register_provisioner() -> None:
    """Make the provisioner known to jupyter_client in this process, without a reinstall."""
    from importlib.metadata import EntryPoint

    from jupyter_client.provisioning.factory import KernelProvisionerFactory

    KernelProvisionerFactory.provisioners[PROVISIONER_NAME] = EntryPoint(
        PROVISIONER_NAME,
        "avpviz.server.kernel_fork:ForkingProvisioner",
        KernelProvisionerFactory.GROUP_NAME,
    )


# --------------------------------------------------------------------------- kernels


class ForkedKernel:
    """A forked kernel, with the part of :class:`subprocess.Popen` jupyter_client uses.

    The kernel is the template's child, not this process's: it is watched through
    a pidfd (``os.pidfd_open``: no mistake if its pid is reused) or, without one,
    ``kill(pid, 0)`` and its ``/proc`` state; its exit code comes from the template.
    """

    stdin = stdout = stderr = None

    def __init__(self, pid: int, template: TemplateHandle | None):
        self.pid = pid
        self.returncode: int | None = None
        self._template = template
        self._pidfd: int | None = None
        with contextlib.suppress(AttributeError, OSError):
            self._pidfd = os.pidfd_open(pid)

    def _alive(self) -> bool:
        if self._pidfd is not None:
            readable, _, _ = select.select([self._pidfd], [], [], 0)
            return not readable
        try:
            os.kill(self.pid, 0)
            return process.stat_fields(self.pid)[0] != "Z"  # ended, not yet reaped by the template
        except (ProcessLookupError, FileNotFoundError):
            return False
        except PermissionError:
            return True

    def poll(self) -> int | None:
        """The exit code once the kernel has ended, else None."""
        if self.returncode is None and not self._alive():
            code = None
            if self._template is not None:
                with contextlib.suppress(ForkRefused):
                    code = self._template.returncode(self.pid)
            # 1 when the template that knew it is gone (it ends only with the server)
            self.returncode = 1 if code is None else int(code)
            if self._pidfd is not None:
                os.close(self._pidfd)
                self._pidfd = None
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"kernel {self.pid}", timeout or 0)
            time.sleep(0.02)
        return self.returncode  # type: ignore[return-value]  # set by poll

    def send_signal(self, signum: int) -> None:
        if self.poll() is not None:
            return
        if self._pidfd is not None:
            signal.pidfd_send_signal(self._pidfd, signum)
        else:
            os.kill(self.pid, signum)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


try:
    from jupyter_client.provisioning import LocalProvisioner
except ImportError:  # pragma: no cover  jupyter_client is a dependency of the app
    LocalProvisioner = object


class ForkingProvisioner(LocalProvisioner):
    """A :class:`LocalProvisioner` whose kernels are forked from the template.

    Falls back to the ordinary launch, with one log line, whenever the template
    is absent, refuses (the reason is logged) or does not answer in time.
    """

    forked = False

    async def launch_kernel(self, cmd: list[str], **kwargs: Any):
        template, reason = _TEMPLATE, None
        if template is None:
            reason = "no template process"
        elif any(kwargs.get(k) is not None for k in ("stdin", "stdout", "stderr")):
            reason = "redirected standard streams"
        else:
            env = dict(os.environ if kwargs.get("env") is None else kwargs["env"])
            if not kwargs.get("independent"):
                env["JPY_PARENT_PID"] = str(os.getpid())  # as jupyter_client's launcher sets
            cwd = str(kwargs.get("cwd") or os.getcwd())
            argv = [os.path.expanduser(a) for a in cmd]
            try:
                pid = await asyncio.to_thread(template.fork, argv, env, cwd)
            except ForkRefused as exc:
                reason = str(exc)
            else:
                self.process = ForkedKernel(pid, template)  # Popen-like
                self.pid = self.pgid = pid  # its own session: group id == pid
                self.cwd = cwd
                self.forked = True
                return self.connection_info
        self.log.warning("avpviz: kernel not forked (%s): ordinary launch", reason)
        return await super().launch_kernel(cmd, **kwargs)

    async def send_signal(self, signum: int) -> None:
        proc = self.process
        if not isinstance(proc, ForkedKernel):
            return await super().send_signal(signum)
        if proc.poll() is not None:
            return None
        # The kernel leads its own process group (setsid): the signal reaches its
        # subprocesses too, as LocalProvisioner's. The pidfd check above makes sure
        # the group is still this kernel's.
        try:
            os.killpg(proc.pid, signum)
        except OSError:
            proc.send_signal(signum)
        return None


if __name__ == "__main__":
    sys.exit(main())
