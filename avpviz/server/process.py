"""Helpers on this process as the operating system sees it: limits, signals, memory.

One place for what the launcher, the kernel fork and the training worker each need from
Linux: the memory limit of this process's cgroup (v1 or v2) and its out-of-memory kills,
a signal on the parent's death (``prctl``), the out-of-memory score, ``/proc`` fields, and
handing freed memory back to the system (``malloc_trim``). Elsewhere each returns a
neutral answer (None, False) instead of failing.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import logging
import os
import sys
from pathlib import Path

#: ``prctl`` option: a signal sent to this process when its parent thread ends (Linux).
PR_SET_PDEATHSIG = 1


# --------------------------------------------------------------------------- cgroups


def _read_limit(path: Path) -> int | None:
    """A cgroup memory limit file [bytes]; None when unreadable or unlimited."""
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    # cgroup v2 says "max"; v1 says a huge number (about 2**63) when unlimited.
    if text.isdigit() and int(text) < 2**60:
        return int(text)
    return None


def cgroup_memory_limit(
    proc_cgroup: str | os.PathLike = "/proc/self/cgroup",
    cgroup_root: str | os.PathLike = "/sys/fs/cgroup",
) -> int | None:
    """The memory limit of this process's own cgroup [bytes], v1 or v2.

    Reads the process's cgroup path from ``proc_cgroup`` (``0::/path`` for v2,
    ``N:memory:/path`` or ``N:...,memory,...:/path`` for v1) and takes the
    smallest limit set on that cgroup or any of its ancestors
    (``memory.max`` for v2, ``memory/.../memory.limit_in_bytes`` for v1): a
    parent's limit binds its children. A container that hides the host's
    cgroup tree (its cgroup namespace shows ``/``) is read at the root.

    Parameters
    ----------
    proc_cgroup : path-like
        The ``/proc/<pid>/cgroup`` file to read.
    cgroup_root : path-like
        Where the cgroup file systems are mounted.

    Returns
    -------
    int or None
        The limit [bytes], or None when no limit is set or none can be read.
    """
    root = Path(cgroup_root)
    try:
        lines = Path(proc_cgroup).read_text().splitlines()
    except OSError:
        return None
    limits = []
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        _, controllers, rel = parts
        if controllers == "":  # v2: one unified hierarchy
            base, name = root, "memory.max"
        elif "memory" in controllers.split(","):
            base, name = root / "memory", "memory.limit_in_bytes"
        else:
            continue
        rel_path = Path(rel.strip() or "/")
        # The cgroup and each ancestor up to the mount point.
        chain = [rel_path, *rel_path.parents] if rel_path != Path("/") else [rel_path]
        for part in chain:
            directory = base / str(part).lstrip("/")
            limit = _read_limit(directory / name)
            if limit is not None:
                limits.append(limit)
    return min(limits) if limits else None


def memory_limit(
    proc_cgroup: str | os.PathLike = "/proc/self/cgroup",
    cgroup_root: str | os.PathLike = "/sys/fs/cgroup",
) -> int | None:
    """The memory this process may use [bytes]: its own cgroup's limit, else physical RAM.

    The smaller of the two when both are known (a limit above the machine's RAM
    binds nothing). None when neither can be read. See :func:`cgroup_memory_limit`.
    """
    try:
        ram = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        ram = None
    limit = cgroup_memory_limit(proc_cgroup, cgroup_root)
    known = [v for v in (limit, ram) if v is not None]
    return min(known) if known else None


def oom_kills() -> int | None:
    """Out-of-memory kills counted in this process's memory cgroup, or None (unreadable).

    cgroup v2: ``oom_kill`` of ``memory.events``; v1: of ``memory.oom_control``. A
    container sees its own cgroup at the root of ``/sys/fs/cgroup``, so the file
    there is tried too.
    """
    try:
        with open("/proc/self/cgroup") as f:
            lines = [line.split(":", 2) for line in f.read().splitlines()]
    except OSError:
        return None
    where = []
    for _n, controllers, rel in (p for p in lines if len(p) == 3):
        if controllers == "":
            where += [os.path.join("/sys/fs/cgroup", rel.lstrip("/"), "memory.events")]
        elif "memory" in controllers.split(","):
            base = "/sys/fs/cgroup/memory"
            where += [os.path.join(base, rel.lstrip("/"), "memory.oom_control")]
            where += [os.path.join(base, "memory.oom_control")]
    where += ["/sys/fs/cgroup/memory.events"]
    for path in where:
        try:
            with open(path) as f:
                for line in f:
                    key, _, value = line.partition(" ")
                    if key == "oom_kill":
                        return int(value)
        except (OSError, ValueError):
            continue
    return None


# --------------------------------------------------------------------------- signals, /proc


def thread_count() -> int:
    """Threads of this process [count], from ``/proc/self/task``."""
    return len(os.listdir("/proc/self/task"))


def set_pdeathsig(signum: int) -> bool:
    """Ask Linux to send ``signum`` to this process when its parent thread ends."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def stat_fields(pid: int | str = "self") -> list[str]:
    """Fields of ``/proc/<pid>/stat`` from the state on (field 3 is index 0)."""
    text = Path(f"/proc/{pid}/stat").read_text()
    return text.rsplit(")", 1)[1].split()


def parent_pid(pid: int) -> int:
    """The parent of process ``pid`` (from ``/proc``)."""
    return int(stat_fields(pid)[1])


def set_cmdline(argv: list[str]) -> bool:
    """Make ``/proc/self/cmdline`` (what ``ps`` shows) read ``argv``.

    Writes into the process's original argument area (its bounds are fields 48
    and 49 of ``/proc/self/stat``), as ``setproctitle`` does; the template is
    started with a long padding argument so that a kernel's command line fits.
    Returns False (nothing written) when it does not fit.
    """
    try:
        fields = stat_fields()
        start, end = int(fields[45]), int(fields[46])
    except (OSError, ValueError, IndexError):
        return False
    data = b"\0".join(os.fsencode(a) for a in argv) + b"\0"
    if start <= 0 or len(data) > end - start:
        return False
    ctypes.memmove(start, data.ljust(end - start, b"\0"), end - start)
    return True


def raise_oom_score(value: int = 1000) -> None:
    """Make this process the out-of-memory killer's choice before others (``oom_score_adj``).

    Raising one's own ``oom_score_adj`` needs no privilege (Linux); elsewhere, or
    where ``/proc`` is read-only, nothing changes.
    """
    try:
        with open("/proc/self/oom_score_adj", "w") as f:
            f.write(str(int(value)))
    except OSError:
        pass


def lower_priority(nice: int) -> int:
    """Make this process yield the CPU to interactive ones: batch work (training).

    Adds ``nice`` to the niceness of each of its threads (threads started afterwards
    inherit it).
    Linux with autogroup scheduling (``/proc/sys/kernel/sched_autogroup_enabled``) shares
    the CPU between *sessions* first, whatever the niceness inside them: a process that
    must yield to other sessions (other pages' kernels, a browser) starts its own session
    (``os.setsid``) and sets that session's autogroup niceness too. Raising niceness
    needs no privilege. Returns the niceness now (unchanged where not possible).
    """
    if nice <= 0:
        return os.getpriority(os.PRIO_PROCESS, 0)
    with contextlib.suppress(OSError):
        os.setsid()  # a group leader already (not a spawned worker) keeps its session
    with contextlib.suppress(OSError, AttributeError):
        now = os.nice(nice)
        # Linux applies it to the calling thread only: the threads already running (BLAS's
        # pool, started when numpy was imported) are given the same niceness.
        with contextlib.suppress(OSError):
            for task in os.listdir("/proc/self/task"):
                with contextlib.suppress(OSError, ValueError):
                    os.setpriority(os.PRIO_PROCESS, int(task), now)
    with contextlib.suppress(OSError):
        with open("/proc/self/autogroup", "w") as f:
            f.write(str(min(19, os.getpriority(os.PRIO_PROCESS, 0))))
    return os.getpriority(os.PRIO_PROCESS, 0)


# --------------------------------------------------------------------------- memory


def release_memory() -> bool:
    """Hand the memory a finished computation freed back to the system.

    A training run leaves tens of MB of freed blocks in the allocator's arenas
    (one per worker thread), which the kernel keeps holding for as long as the
    page is open: measured here, training all seven models left 433 MB, 379 MB
    after this. Runs the garbage collector, then glibc's ``malloc_trim(0)``.

    Returns
    -------
    bool
        True when ``malloc_trim`` ran (glibc); False elsewhere (macOS, musl,
        Windows), where only the garbage collector ran.
    """
    gc.collect()
    try:
        trim = ctypes.CDLL(None).malloc_trim  # the process's own C library
    except (OSError, AttributeError, TypeError):
        return False
    trim(0)
    return True


#: The handler :func:`server_log` installed (None before).
_SERVER_HANDLER: logging.Handler | None = None


def server_log() -> logging.Handler | None:
    """Send this process's log records to the server's log, never to a page.

    In a Jupyter kernel ``sys.stderr`` (and the file descriptor 2, which
    ipykernel redirects into a pipe it watches) is the browser's: a record a
    logger without a handler prints (Python's last-resort handler) goes to
    the page, traceback and install paths included. This puts one handler on
    the root logger that writes to the copy of the kernel's original standard
    error that ipykernel keeps (the server's terminal or log file), and makes
    it the last-resort handler too. Outside a kernel nothing changes (None).
    Idempotent; returns the handler.
    """
    global _SERVER_HANDLER
    if _SERVER_HANDLER is not None or not type(sys.stderr).__module__.startswith("ipykernel"):
        return _SERVER_HANDLER
    fd = getattr(sys.stderr, "_original_stdstream_copy", None)
    if fd is None and not getattr(sys.stderr, "_should_watch", True):
        fd = 2  # ipykernel does not watch the descriptor (under pytest): it is the original
    if fd is not None:
        stream = open(os.dup(fd), "w", buffering=1, encoding="utf-8", errors="replace")
    else:  # a kernel that keeps no copy: nothing to the page
        stream = open(os.devnull, "w")
    handler = logging.StreamHandler(stream)
    handler.setFormatter(
        logging.Formatter(f"[avpviz kernel {os.getpid()}] %(levelname)s %(name)s: %(message)s")
    )
    root = logging.getLogger()
    root.addHandler(handler)
    logging.captureWarnings(True)  # warnings (file paths, lines) to the log, not the page
    logging.lastResort = handler
    _SERVER_HANDLER = handler
    return handler


def limit_comm_info() -> bool:
    """A ``comm_info_request`` without a target lists nothing (this kernel's handler).

    ipykernel answers one without ``target_name`` with every comm of the kernel;
    the widget manager of a page asks for its own target (``jupyter.widget``),
    which is answered as before. Returns False outside a kernel or when done.
    """
    try:
        from IPython import get_ipython
    except ImportError:  # pragma: no cover - ipykernel needs IPython
        return False
    kernel = getattr(get_ipython(), "kernel", None)
    handlers = getattr(kernel, "shell_handlers", None)
    if not isinstance(handlers, dict):
        return False
    original = handlers.get("comm_info_request")
    if original is None or getattr(original, "_avpviz_limited", False):
        return False

    async def comm_info_request(stream, ident, parent):
        content = parent.get("content") if isinstance(parent, dict) else None
        if not isinstance(content, dict) or not isinstance(content.get("target_name"), str):
            parent = {**parent, "content": {"target_name": ""}}  # no comm has this target
        return await original(stream, ident, parent)

    comm_info_request._avpviz_limited = True  # type: ignore[attr-defined]  # marks the patch
    handlers["comm_info_request"] = comm_info_request
    return True
