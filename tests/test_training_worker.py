"""Training in a worker process (avpviz.server.training_worker): same results, same errors, a safe death.

Tests that start a worker or a fresh interpreter (~2 s each: it imports scikit-learn and
xgboost) are marked slow: the fast tier starts none.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import REPO, synthetic_log, to_real_csv

from avpviz import dataset, evaluate
from avpviz.cvresult import CVResult
from avpviz.errors import AVPDataError
from avpviz.server import training_worker
from avpviz.server.training_worker import TrainingStopped, cross_validate_isolated

# What training imports, which the kernel should not keep.
TRAINING_MODULES = [
    "avpviz.models",
    "sklearn.ensemble",
    "sklearn.calibration",
    "sklearn.svm",
    "xgboost",
    "scipy.optimize",
]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    d = tmp_path_factory.mktemp("isolate")
    to_real_csv(synthetic_log(1500, seed=1, label=0, gaps=(700,)), d / "normal.csv")
    to_real_csv(synthetic_log(1500, seed=2, label=1, gaps=(500,)), d / "attack.csv")
    return dataset.Dataset().load(d / "normal.csv").load(d / "attack.csv")


def _same(a: CVResult, b: CVResult) -> None:
    assert a.models == b.models
    for name in ("y", "run", "subset", "t", "fold"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for k in a.models:
        assert np.array_equal(a.scores[k], b.scores[k], equal_nan=True), k
        assert a.summary[k] == b.summary[k], k
        timing = {"fit_seconds", "predict_seconds", "importance_seconds"}
        assert [{m: v for m, v in f.items() if m not in timing} for f in a.per_fold[k]] == [
            {m: v for m, v in f.items() if m not in timing} for f in b.per_fold[k]
        ], k
    assert a.notes == b.notes and a.thresholds == b.thresholds and a.gap == b.gap
    assert a.feature_names == b.feature_names and a.fingerprint == b.fingerprint


@pytest.mark.parametrize(
    "models, cv, features", [(["nb", "lr"], "stratified", "paper"), (["rf", "xgb"], "runs", "all")]
)
@pytest.mark.slow
def test_worker_gives_the_in_process_result_and_progress(small, models, cv, features):
    got = {}
    for how, run in (("worker", cross_validate_isolated), ("here", evaluate.cross_validate)):
        calls: list[tuple] = []
        result = run(
            small,
            models=models,
            cv=cv,
            feature_set=features,
            seed=3,
            cache=False,
            progress=lambda *a, calls=calls: calls.append(a),
        )
        got[how] = result, calls
    (a, pa), (b, pb) = got["worker"], got["here"]
    _same(a, b)
    assert not any(a.cached.values())
    # the same calls in the same order, each model closing with fold == n_folds
    assert pa == pb
    assert [c for c in pa if c[1] == c[2]] == [(k, 5, 5) for k in models]
    assert all(0 <= fold <= n for _k, fold, n in pa)


@pytest.fixture(scope="module")
def nb_in_a_worker(small, tmp_path_factory):
    """NB trained in a worker into an empty cache, and what this process saw of the worker:
    its ``oom_score_adj`` at each progress call, then the children and the resource tracker
    left once the call returned (one worker start for the cache and the clean-up tests)."""
    import multiprocessing as mp

    cache = tmp_path_factory.mktemp("worker-cache")
    seen = []

    def progress(*_a):
        (worker,) = mp.active_children()
        if sys.platform.startswith("linux"):
            with open(f"/proc/{worker.pid}/oom_score_adj") as f:
                seen.append(int(f.read()))

    result = cross_validate_isolated(
        small, models=["nb"], cache_dir=cache, use_shipped=False, progress=progress
    )
    left = {"children": mp.active_children(), "tracker": training_worker._tracker_running()}
    return result, cache, seen, left


@pytest.mark.slow
def test_worker_reads_and_writes_the_same_cache(small, nb_in_a_worker):
    first, cache, _seen, _left = nb_in_a_worker
    assert not first.cached["nb"] and any(cache.iterdir())
    again = evaluate.cross_validate(small, models=["nb"], cache_dir=cache, use_shipped=False)
    assert again.cached["nb"]  # the worker's entry, found in this process
    _same(first, again)


@pytest.mark.slow
def test_errors_come_back_with_their_type_and_message(small):
    with pytest.raises(AVPDataError, match=r"^models: unknown model 'nope'; choose from lr,") as e:
        cross_validate_isolated(small, models=["nope"], cache=False)
    assert e.value.source == "models" and "Traceback" in str(e.value.__cause__)
    frame = small.frame().drop(columns=["label"])
    with pytest.raises(AVPDataError, match=r"^cv: the frame has no 'label' column"):
        cross_validate_isolated(frame, models=["nb"], cache=False)
    # a bug (here an unknown keyword) keeps its type: the app calls it an internal error
    with pytest.raises(TypeError, match="unexpected keyword argument 'bogus'"):
        cross_validate_isolated(small, models=["nb"], cache=False, bogus=1)


@pytest.mark.slow
def test_a_worker_killed_mid_training_is_one_line_and_keeps_the_finished_models(small):
    calls: list[tuple] = []
    with pytest.raises(TrainingStopped, match=r"killed by signal 9\); train fewer models") as e:
        cross_validate_isolated(
            small,
            models=["nb", "lr"],
            cache=False,
            progress=lambda *a: calls.append(a),
            _test={"kill_at": ("lr", 1)},
        )
    msg = str(e.value)
    assert msg.startswith("Training stopped: the server") and "ran out of memory" in msg
    assert "\n" not in msg and isinstance(e.value, AVPDataError)  # shown as it is
    assert calls[-1] == ("lr", 1, 5) and ("nb", 5, 5) in calls  # killed where asked
    # what finished before the kill is kept, equal to training it alone here
    assert e.value.partial is not None and e.value.missing == ["lr"]
    _same(e.value.partial, evaluate.cross_validate(small, models=["nb"], cache=False))


@pytest.mark.slow
def test_a_stalled_worker_is_reported_and_stopped_with_what_it_finished(small):
    import multiprocessing as mp

    assert training_worker.IDLE_TIMEOUT == 30.0  # the app's bound on a silent worker
    seen: list[tuple] = []
    run = training_worker.TrainingRun(
        small,
        lambda *a: seen.append(a),
        models=["nb", "lr"],
        cache=False,
        _test={"stop_at": ("lr", 0)},
    )
    while not run.finished and ("lr", 0, 5) not in seen:  # SIGSTOP comes right after
        run.step(1.0)
    run.idle_timeout = 1.0  # (30 s in the app) the worker is silent from here on
    start = time.monotonic()
    while not run.step(0.2):
        assert time.monotonic() - start < 30
    with pytest.raises(TrainingStopped, match=r"sent nothing for 1 s \(waiting for the next") as e:
        run.outcome()
    assert e.value.missing == ["lr"] and e.value.partial.models == ["nb"]
    assert mp.active_children() == []  # the stopped worker was killed, not left behind


@pytest.mark.slow
def test_a_run_stopped_on_request_keeps_the_finished_models(small):
    seen: list[tuple] = []
    run = training_worker.TrainingRun(
        small, lambda *a: seen.append(a), models=["nb", "lr"], cache=False
    )
    while not run.finished and ("lr", 0, 5) not in seen:
        run.step(1.0)
    run.stop("Training stopped on request")
    assert run.finished and run.worker is None
    with pytest.raises(TrainingStopped, match="^Training stopped on request$") as e:
        run.outcome()
    assert e.value.partial.models == ["nb"] and e.value.missing == ["lr"]


def test_the_oom_priority_puts_a_worker_one_kernel_budget_ahead():
    from avpviz.server.launch import KERNEL_MEMORY

    assert training_worker.KERNEL_BUDGET == KERNEL_MEMORY
    assert training_worker.worker_oom_score_adj(2 * KERNEL_MEMORY) == 500
    assert training_worker.worker_oom_score_adj(KERNEL_MEMORY // 2) == 1000  # capped
    assert training_worker.worker_oom_score_adj(10**15) == 1  # never below a kernel
    assert training_worker.worker_oom_score_adj(0) == 1000  # unknown memory: first to go


@pytest.mark.slow
def test_a_worker_out_of_memory_says_so(small):
    # the address space capped just above what the worker maps once the code is imported
    with pytest.raises(TrainingStopped, match=r"^Training stopped: the worker ran out of memory;"):
        cross_validate_isolated(small, models=["nb"], cache=False, _test={"memory_limit": 1 << 20})


def test_a_worker_that_does_not_start_in_time_is_stopped(small):
    with pytest.raises(TrainingStopped, match=r"sent nothing for 0 s \(waiting for it to start\)"):
        cross_validate_isolated(small, models=["nb"], cache=False, start_timeout=0.0)


def test_crash_and_exit_messages():
    assert "crashed (SIGSEGV)" in str(training_worker._stopped(-11, None, None))
    assert "exited (code 3) without a result" in str(training_worker._stopped(3, None, None))
    assert "the server ran out of memory" in str(
        training_worker._stopped(-9, 4, 3)
    )  # oom_kill counted
    assert "probably ran out of memory" in str(training_worker._stopped(-9, None, None))


@pytest.mark.slow
def test_no_process_is_left_behind_and_the_worker_goes_first(nb_in_a_worker):
    _result, _cache, seen, left = nb_in_a_worker
    # the out-of-memory killer picks the worker before any kernel within its budget (linux)
    want = training_worker.worker_oom_score_adj()
    assert set(seen) <= {want} and (seen or not sys.platform.startswith("linux"))
    assert left["children"] == []
    # nor the resource tracker that starting a worker started
    assert not left["tracker"]


def _run_fresh(script: str, *args: str, timeout: float = 300) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", script, *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "QUERY_STRING": ""},
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _loaded_check() -> str:
    # a lazy module object is in sys.modules before it loads: count loaded ones only
    return (
        "loaded = [m for m in json.loads(sys.argv[1]) if m in sys.modules\n"
        "          and type(sys.modules[m]).__name__ != '_LazyModule']\n"
    )


def _small_files(tmp_path) -> str:
    """Python that loads two small subsets as ``small`` (the tests' small data)."""
    for name, seed, label in (("normal", 1, 0), ("attack", 2, 1)):
        to_real_csv(synthetic_log(600, seed=seed, label=label), tmp_path / f"{name}.csv")
    return (
        "from avpviz import dataset\n"
        f"small = dataset.Dataset().load({str(tmp_path / 'normal.csv')!r})"
        f".load({str(tmp_path / 'attack.csv')!r})\n"
    )


@pytest.mark.slow
@pytest.mark.parametrize("isolated", [True, False])
def test_training_in_a_worker_leaves_no_training_library_here(tmp_path, isolated):
    """In a fresh interpreter, training in a worker imports none of the training
    libraries here; in-process (the control) they all are."""
    script = (
        "import json, sys\n"
        "from avpviz import evaluate\nfrom avpviz.server import training_worker\n"
        + _small_files(tmp_path)
        + f"run = training_worker.cross_validate_isolated if {isolated} else evaluate.cross_validate\n"
        "r = run(small, models=['lr', 'svc', 'xgb'], include_armed=False,\n"
        "        cache=False, use_shipped=False)\n"
        + _loaded_check()
        + "print(json.dumps({'loaded': loaded, 'models': r.models,"
        " 'finite': int(sum(((r.fold >= 0) == (r.scores[k] == r.scores[k])).all()"
        " for k in r.models))}))\n"
    )
    got = _run_fresh(script, json.dumps(TRAINING_MODULES))
    assert got["models"] == ["lr", "svc", "xgb"] and got["finite"] == 3
    if isolated:
        assert got["loaded"] == []
    else:
        assert set(got["loaded"]) == set(TRAINING_MODULES)


@pytest.mark.slow
def test_the_page_trains_without_keeping_the_training_libraries(tmp_path):
    """app.ipynb's cells, as Voila runs them, then the Train panel trains three models on
    small files (the Threshold panel stays unshown, as for a reader who has not scrolled
    to it: its sweep imports sklearn.metrics, and with it scipy.optimize)."""
    nb = json.loads((REPO / "app.ipynb").read_text())
    cells = ["".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code"]
    script = (
        "import gc, json, os, sys\n"
        f"os.environ['AVPVIZ_CACHE'] = {str(tmp_path)!r}\n"
        f"for cell in json.loads({json.dumps(json.dumps(cells))}):\n"
        "    exec(cell, globals())\n" + _small_files(tmp_path) + "state.dataset = small\n"
        # type(), not isinstance(): isinstance on a lazy module object imports it
        "panel = next(o for o in gc.get_objects() if type(o) is TrainPanel)\n"
        "panel.models.value = ('lr', 'svc', 'xgb')\n"
        "panel.recompute.click()\n"
        + _loaded_check()
        + "print(json.dumps({'loaded': loaded, 'isolated': panel.isolated,"
        " 'error': panel.error.value, 'text': panel.progress_text.value,"
        " 'trained': [k for k in panel.last.models if not panel.last.cached[k]]}))\n"
    )
    got = _run_fresh(script, json.dumps(TRAINING_MODULES))
    assert (
        got["isolated"] and got["error"] == "" and got["text"] == "done"
    )  # trained now (timing said once, in the result line)
    assert got["trained"] == ["lr", "svc", "xgb"]
    assert got["loaded"] == []


def _state(pid: int) -> str | None:
    """A process's state letter, or None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return None


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_the_worker_dies_with_its_caller(small, tmp_path):
    """The caller (a kernel) SIGKILLed mid-training: its worker does not train on."""
    data = tmp_path / "data.pkl"
    import pickle

    data.write_bytes(pickle.dumps(small))
    script = (
        "import multiprocessing as mp, os, pickle, signal, sys\n"
        "from avpviz.server import training_worker\n"
        f"data = pickle.loads(open({str(data)!r}, 'rb').read())\n"
        "def progress(model, fold, n):\n"
        "    if (model, fold) == ('lr', 1):\n"
        "        print(mp.active_children()[0].pid, flush=True)\n"
        "        os.kill(os.getpid(), signal.SIGKILL)\n"
        "training_worker.cross_validate_isolated(data, models=['nb', 'lr'], cache=False,"
        " progress=progress)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == -signal.SIGKILL, out.stderr[-2000:]
    pid = int(out.stdout.split()[0])
    for _ in range(300):  # a bound on the wait, not a timing: gone (or a zombie) at once
        if _state(pid) in (None, "Z"):
            break
        time.sleep(0.1)
    assert _state(pid) in (None, "Z")


# A process that takes ``mb`` MiB (pages touched) at ``oom_score_adj`` ``adj``, says
# "ready", then holds it or keeps growing by 32 MiB steps.
_HOG = """
import sys, time
adj, mb, grow = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "grow"
with open("/proc/self/oom_score_adj", "w") as f:
    f.write(str(adj))
blocks = []
def take(n):
    b = bytearray(n * 2**20)
    for i in range(0, len(b), 4096):
        b[i] = 1
    blocks.append(b)
take(mb)
print("ready", flush=True)
while True:
    if grow:
        take(32)
    time.sleep(0.01 if grow else 1)
"""


def _memory_cgroup(limit: int):
    """A new memory cgroup (v1) under this process's own, limited to ``limit`` bytes; or skip."""
    rel = next(
        (
            line.split(":", 2)[2]
            for line in open("/proc/self/cgroup").read().splitlines()
            if "memory" in line.split(":", 2)[1].split(",")
        ),
        None,
    )
    if rel is None:
        pytest.skip("no cgroup v1 memory controller here")
    path = f"/sys/fs/cgroup/memory{rel.rstrip('/')}/avpviz-test-{os.getpid()}"
    try:
        os.mkdir(path)
        with open(f"{path}/memory.limit_in_bytes", "w") as f:
            f.write(str(limit))
    except OSError as exc:
        pytest.skip(f"memory cgroups are not writable here ({exc.strerror})")
    return path


def _who_is_killed(path: str, worker_adj: int) -> str:
    """In the cgroup: another page's worker (60 MiB) at ``worker_adj`` and a kernel that
    keeps growing at 0; which one the out-of-memory killer ends."""

    def join():  # in the child, before exec: into the cgroup
        with open(f"{path}/cgroup.procs", "w") as f:
            f.write(str(os.getpid()))

    procs = {}
    try:
        for name, adj, mb, how in (("worker", worker_adj, 60, "hold"), ("kernel", 0, 100, "grow")):
            procs[name] = subprocess.Popen(
                [sys.executable, "-c", _HOG, str(adj), str(mb), how],
                stdout=subprocess.PIPE,
                text=True,
                preexec_fn=join,  # before exec, so every page it takes is charged there
            )
            assert procs[name].stdout.readline().strip() == "ready"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            dead = [n for n, p in procs.items() if p.poll() is not None]
            if dead:
                (name,) = dead
                assert procs[name].returncode == -signal.SIGKILL
                return name
            time.sleep(0.05)
        raise AssertionError("no out-of-memory kill within 60 s")
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
            p.wait()


@pytest.mark.slow
def test_one_page_cannot_get_another_pages_training_killed():
    if not sys.platform.startswith("linux"):
        pytest.skip("oom_score_adj is Linux's")
    limit = 1 << 30  # a 1 GiB machine, as Binder's
    path = _memory_cgroup(limit)
    try:
        adj = training_worker.worker_oom_score_adj(limit)
        assert adj == 500
        # a kernel grown a whole kernel budget past another page's small worker goes first
        assert _who_is_killed(path, adj) == "kernel"
        # with every worker at 1000 (before), the other page's training was killed instead
        assert _who_is_killed(path, 1000) == "worker"
    finally:
        time.sleep(0.2)
        os.rmdir(path)
