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
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from avpviz import cvresult
from avpviz.errors import AVPDataError
from avpviz.server import process

if TYPE_CHECKING:
    from avpviz.evaluate import CVResult

log = logging.getLogger(__name__)

__all__ = [
    "IDLE_TIMEOUT",
    "START_METHOD",
    "START_TIMEOUT",
    "TrainingRun",
    "TrainingStopped",
    "cross_validate_isolated",
    "enabled",
    "TRAINING_NICE",
    "training_nice",
]

#: Niceness a worker adds to its own (and its session's autogroup) before training: batch
#: work yields the CPU to the kernels answering pages and to the browsers (docs/serving.md).
#: ``$AVPVIZ_TRAINING_NICE`` overrides it; 0 leaves the worker at its kernel's priority.
TRAINING_NICE = 10


def training_nice() -> int:
    """The niceness a worker adds: ``$AVPVIZ_TRAINING_NICE``, else :data:`TRAINING_NICE`."""
    try:
        return max(0, min(19, int(os.environ.get("AVPVIZ_TRAINING_NICE", TRAINING_NICE))))
    except ValueError:
        return TRAINING_NICE


#: Start method of the worker. ``"spawn"`` measured cheaper here than
#: ``"forkserver"`` (benchmarks/README.md, "Training in a worker process"): the
#: fork server is one more process that stays for the kernel's life, for about
#: 0.1 s saved per training.
START_METHOD = "spawn"

#: Seconds the worker may take to start and import the training code [s]
#: (about 1 s on a quiet machine; a loaded classroom server is many times slower).
START_TIMEOUT = 180.0

#: A silent worker that is still computing (slowed down on a busy server: it yields the
#: CPU) gets further windows of IDLE_TIMEOUT, up to this many in all [count].
WORKING_SILENCE_FACTOR = 10

#: Seconds the worker may go without a word (one fold of one model) and without
#: computing [s]: then it is reported and stopped (stalled, or stopped by a signal). The slowest fold on the
#: bundled data (SVC) takes a few seconds on a quiet machine.
IDLE_TIMEOUT = 30.0

#: One page's kernel budget [bytes], as :data:`avpviz.server.launch.KERNEL_MEMORY` (this
#: layer cannot import launch; a test checks they agree): the margin by which a kernel
#: must outgrow a worker before the out-of-memory killer prefers it.
KERNEL_BUDGET = 512 * 1024**2

#: What the dynamic loader says when there is no memory to map a library in.
_MAP_FAILED = "failed to map segment"

#: Advice after a stop, for the one-line messages.
_ADVICE = "train fewer models or on a smaller subset"


class TrainingStopped(AVPDataError):
    """The training worker died, went silent or was stopped; the caller's state is untouched.

    A subclass of :class:`~avpviz.errors.AVPDataError` so that the app shows its
    one-line message as it is (it is not a bug of the app to hide).
    ``partial`` is the result of the models finished before (None when none
    was), ``missing`` the keys of the others (set by :class:`TrainingRun`).
    """

    partial: CVResult | None = None
    missing: tuple[str, ...] = ()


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

    Blocks until the worker is done (the app uses :class:`TrainingRun`, which
    does not block).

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
        the worker SIGKILL when it reports that progress, ``{"stop_at": (model,
        fold)}`` SIGSTOP (a stalled worker); ``{"memory_limit": bytes}`` caps
        its address space (``resource.RLIMIT_AS``) above what it maps once the
        training code is imported.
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
        without a result or went silent for longer than the timeouts. Its
        ``partial`` holds the models finished before (None if none was),
        ``missing`` the keys of the others.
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
    run = TrainingRun(
        data,
        progress,
        start_timeout=start_timeout,
        idle_timeout=idle_timeout,
        _test=_test,
        **kwargs,
    )
    try:
        while not run.finished:
            run.step(run.time_left())
    finally:
        run.close()
    return run.outcome()


class TrainingRun:
    """One training in a worker process, read without blocking (the app's Train panel).

    The worker trains the models one after the other and sends each model's
    result as soon as it is done, so a training that fails, is stopped or goes
    silent keeps the models finished before (:attr:`partial`).

    Call :meth:`step` when :meth:`fileno` is readable (it reads what the
    worker sent, waiting ``timeout`` [s] at most; 0 does not wait), and
    :meth:`check` every second or so for the timeouts; :meth:`stop` ends it at
    once. :attr:`finished` is then True and :meth:`outcome` gives the result
    or raises the error.

    Parameters are those of :func:`cross_validate_isolated`; ``kwargs`` may
    include ``models`` (default: the paper's seven).
    """

    def __init__(
        self,
        data: Any,
        progress: Callable[[str, int, int], Any] | None = None,
        *,
        start_timeout: float = START_TIMEOUT,
        idle_timeout: float = IDLE_TIMEOUT,
        _test: dict | None = None,
        **kwargs: Any,
    ):
        from avpviz import catalog

        self.models: list[str] = list(kwargs.pop("models", catalog.PAPER_MODELS))
        self.progress = progress
        self.start_timeout = start_timeout
        self.idle_timeout = idle_timeout
        #: Each finished model's result, in the order they came.
        self.done: dict[str, CVResult] = {}
        self.finished = False
        self._error: BaseException | None = None
        self._started = False
        self._last = self._last_message = time.monotonic()
        self._cpu_mark = 0  # the worker's CPU time [ticks] when its last window began
        ctx: Any = mp.get_context(START_METHOD)
        self._tracker_was_running = _tracker_running()
        self._oom_before = process.oom_kills()
        self._conn, send = ctx.Pipe(duplex=False)
        data_in, data_out = ctx.Pipe(duplex=False)
        self.worker: Any = ctx.Process(
            target=_worker,
            # the caller's pid: a spawned worker is its direct child (forkserver: not)
            args=(
                send,
                data_in,
                {**kwargs, "models": self.models},
                dict(_test or {}),
                os.getpid() if START_METHOD == "spawn" else None,
                worker_oom_score_adj(),
            ),
            name="avpviz-train",
            daemon=True,  # ended when this process exits normally; see _watch_parent otherwise
        )
        self.worker.start()
        send.close()  # the worker holds the only writing end: its death reads as EOF
        data_in.close()
        # The data go on a thread: a pipe write blocks until the new interpreter reads it
        # (seconds on a loaded server), and the caller (a kernel's loop) must not wait.
        threading.Thread(
            target=_send_data, args=(data_out, data), name="avpviz-train-data", daemon=True
        ).start()

    def fileno(self) -> int:
        """The pipe the worker writes to (readable when it sent something or died)."""
        return self._conn.fileno()

    def time_left(self) -> float:
        """Seconds [s] before the current timeout (start or idle) runs out, at least 0."""
        limit = self.idle_timeout if self._started else self.start_timeout
        return max(0.0, limit - (time.monotonic() - self._last))

    def step(self, timeout: float = 0.0) -> bool:
        """Handle what the worker sent within ``timeout`` [s]; True once finished."""
        try:
            while not self.finished:
                ready = mpc.wait([self._conn, self.worker.sentinel], timeout)
                if not ready:
                    break
                timeout = 0.0
                # A worker that exited may have left its last messages in the pipe.
                if self._conn not in ready and not self._conn.poll(0):
                    raise EOFError
                self._handle(self._conn.recv())
        except (EOFError, OSError):
            self.worker.join(30)
            self._fail(_stopped(self.worker.exitcode, process.oom_kills(), self._oom_before))
        return self.check()

    def _still_working(self) -> bool:
        """The silent worker used CPU since the last window, and not for too long.

        A worker yields the CPU (:data:`TRAINING_NICE`): on a server busy with other
        work its folds take longer, while it keeps computing. A stopped or blocked one
        computes nothing. Silence past :data:`WORKING_SILENCE_FACTOR` windows ends it anyway.
        """
        if not self._started:
            return False
        cpu = self._worker_cpu()
        if cpu is None:
            return False
        silent = time.monotonic() - self._last_message
        if cpu <= self._cpu_mark or silent >= WORKING_SILENCE_FACTOR * self.idle_timeout:
            return False
        self._cpu_mark = cpu
        self._last = time.monotonic()  # another window
        return True

    def _worker_cpu(self) -> int | None:
        """The worker's CPU time so far, all threads [clock ticks]; None when unreadable."""
        if self.worker is None:
            return None
        try:
            fields = Path(f"/proc/{self.worker.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return int(fields[11]) + int(fields[12])  # utime + stime
        except (OSError, ValueError, IndexError):
            return None

    def check(self) -> bool:
        """Stop a worker silent past its timeout (stalled, stopped); True once finished."""
        if not self.finished and self.time_left() <= 0 and not self._still_working():
            limit = self.idle_timeout if self._started else self.start_timeout
            what = "the next fold" if self._started else "it to start"
            text = (
                f"Training stopped: the training worker sent nothing for {limit:.0f} s "
                f"(waiting for {what}) and was stopped; the server may be overloaded: "
                f"try again, or {_ADVICE}"
            )
            log.warning("%s", text)
            self._fail(TrainingStopped(text))
        return self.finished

    def stop(self, message: str = "Training stopped on request") -> None:
        """End the training now (the Stop button); the finished models are kept."""
        if not self.finished:
            self._fail(TrainingStopped(message))

    def _handle(self, message: tuple) -> None:
        kind = message[0]
        self._started = True
        self._last = self._last_message = time.monotonic()
        # the window starts now: a worker silent after this must have computed since
        self._cpu_mark = self._worker_cpu() or 0
        if kind == "progress":
            if self.progress is not None:
                self.progress(*message[1:])
        elif kind == "model":
            self.done[message[1]] = message[2]
        elif kind == "done":
            self.close()
        elif kind == "error":
            self._fail(_rebuild(*message[1:]))
        elif kind != "ready":  # pragma: no cover - the worker sends only the kinds above
            self._fail(RuntimeError(f"unexpected message from the training worker: {kind!r}"))

    @property
    def partial(self) -> CVResult | None:
        """The models finished so far, as one result (None before the first)."""
        results = list(self.done.values())
        if not results:
            return None
        merged = results[0]
        for more in results[1:]:
            merged = cvresult.merge_results(merged, more)
        return merged

    @property
    def missing(self) -> list[str]:
        """The models asked for that have no result (yet)."""
        return [k for k in self.models if k not in self.done]

    def _fail(self, exc: BaseException) -> None:
        # Any error carries what was finished: the panel keeps and shows it.
        exc.partial = self.partial  # type: ignore[attr-defined]
        exc.missing = self.missing  # type: ignore[attr-defined]
        self._error = exc
        self.close()

    def close(self) -> None:
        """Release the pipe and the worker (killed if still running); idempotent."""
        self.finished = True
        if self.worker is None:
            return
        self._conn.close()
        if self.worker.is_alive():
            self.worker.kill()
        self.worker.join(30)
        self.worker = None
        if not self._tracker_was_running:
            _stop_tracker()

    def outcome(self) -> CVResult:
        """The whole result, or the error that ended the training (raised)."""
        if not self.finished:
            raise RuntimeError("the training is still running")
        if self._error is not None:
            raise self._error
        result = self.partial
        if result is None or self.missing:
            raise TrainingStopped(
                f"Training stopped: no result for {', '.join(self.missing)}; {_ADVICE}"
            )
        return result


def worker_oom_score_adj(limit: int | None = None) -> int:
    """The training worker's ``oom_score_adj``: ahead of kernels, by one kernel's budget.

    Linux's out-of-memory killer picks the process with the highest
    ``memory share x 1000 + oom_score_adj``. A worker at
    ``1000 x KERNEL_MEMORY / limit`` goes before any kernel (at 0) that uses
    less than its own memory plus one kernel's budget
    (:data:`KERNEL_BUDGET`), so a failing training
    costs only that training, never a page's state; but a page that has
    grown past that (uploads, widgets) goes before another page's training,
    so one page cannot get every other page's training killed (at 1000, as
    before, every worker went first). Between 1 and 1000.

    Parameters
    ----------
    limit : int, optional
        The memory [bytes] the processes share; default
        :func:`avpviz.server.process.memory_limit`.
    """
    limit = process.memory_limit() if limit is None else limit
    if not limit:
        return 1000
    return int(min(1000, max(1, round(1000 * KERNEL_BUDGET / limit))))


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


def _send_data(conn, data) -> None:
    """The caller's thread that hands the worker its data (pickled), then closes the pipe."""
    try:
        conn.send(data)
    except OSError:  # the worker died or was stopped first
        pass
    finally:
        conn.close()


def _worker(conn, data_conn, kwargs: dict, test: dict, caller: int | None, oom_adj: int) -> None:
    """The child process: train model by model, send progress and each result, exit."""
    process.lower_priority(training_nice())  # first: the threads started below inherit it
    _watch_parent(caller)
    process.raise_oom_score(oom_adj)
    data = data_conn.recv()
    data_conn.close()
    lock = threading.Lock()  # progress may come from the folds' threads

    def send(*message) -> None:
        with lock:
            conn.send(message)

    try:
        from avpviz import evaluate

        send("ready")
        signals = {"kill_at": signal.SIGKILL, "stop_at": signal.SIGSTOP}
        hooks = {tuple(test[k]): sig for k, sig in signals.items() if k in test}
        if "memory_limit" in test:
            import avpviz.models  # noqa: F401  (the training code mapped before the cap)

            _limit_memory(int(test["memory_limit"]))

        def progress(model: str, fold: int, n_folds: int) -> None:
            send("progress", model, int(fold), int(n_folds))
            if (model, int(fold)) in hooks:
                os.kill(os.getpid(), hooks[(model, int(fold))])

        models = list(kwargs.pop("models"))
        # One model at a time: each result goes back as soon as it exists.
        for key in dict.fromkeys(models):
            result = evaluate.cross_validate(data, models=[key], progress=progress, **kwargs)
            send("model", key, result)
            del result
        send("done")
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
