"""Cross-validation in a child process: the caller keeps the results, not the libraries.

The app's kernel lives for a whole lesson. Training in it leaves scikit-learn's
estimators, xgboost and scipy.optimize (the SVC's calibration) imported, and
the allocator's arenas fragmented, for as long as the page is open; a training
that runs out of memory kills the kernel and freezes the page. Here
:func:`cross_validate_isolated` runs :func:`avpviz.evaluate.cross_validate` in
a fresh worker process (multiprocessing's ``"spawn"`` start method: the kernel
runs ZeroMQ threads, which a plain ``fork`` could copy mid-operation) that
exits after the one training, so its memory really goes back to the system.
The worker sends its progress, then the :class:`~avpviz.CVResult`
(scores and out-of-fold probabilities; no fitted model: nothing in the app
uses one after training). Errors come back as the same exceptions; a worker
that is killed (out of memory) or crashes raises :class:`TrainingStopped`
with a one-line message, and the caller carries on.

The library and the command line call :func:`avpviz.evaluate.cross_validate`
in-process, as before; the Train panel uses this module unless
``$AVPVIZ_TRAIN_IN_PROCESS`` is set to ``1`` (:func:`enabled`).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import pickle
import signal
import sys
import threading
import traceback
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from avpviz.errors import AVPDataError
from avpviz.server import process

if TYPE_CHECKING:
    from avpviz.evaluate import CVResult

log = logging.getLogger(__name__)

__all__ = [
    "IDLE_TIMEOUT",
    "START_METHOD",
    "START_TIMEOUT",
    "TrainingStopped",
    "cross_validate_isolated",
    "enabled",
]

#: Start method of the worker. ``"spawn"`` measured cheaper here than
#: ``"forkserver"`` (benchmarks/README.md, "Training in a worker process"): the
#: fork server is one more process that stays for the kernel's life, for about
#: 0.1 s saved per training.
START_METHOD = "spawn"

#: Seconds the worker may take to start and import the training code [s]
#: (about 1 s on a quiet machine; a loaded classroom server is many times slower).
START_TIMEOUT = 180.0

#: Seconds the worker may go without a word (one fold of one model) [s]. The
#: slowest fold on the bundled data takes a few seconds on a quiet machine.
IDLE_TIMEOUT = 900.0

#: What the dynamic loader says when there is no memory to map a library in.
_MAP_FAILED = "failed to map segment"

#: Advice after a stop, for the one-line messages.
_ADVICE = "train fewer models or on a smaller subset"


class TrainingStopped(AVPDataError):
    """The training worker died or went silent; the caller's state is untouched.

    A subclass of :class:`~avpviz.errors.AVPDataError` so that the app shows its
    one-line message as it is (it is not a bug of the app to hide).
    """


class RemoteTraceback(Exception):
    """The worker's traceback, chained as the ``__cause__`` of a re-raised error."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def enabled() -> bool:
    """Whether the app trains in a worker process (``$AVPVIZ_TRAIN_IN_PROCESS`` not ``1``)."""
    return os.environ.get("AVPVIZ_TRAIN_IN_PROCESS", "").strip() != "1"


# --------------------------------------------------------------------------- caller


def cross_validate_isolated(
    data: Any,
    progress: Callable[[str, int, int], Any] | None = None,
    *,
    start_timeout: float = START_TIMEOUT,
    idle_timeout: float = IDLE_TIMEOUT,
    _test: dict | None = None,
    **kwargs: Any,
) -> CVResult:
    """:func:`avpviz.evaluate.cross_validate` in a worker process that exits after it.

    Parameters
    ----------
    data : Dataset or pandas.DataFrame
        Sent to the worker once (pickled).
    progress : callable, optional
        ``progress(model, fold, n_folds)``, called here with the worker's
        progress, in the order the worker reported it.
    start_timeout : float
        Seconds [s] the worker may take to start (imports included).
    idle_timeout : float
        Seconds [s] the worker may go without reporting progress; then it is
        killed and :class:`TrainingStopped` raised.
    _test : dict, optional
        Test hooks, applied in the worker: ``{"kill_at": (model, fold)}`` sends
        the worker SIGKILL when it reports that progress; ``{"memory_limit":
        bytes}`` caps its address space (``resource.RLIMIT_AS``) above what it
        maps once the training code is imported.
    **kwargs
        Passed on to :func:`~avpviz.evaluate.cross_validate` (not ``progress``).

    Returns
    -------
    CVResult
        Equal, array for array, to what :func:`~avpviz.evaluate.cross_validate`
        returns in-process with the same arguments (the fit and predict
        seconds aside: measured in the worker).

    Raises
    ------
    AVPDataError
        As :func:`~avpviz.evaluate.cross_validate` raises it, same message.
    TrainingStopped
        The worker was killed (for example out of memory), crashed, exited
        without a result or went silent for longer than the timeouts.
    Exception
        Any other error of the worker, re-raised with its type and message
        (when it can be pickled), its traceback chained as the cause.

    Notes
    -----
    As with any multiprocessing "spawn", a script (a file run as ``__main__``)
    that calls this must keep its top-level code under
    ``if __name__ == "__main__":``; a kernel, ``python -c`` or an imported
    module need nothing.
    """
    ctx: Any = mp.get_context(START_METHOD)
    tracker_was_running = _tracker_running()
    oom_before = process.oom_kills()
    receive, send = ctx.Pipe(duplex=False)
    worker = ctx.Process(
        target=_worker,
        # the caller's pid: a spawned worker is its direct child (forkserver: not)
        args=(
            send,
            data,
            kwargs,
            dict(_test or {}),
            os.getpid() if START_METHOD == "spawn" else None,
        ),
        name="avpviz-train",
        daemon=True,  # ended when this process exits normally; see _watch_parent otherwise
    )
    worker.start()
    send.close()  # the worker holds the only writing end: its death reads as EOF
    try:
        return _receive(worker, receive, progress, start_timeout, idle_timeout, oom_before)
    finally:
        receive.close()
        if worker.is_alive():
            worker.kill()
        worker.join(30)
        if not tracker_was_running:
            _stop_tracker()


def _receive(
    worker, conn, progress, start_timeout: float, idle_timeout: float, oom_before: int | None
) -> CVResult:
    started = False
    while True:
        timeout = idle_timeout if started else start_timeout
        ready = mpc.wait([conn, worker.sentinel], timeout)
        if not ready:
            what = "the next fold" if started else "it to start"
            raise TrainingStopped(
                f"Training stopped: the training worker sent nothing for {timeout:.0f} s "
                f"(waiting for {what}) and was stopped; the server may be overloaded: "
                f"try again, or {_ADVICE}"
            )
        try:
            # A worker that exited may have left its last messages in the pipe.
            if conn not in ready and not conn.poll(0):
                raise EOFError
            message = conn.recv()
        except (EOFError, OSError):
            worker.join(30)
            raise _stopped(worker.exitcode, process.oom_kills(), oom_before) from None
        kind = message[0]
        started = True
        if kind == "progress":
            if progress is not None:
                progress(*message[1:])
        elif kind == "ready":
            pass
        elif kind == "result":
            return message[1]
        elif kind == "error":
            raise _rebuild(*message[1:])
        else:  # pragma: no cover - the worker sends only the kinds above
            raise RuntimeError(f"unexpected message from the training worker: {kind!r}")


def _stopped(exitcode: int | None, oom_after: int | None, oom_before: int | None):
    """The one-line message for a worker that ended without a result."""
    oom = oom_after is not None and oom_before is not None and oom_after > oom_before
    if exitcode is not None and exitcode < 0:
        sig = -exitcode
        try:
            name = signal.Signals(sig).name
        except ValueError:
            name = f"signal {sig}"
        if oom or sig == signal.SIGKILL:
            # SIGKILL from nobody else is the kernel's out-of-memory killer (or a
            # container's limit); the cgroup's oom_kill counter says so when readable.
            cause = (
                "the server ran out of memory" if oom else "the server probably ran out of memory"
            )
            text = f"Training stopped: {cause} (the worker was killed by signal {sig}); {_ADVICE}"
        else:
            text = (
                f"Training stopped: the training worker crashed ({name}); try again, or {_ADVICE}"
            )
    else:
        text = (
            f"Training stopped: the training worker exited (code {exitcode}) without a result; "
            f"try again, or {_ADVICE}"
        )
    log.warning("%s", text)
    return TrainingStopped(text)


def _rebuild(
    name: str, message: str, blob: bytes | None, source: str | None, tb: str
) -> BaseException:
    """The worker's exception, as raised there (type and message), its traceback chained."""
    exc: BaseException | None = None
    if blob is not None:
        try:
            exc = pickle.loads(blob)
        except Exception:  # a type that does not unpickle here: say what it was
            exc = None
    # MemoryError, numpy's _ArrayMemoryError, or a library that could not be mapped in.
    if isinstance(exc, MemoryError) or name.endswith("MemoryError") or _MAP_FAILED in message:
        log.warning("training worker ran out of memory:\n%s", tb)
        return TrainingStopped(f"Training stopped: the worker ran out of memory; {_ADVICE}")
    if exc is None:
        exc = RuntimeError(f"{name}: {message}")
    if isinstance(exc, AVPDataError):
        exc.source = source
    exc.__cause__ = RemoteTraceback(tb)
    return exc


# --------------------------------------------------------------------------- worker


def _worker(conn, data, kwargs: dict, test: dict, caller: int | None) -> None:
    """The child process: train, send progress and the result, exit."""
    _watch_parent(caller)
    process.raise_oom_score(1000)
    lock = threading.Lock()  # progress may come from the folds' threads

    def send(*message) -> None:
        with lock:
            conn.send(message)

    try:
        from avpviz import evaluate

        send("ready")
        kill_at = tuple(test["kill_at"]) if "kill_at" in test else None
        if "memory_limit" in test:
            import avpviz.models  # noqa: F401  (the training code mapped before the cap)

            _limit_memory(int(test["memory_limit"]))

        def progress(model: str, fold: int, n_folds: int) -> None:
            send("progress", model, int(fold), int(n_folds))
            if kill_at == (model, int(fold)):
                os.kill(os.getpid(), signal.SIGKILL)

        result = evaluate.cross_validate(data, progress=progress, **kwargs)
        del data
        send("result", result)
    except BaseException as exc:
        tb = traceback.format_exc()
        try:
            blob: bytes | None = pickle.dumps(exc)
        except Exception:
            blob = None
        try:
            send("error", type(exc).__name__, str(exc), blob, getattr(exc, "source", None), tb)
        except Exception:
            sys.stderr.write(tb)
            os._exit(1)
    finally:
        conn.close()


def _watch_parent(caller: int | None) -> None:
    """Exit when the caller (the kernel) goes away, even if it was killed."""
    parent = mp.parent_process()
    if sys.platform.startswith("linux") and caller is not None:
        process.set_pdeathsig(signal.SIGKILL)  # sent by Linux when the kernel dies
    if caller is not None and caller != os.getppid():
        os._exit(1)  # the parent died before the signal was asked for
    if parent is None:
        return

    def watch() -> None:  # elsewhere (and as a second line): the parent's sentinel closes
        mpc.wait([parent.sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="avpviz-parent-watch", daemon=True).start()


def _limit_memory(extra: int) -> None:
    """Test hook: cap the address space at what is mapped now plus ``extra`` [bytes]."""
    import resource

    with open("/proc/self/statm") as f:
        mapped = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    resource.setrlimit(resource.RLIMIT_AS, (mapped + extra, mapped + extra))


# --------------------------------------------------------------------------- helpers


def _tracker_running() -> bool:
    from multiprocessing import resource_tracker

    return getattr(resource_tracker._resource_tracker, "_pid", None) is not None


def _stop_tracker() -> None:
    """Stop the resource tracker ``spawn`` started for the worker (a 15 MB process).

    Nothing here registers resources with it; left running, it would stay for
    the kernel's whole life. Uses a private method: skipped where it is missing.
    """
    from multiprocessing import resource_tracker

    stop = getattr(resource_tracker._resource_tracker, "_stop", None)
    if stop is not None:
        try:
            stop()
        except Exception:  # pragma: no cover - best effort
            log.debug("resource tracker not stopped", exc_info=True)
