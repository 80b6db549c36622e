"""Serve ``app.ipynb`` with Voila (``avpviz app``), bounded for a classroom.

``avpviz app`` runs Voila standalone in a child process (this module's
``__main__``) with these additions, each measured on a classroom-sized load (docs/serving.md):

- a bound on the kernels one server starts (:func:`default_max_kernels` from
  the memory of the process's own cgroup, :func:`memory_limit`); a page request
  beyond it gets a "server full, retry in a moment" page (HTTP 503), not a kernel;
- ``Host`` headers checked against an allow-list (:func:`host_allowed`) and
  cross-site sub-requests refused (:func:`cross_site_refused`), so another web
  page cannot make a visitor's browser start kernels here;
- kernels over the IPC transport (no TCP ports for concurrent starts to race
  for), a start that fails retried once, and output waits sized for a loaded
  server;
- the ``avpviz`` Voila template: no render-blocking CDN request, and a watcher
  that shows a message (CSS class ``avp-disconnected``) when the page's session
  is cut off;
- kernel websockets without Nagle's delay, and kernels no page is connected to
  culled (both also a Jupyter Server extension for Binder);
- on Linux, kernels forked from a template process that has imported ipykernel,
  numpy, pandas, ipywidgets and :mod:`avpviz.ui` and read the bundled data once
  (:mod:`avpviz.server.kernel_fork`; ``--no-fork`` turns it off).
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from avpviz.errors import AVPDataError
from avpviz.server import process

# avpviz.server.kernel_fork.PROVISIONER_NAME (that module imports jupyter_client: imported when used).
FORK_PROVISIONER = "avpviz-fork"


#: avpviz.server.kernel_fork.WARM_ENV: "0" and the fork parent does not build the app's page
#: ahead (that module imports jupyter_client: not imported here).
FORK_WARM_ENV = "AVPVIZ_FORK_WARM"


def builds_app_page(notebook: Path) -> bool:
    """Whether ``notebook`` builds avpviz's page: one of its code cells makes an ``AppState``.

    The fork parent builds the default page once so that each page's kernel finds its
    charts built (:func:`avpviz.ui.warm.warm_page`, about 3 s of CPU at every start); for
    another notebook that is work no page uses. An unreadable notebook counts as the app
    (Voila reports what is wrong with it).
    """
    import json

    try:
        cells = json.loads(Path(notebook).read_text(encoding="utf-8"))["cells"]
        code = "\n".join("".join(c["source"]) for c in cells if c.get("cell_type") == "code")
    except (OSError, ValueError, KeyError, TypeError):
        return True
    return "AppState" in code


def find_notebook() -> Path:
    """``app.ipynb``: ``$AVPVIZ_APP``, beside the package (a checkout), or in the current folder."""
    env = os.environ.get("AVPVIZ_APP")
    candidates = [Path(env)] if env else []
    candidates += [Path(__file__).resolve().parents[1] / "app.ipynb", Path.cwd() / "app.ipynb"]
    for path in candidates:
        if path.is_file():
            return path
    raise AVPDataError("app.ipynb not found (run from the avpviz checkout)", "app")


# The Voila settings every way of serving shares (`avpviz app`, binder/postBuild, deploy/):
# one file, package data. Why each value:
# - VoilaExecutor.iopub_timeout 60 s: Voila's default (4 s) left 4 of 15 and 19 of 20
#   pages opened together half-drawn without a message; 60 s let all 20 finish. An output
#   still missing after it is an error the page shows (raise_on_iopub_timeout).
# - KernelRestarter.time_to_dead 0.5 s: how often the server checks that each kernel is
#   alive (jupyter_client's default 3 s): a dead kernel's page is told within about this.
#   restart_limit 0: a restarted kernel has none of the page's state, and a notebook run
#   waiting on it would wait for ever; the server reports it dead, the page says so.
# - MappingKernelManager.cull_idle_timeout 120 s, every 30 s: kernels no page is
#   connected to are shut down (a closed tab's kernel, about 300 MB, is otherwise kept).
# - VoilaConfiguration.show_tracebacks false: tracebacks stay in the server log.
CONFIG_DIR = Path(__file__).resolve().parent / "config"
VOILA_CONFIG: dict = json.loads((CONFIG_DIR / "voila.json").read_text())

CULL_IDLE_S = int(VOILA_CONFIG["MappingKernelManager"]["cull_idle_timeout"])
CULL_INTERVAL_S = int(VOILA_CONFIG["MappingKernelManager"]["cull_interval"])


# Below this much memory [bytes] `avpviz app` keeps no preheated kernel: the page's kernel
# after training all seven models (about 460 MB), the ready one (about 320 MB) and Voila
# (about 100 MB) would not fit in a 1 GB Binder-sized machine with room to spare.
PREHEAT_MIN_MEMORY = 2 * 1024**3

# What one page's kernel may come to [bytes]: about 460 MB measured after training all
# seven classifiers on the bundled data (benchmarks/README.md), rounded up.
KERNEL_MEMORY = 512 * 1024**2
# Kept free for Voila itself (about 100 MB) and the rest of the machine [bytes].
SERVER_MEMORY = 512 * 1024**2
# The default bound never exceeds this many kernels, however large the machine: beyond
# it the two cores, not memory, are what runs out (benchmarks/README.md).
MAX_KERNELS_CAP = 40

#: Voila's output wait after a cell's reply [s] (see CONFIG_DIR above).
IOPUB_TIMEOUT_S = float(VOILA_CONFIG["VoilaExecutor"]["iopub_timeout"])
#: How often the server checks that each kernel is alive [s].
KERNEL_POLL_S = float(VOILA_CONFIG["KernelRestarter"]["time_to_dead"])
# A page request beyond the kernel bound is asked to come back after this long [s].
RETRY_AFTER_S = 15

# The Voila template shipped with avpviz (package data): <root>/voila/templates/avpviz.
TEMPLATE_NAME = VOILA_CONFIG["VoilaConfiguration"]["template"]
TEMPLATE_ROOT = Path(__file__).resolve().parent / "templates"


def default_max_kernels(limit: int | None) -> int:
    """How many kernels a server with ``limit`` bytes of memory may run [count].

    ``(limit - SERVER_MEMORY) // KERNEL_MEMORY``, at least 1, at most
    :data:`MAX_KERNELS_CAP` (also when the memory is unknown).
    """
    if limit is None:
        return MAX_KERNELS_CAP
    return int(min(MAX_KERNELS_CAP, max(1, (limit - SERVER_MEMORY) // KERNEL_MEMORY)))


# --------------------------------------------------------------------------- options


@dataclass(frozen=True)
class ServeOptions:
    """How ``avpviz app`` serves the notebook.

    Parameters
    ----------
    host : str
        Address to listen on (``127.0.0.1``: this machine only; ``0.0.0.0``: every
        interface, for a class network).
    port : int
        TCP port [1-65535].
    pool : int
        Preheated kernels kept ready (each has already run the notebook, about
        320 MB idle) [count]; 0 turns the pool off.
    max_kernels : int
        Most kernels the server runs at once, the pool included [count]; page
        requests beyond it get a "server full" page.
    allow_hosts : tuple of str
        Host names accepted in the ``Host`` header besides ``localhost``, this
        machine's names and IP addresses.
    token : str or None
        Shared token students add once as ``?token=...`` (Voila's own token
        mechanism); None for no token.
    open_browser : bool
        Open the app in a browser on start.
    fork : bool
        Fork page kernels from a pre-imported template process
        (:mod:`avpviz.server.kernel_fork`); Linux only, ignored elsewhere.
    """

    host: str = "127.0.0.1"
    port: int = 8866
    pool: int = 1
    max_kernels: int = MAX_KERNELS_CAP
    allow_hosts: tuple[str, ...] = ()
    token: str | None = None
    open_browser: bool = False
    fork: bool = True

    def __post_init__(self):
        if not 0 < self.port < 65536:
            raise AVPDataError(f"port must be 1-65535, not {self.port}", "app")
        if self.pool < 0:
            raise AVPDataError(f"--pool must be 0 or more, not {self.pool}", "app")
        if self.max_kernels < 1:
            raise AVPDataError(f"--max-kernels must be at least 1, not {self.max_kernels}", "app")
        if self.pool >= self.max_kernels:
            raise AVPDataError(
                f"--pool {self.pool} leaves no kernel for a page under --max-kernels "
                f"{self.max_kernels} (the pool counts towards the bound)",
                "app",
            )
        try:
            socket.getaddrinfo(self.host, None, flags=socket.AI_NUMERICHOST)
        except (socket.gaierror, UnicodeError):
            raise AVPDataError(
                f"--host must be an IP address such as 127.0.0.1 or 0.0.0.0, not {self.host!r}",
                "app",
            ) from None
        for name in self.allow_hosts:
            if not name or any(c in name for c in " /:@\\"):
                raise AVPDataError(f"--allow-host takes a host name, not {name!r}", "app")
        if self.token is not None and (len(self.token) < 8 or not self.token.isprintable()):
            raise AVPDataError("--token must be at least 8 printable characters", "app")


def _jupyter_server_extension_points():
    """The Jupyter Server extension (Binder's postBuild turns it on): the fixes below."""
    return [{"module": "avpviz.server.launch"}]


def _load_jupyter_server_extension(serverapp) -> None:
    """The fixes of ``avpviz app`` under Jupyter Server (Binder): no Nagle, closed tabs'
    kernels shut down, culling of the rest."""
    from avpviz.server.guards import accept_shutdown_beacon, nodelay_kernel_websockets

    if nodelay_kernel_websockets():
        serverapp.log.info("avpviz: kernel websockets send without Nagle delay (TCP_NODELAY)")
    if accept_shutdown_beacon():
        serverapp.log.info("avpviz: a closing Voila tab shuts its kernel down")
    km = serverapp.kernel_manager
    if getattr(km, "cull_idle_timeout", None) == 0:  # an explicit setting is left alone
        km.cull_idle_timeout, km.cull_interval = CULL_IDLE_S, CULL_INTERVAL_S
        serverapp.log.info(
            f"avpviz: kernels with no page connected culled after {CULL_IDLE_S} s idle"
        )


def install_template(prefix: str | os.PathLike | None = None) -> Path:
    """Copy the ``avpviz`` Voila template to ``<prefix>/share/jupyter/voila/templates``.

    For Voila as a Jupyter Server extension (Binder), which finds templates only
    in Jupyter's data directories; ``avpviz app`` needs no copy. Returns the
    template's new directory.
    """
    prefix = Path(sys.prefix if prefix is None else prefix)
    target = prefix / "share" / "jupyter" / "voila" / "templates" / TEMPLATE_NAME
    shutil.copytree(
        TEMPLATE_ROOT / "voila" / "templates" / TEMPLATE_NAME, target, dirs_exist_ok=True
    )
    return target


# --------------------------------------------------------------------------- command


def voila_command(notebook: Path, options: ServeOptions | None = None) -> list[str]:
    """The command line that serves the notebook with Voila, standalone.

    It runs this module (Voila with :func:`install_guards` and
    :func:`nodelay_kernel_websockets`). With ``options.pool`` > 0, Voila keeps
    that many kernels that have already run the notebook (Voila's
    preheated-kernel pool), so a page request gets a ready app instead of
    waiting about 6 s for imports, data and charts (benchmarks/README.md);
    each costs one idle kernel (about 320 MB) and is refilled 5 s after use.
    The bound, allow-list and token go to the child in its environment
    (:func:`child_environment`), not on its command line where ``ps`` shows it.
    """
    options = options or ServeOptions()
    cmd = [
        sys.executable,
        "-m",
        "avpviz.server.launch",
        str(notebook),
        f"--port={options.port}",
        # The asked port or none: Voila's default moves to the next free port silently,
        # while the printed address (and the kernels' query websocket) name this one.
        "--Voila.port_retries=0",
        f"--Voila.ip={options.host}",
        # Kernel starts counted against the bound and retried once (avpviz.server.guards).
        "--VoilaConfiguration.multi_kernel_manager_class=avpviz.server.guards.BoundedKernelManager",
    ]
    if os.name == "posix":
        # Kernels over Unix sockets in Voila's private connection folder: concurrent TCP
        # starts raced for the same port (zmq "Address already in use") and left a
        # request hanging; loopback TCP is also readable by every local user. The folder
        # goes under /tmp: a socket path must stay under 104 bytes (macOS's $TMPDIR is
        # long). Windows has no IPC transport in ZeroMQ and keeps TCP.
        cmd += ["--KernelManager.transport=ipc"]
        if Path("/tmp").is_dir():
            cmd += ["--Voila.connection_dir_root=/tmp"]
    if options.pool > 0:
        # The refill waits 5 s so it does not compete with the browser drawing the page
        # it just served (two cores).
        cmd += [
            "--preheat_kernel=True",
            f"--pool_size={options.pool}",
            "--VoilaKernelManager.fill_delay=5",
        ]
    if options.fork and fork_available():
        # Kernels forked from a template that has done the imports and read the data
        # once (avpviz.server.kernel_fork): 0.7-0.8 s of kernel CPU per page instead of 2.3-2.8 s
        # (benchmarks/README.md).
        cmd += [f"--KernelProvisionerFactory.default_provisioner_name={FORK_PROVISIONER}"]
    if not options.open_browser:
        cmd.append("--no-browser")
    return cmd


def child_environment(options: ServeOptions, base: Mapping[str, str] | None = None) -> dict:
    """The environment of the Voila child: template path, bound, allow-list; never the token.

    The token goes to the child through a pipe (:func:`token_pipe`): a process's
    environment stays readable (``/proc/<pid>/environ``) for its whole life, even
    after ``os.environ.pop``, and every kernel and worker would inherit it.
    """
    env = dict(os.environ if base is None else base)
    env["JUPYTER_PATH"] = os.pathsep.join(
        p for p in (str(TEMPLATE_ROOT), env.get("JUPYTER_PATH", "")) if p
    )
    # Voila reads voila.json from Jupyter's config path: the shared settings (CONFIG_DIR).
    env["JUPYTER_CONFIG_PATH"] = os.pathsep.join(
        p for p in (str(CONFIG_DIR), env.get("JUPYTER_CONFIG_PATH", "")) if p
    )
    env["AVPVIZ_MAX_KERNELS"] = str(options.max_kernels)
    env["AVPVIZ_ALLOW_HOSTS"] = ",".join(options.allow_hosts)
    env.pop("AVPVIZ_TOKEN", None)
    env.pop(TOKEN_FD_VARIABLE, None)
    return env


#: The variable that tells the Voila child which inherited file descriptor holds the token.
TOKEN_FD_VARIABLE = "AVPVIZ_TOKEN_FD"


def token_pipe(token: str) -> int:
    """A pipe's reading end holding ``token`` (the writing end closed): for the child."""
    read_end, write_end = os.pipe()
    with os.fdopen(write_end, "w") as f:
        f.write(token)  # a token is far below a pipe's buffer: never blocks
    return read_end


def read_token_pipe(environ=os.environ) -> str | None:
    """The token the parent passed (:func:`token_pipe`), read once; the variable removed."""
    fd = environ.pop(TOKEN_FD_VARIABLE, None)
    if fd is None:
        return None
    with os.fdopen(int(fd)) as f:
        return f.read() or None


def read_token_file(path: str | os.PathLike) -> str:
    """The token in ``path`` (its first line, spaces stripped), for ``--token-file``."""
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise AVPDataError(
            f"--token-file {path}: cannot read it ({exc.__class__.__name__})"
        ) from None
    token = lines[0].strip() if lines else ""
    if not token:
        raise AVPDataError(f"--token-file {path}: the file is empty")
    return token


def port_free(host: str, port: int) -> bool:
    """Whether ``host:port`` can be listened on now (as Tornado binds: ``SO_REUSEADDR``)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError:
            return False
    return True


def served_address(options: ServeOptions) -> str:
    """The address students open: the one served (not ``localhost``, which may be ``::1``)."""
    host = socket.gethostname() if options.host == "0.0.0.0" else options.host
    host = f"[{host}]" if ":" in host else host
    return f"http://{host}:{options.port}/"


def options_from_args(args, limit: int | None) -> tuple[ServeOptions, list[str]]:
    """:class:`ServeOptions` from ``avpviz app``'s arguments, and notes for stderr."""
    notes = []
    max_kernels = args.max_kernels if args.max_kernels is not None else default_max_kernels(limit)
    explicit = args.pool is not None
    pool = 0 if args.no_preheat else (args.pool if explicit else 1)
    if pool and not explicit and limit is not None and limit < PREHEAT_MIN_MEMORY:
        pool = 0
        notes.append(
            f"{limit / 2**30:.1f} GiB of memory: no preheated kernel "
            "(each page load runs the notebook, about 6 s)"
        )
    if pool and pool >= max_kernels and not explicit:
        pool = max_kernels - 1
    if getattr(args, "token", None) is not None:
        raise AVPDataError(
            "--token shows the token to every user of this machine (ps): put it in a file "
            "and use --token-file FILE, or set $AVPVIZ_TOKEN",
        )
    token_file = getattr(args, "token_file", None)
    token = read_token_file(token_file) if token_file else (os.environ.get("AVPVIZ_TOKEN") or None)
    options = ServeOptions(
        host=args.host,
        port=args.port,
        pool=pool,
        max_kernels=max_kernels,
        allow_hosts=tuple(args.allow_host or ()),
        token=token,
        open_browser=not args.no_browser,
        fork=not getattr(args, "no_fork", False),
    )
    return options, notes


def main(args) -> int:
    """Entry point of ``avpviz app``: blocks until Voila stops."""
    notebook = find_notebook()
    limit = process.memory_limit()
    options, notes = options_from_args(args, limit)
    if not port_free(options.host, options.port):
        raise AVPDataError(
            f"port {options.port} on {options.host} is in use (another server?): "
            "stop it or choose another --port",
        )
    for note in notes:
        print(note, file=sys.stderr)
    mem = "unknown memory" if limit is None else f"{limit / 2**30:.1f} GiB"
    print(
        f"at most {options.max_kernels} kernels ({mem}), {options.pool} preheated",
        file=sys.stderr,
    )
    suffix = f"?token={options.token}" if options.token else ""
    # The one place the token is shown: the teacher's terminal.
    print(f"serving {notebook.name} on {served_address(options)}{suffix}", file=sys.stderr)
    if options.host not in ("127.0.0.1", "::1", "localhost"):
        print(
            "listening beyond this machine: plain HTTP; see the README's 'Serving a class'",
            file=sys.stderr,
        )
    env = child_environment(options)
    if not builds_app_page(notebook):
        env.setdefault(FORK_WARM_ENV, "0")
    fds: tuple[int, ...] = ()
    if options.token:
        fds = (token_pipe(options.token),)
        env[TOKEN_FD_VARIABLE] = str(fds[0])
    try:
        proc = subprocess.Popen(
            voila_command(notebook, options),
            cwd=notebook.parent,
            env=env,
            pass_fds=fds,
            # A SIGKILL of this process ends Voila too (SIGTERM: it stops its kernels),
            # so no orphan keeps serving on the port.
            preexec_fn=functools.partial(die_with_parent, os.getpid()),
        )
    finally:
        for fd in fds:
            os.close(fd)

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


def die_with_parent(parent: int, signum: int = signal.SIGTERM) -> None:
    """In a child before ``exec``: receive ``signum`` when ``parent`` dies (Linux).

    A parent that died before the request was made means exit at once.
    """
    process.set_pdeathsig(signum)
    if os.getppid() != parent:
        os._exit(1)


def fork_available() -> bool:
    """Whether page kernels can be forked from a template here: Linux (``fork``, ``prctl``, ``/proc``)."""
    return sys.platform.startswith("linux") and hasattr(os, "fork")


def start_fork_template():
    """Start the kernel template (:mod:`avpviz.server.kernel_fork`) of this Voila process.

    Started before Voila, after the token left the environment (the template's
    environment is the one its kernels are checked against). It imports while
    Voila starts; a kernel launched before it is ready waits for it. Stopped,
    with its folder removed, when this process exits; a killed process's
    template ends by itself (parent-death signal).
    """
    import atexit

    from avpviz.server import kernel_fork

    kernel_fork.register_provisioner()
    try:
        template = kernel_fork.start_template(cwd=os.getcwd())
    except OSError as exc:
        print(f"avpviz: no kernel template ({exc}): kernels start as usual", file=sys.stderr)
        return None
    kernel_fork.use_template(template)
    atexit.register(template.stop)
    return template


def _child_main() -> int:
    """What :func:`voila_command` runs: Voila with avpviz's guards."""
    max_kernels = int(os.environ.pop("AVPVIZ_MAX_KERNELS", MAX_KERNELS_CAP))
    hosts = [h for h in os.environ.pop("AVPVIZ_ALLOW_HOSTS", "").split(",") if h]
    # The token comes through a pipe, never the environment, which kernels (and notebook
    # code) would inherit; it joins this process's own argv, not its command line.
    token = read_token_pipe()
    if token:
        sys.argv.append(f"--Voila.token={token}")
    template = None
    if f"--KernelProvisionerFactory.default_provisioner_name={FORK_PROVISIONER}" in sys.argv:
        # First, so that it imports while this process imports Voila and Jupyter Server.
        template = start_fork_template()
    from avpviz.server import guards

    budget = guards.install_guards(max_kernels, hosts)

    # The preheated pool's refill is bounded too: Voila builds its kernel manager class
    # with voila_kernel_manager_factory, and the pool's fill_if_needed is defined there.
    from voila import voila_kernel_manager

    original_factory = voila_kernel_manager.voila_kernel_manager_factory

    def factory(*args, **kwargs):
        cls = original_factory(*args, **kwargs)
        return guards.bound_pool_refill(cls, budget) if hasattr(cls, "fill_if_needed") else cls

    voila_kernel_manager.voila_kernel_manager_factory = factory
    import voila.app

    voila.app.voila_kernel_manager_factory = factory
    if template is not None:
        # The server answers once kernels can be forked: a page request in the meantime
        # would wait for the template without a byte of answer (a client giving up after
        # 2 s and retrying started a second kernel).
        from avpviz.server import kernel_fork

        try:
            template.wait_ready()
        except kernel_fork.ForkRefused as exc:
            # No kernel waits for it again: every launch is the ordinary one.
            kernel_fork.use_template(None)
            template.stop()
            print(f"avpviz: {exc}: kernels start as usual", file=sys.stderr)
    return voila.app.main()


if __name__ == "__main__":
    sys.exit(_child_main())
