"""Kernel memory and CPU of training all seven models, in the kernel or in a worker process.

In a kernel through jupyter_client (as the app's page has it): the cells of
``app.ipynb``, then every panel revealed, then the Train panel trains LR, RF,
XGBoost, KNN, SVC, MLP and NB on the bundled data with ArmDisarm unticked and
an empty cache (``$AVPVIZ_CACHE`` a fresh directory; no shipped result has
these settings, so everything is trained). Then the same Train press again
(now precomputed: the cache), which isolates the cost of starting a worker.

Per run: the kernel's RSS after the notebook, with every panel drawn, and after
training (the panel's ``release_memory`` has run); the peak RSS during training
of the kernel alone and of the kernel with its child processes (the worker, and
multiprocessing's resource tracker), sampled every 20 ms from outside; CPU
(user + system) of the kernel and of its children, from ``/proc``; wall time of
the Train press; which training libraries the kernel holds after it.

Usage::

    python benchmarks/bench_train_memory.py [--runs 2] [--modes isolated in-process]
        [--methods spawn] [--json out.json]

Linux only (reads ``/proc``). Record ``uptime`` beside the figures: the
machine's two cores are shared.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MODELS = ("lr", "rf", "xgb", "knn", "svc", "mlp", "nb")
HEAVY = [
    "avpviz.models",
    "sklearn.ensemble",
    "sklearn.calibration",
    "sklearn.svm",
    "sklearn.neural_network",
    "xgboost",
    "scipy.optimize",
    "sklearn.metrics",
]
CLK = os.sysconf("SC_CLK_TCK")

SETUP = r"""
import gc, json, os, sys, time
from avpviz.ui.panel import Panel
# type() first: isinstance() on a lazy module object would import it
panels = [o for o in gc.get_objects()
          if isinstance(type(o), type) and issubclass(type(o), Panel)]
"""

REVEAL = r"""
for p in panels:
    p.reveal()
"""

TRAIN = r"""
from avpviz.server import training_worker
training_worker.START_METHOD = {method!r}
train = next(p for p in panels if type(p).__name__ == "TrainPanel")
train.isolated = {isolated}
train.models.value = {models!r}
train.include_armed.value = False
t0 = time.perf_counter()
train.button.click()
wall = time.perf_counter() - t0
loaded = [m for m in {heavy!r} if m in sys.modules
          and type(sys.modules[m]).__name__ != "_LazyModule"]
print("RESULT " + json.dumps({{"wall": wall, "error": train.error.value,
      "cached": dict(train.last.cached) if train.last else None,
      "text": train.progress_text.value, "loaded": loaded}}))
"""


def rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def cpu_s(pid: int) -> tuple[float, float]:
    """(own user+system, waited-for children's user+system) [s]."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    ut, st, cut, cst = (int(x) for x in fields[11:15])
    return (ut + st) / CLK, (cut + cst) / CLK


def descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/task/{p}/children") as f:
                kids = [int(x) for x in f.read().split()]
        except OSError:
            kids = []
        out += kids
        todo += kids
    return out


class Sampler(threading.Thread):
    """Peak RSS of a process, and of it with its descendants, every 20 ms [MB]."""

    def __init__(self, pid: int):
        super().__init__(daemon=True)
        self.pid, self.stop, self.peak_kernel, self.peak_total = pid, False, 0.0, 0.0
        self.peak_children = 0.0

    def run(self) -> None:
        while not self.stop:
            k = rss_mb(self.pid)
            c = sum(rss_mb(p) for p in descendants(self.pid))
            self.peak_kernel = max(self.peak_kernel, k)
            self.peak_children = max(self.peak_children, c)
            self.peak_total = max(self.peak_total, k + c)
            time.sleep(0.02)


def execute(kc, code: str, timeout: float = 1800, km=None) -> str:
    """Run ``code``; its printed text. With ``km``: raise as soon as the kernel is dead."""
    import queue

    msg_id = kc.execute(code)
    out = []
    deadline = time.monotonic() + timeout
    while True:
        try:
            m = kc.get_iopub_msg(timeout=5)
        except queue.Empty:
            if (km is not None and not km.is_alive()) or time.monotonic() > deadline:
                raise
            continue
        if m["parent_header"].get("msg_id") != msg_id:
            continue
        kind = m["msg_type"]
        if kind == "stream":
            out.append(m["content"]["text"])
        elif kind == "error":
            raise RuntimeError("\n".join(m["content"]["traceback"]))
        elif kind == "status" and m["content"]["execution_state"] == "idle":
            return "".join(out)


def result_of(text: str) -> dict:
    line = next(x for x in text.splitlines() if x.startswith("RESULT "))
    return json.loads(line[len("RESULT ") :])


def one_run(isolated: bool, method: str) -> dict:
    from jupyter_client.manager import start_new_kernel

    cache = tempfile.mkdtemp(prefix="avpviz-bench-cache-")
    env = {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "AVPVIZ_CACHE": cache,
        "QUERY_STRING": "",
    }
    env.pop("AVPVIZ_TRAIN_IN_PROCESS", None)
    km, kc = start_new_kernel(kernel_name="python3", cwd=str(REPO), env=env)
    try:
        pid = int(execute(kc, "import os; print(os.getpid())").strip())
        nb = json.loads((REPO / "app.ipynb").read_text())
        for cell in nb["cells"]:
            if cell["cell_type"] == "code":
                execute(kc, "".join(cell["source"]))
        out: dict = {"mode": "isolated" if isolated else "in-process", "method": method}
        out["rss_notebook"] = rss_mb(pid)
        execute(kc, SETUP)
        execute(kc, REVEAL)
        time.sleep(1.0)
        out["rss_panels"] = rss_mb(pid)
        for step in ("train", "again"):
            sampler = Sampler(pid)
            own0, kids0 = cpu_s(pid)
            sampler.start()
            got = result_of(
                execute(
                    kc,
                    TRAIN.format(method=method, isolated=isolated, models=MODELS, heavy=HEAVY),
                )
            )
            sampler.stop = True
            sampler.join()
            own1, kids1 = cpu_s(pid)
            time.sleep(1.0)
            out[step] = {
                **got,
                "kernel_cpu": own1 - own0,
                "children_cpu": kids1 - kids0,
                "peak_kernel": sampler.peak_kernel,
                "peak_children": sampler.peak_children,
                "peak_total": sampler.peak_total,
                "rss_after": rss_mb(pid),
                "children_after": {p: rss_mb(p) for p in descendants(pid)},
            }
        return out
    finally:
        km.shutdown_kernel(now=True)


CGROUP_V1 = Path("/sys/fs/cgroup/memory")


def oom_check(limit_mb: int, features: str, ballast: bool, isolated: bool = True) -> dict:
    """The 1 GiB classroom freeze (training in the kernel), replayed: the kernel (and, with ``ballast``, a second idle app
    kernel, as a preheated one) in a memory cgroup of ``limit_mb`` (v1, needs root);
    train all seven on ``features``; then NB alone, to show the page still works."""
    from jupyter_client.manager import start_new_kernel

    group = CGROUP_V1 / f"avpviz-bench-{os.getpid()}"
    group.mkdir()
    (group / "memory.limit_in_bytes").write_text(str(limit_mb << 20))
    env = {**os.environ, "PYTHONPATH": str(REPO), "QUERY_STRING": ""}
    env.pop("AVPVIZ_TRAIN_IN_PROCESS", None)
    kernels = []
    try:
        for _ in range(2 if ballast else 1):
            env["AVPVIZ_CACHE"] = tempfile.mkdtemp(prefix="avpviz-bench-cache-")
            km, kc = start_new_kernel(kernel_name="python3", cwd=str(REPO), env=env)
            kernels.append((km, kc))
            pid = int(execute(kc, "import os; print(os.getpid())").strip())
            (group / "cgroup.procs").write_text(str(pid))
            nb = json.loads((REPO / "app.ipynb").read_text())
            for cell in nb["cells"]:
                if cell["cell_type"] == "code":
                    execute(kc, "".join(cell["source"]))
        km, kc = kernels[0]
        execute(kc, SETUP)
        execute(kc, REVEAL)
        out: dict = {"limit_mb": limit_mb, "features": features, "ballast": ballast}
        out["isolated"] = isolated
        code = TRAIN.format(method="spawn", isolated=isolated, models=MODELS, heavy=HEAVY)
        code = code.replace(
            "train.include_armed.value = False",
            f"train.include_armed.value = False\ntrain.features.value = {features!r}",
        )
        try:
            out["all_seven"] = result_of(execute(kc, code, timeout=1200, km=km))
            out["then_nb"] = result_of(execute(kc, code.replace(repr(MODELS), "('nb',)")))
        except Exception as exc:  # the kernel died: no reply comes
            out["all_seven"] = {"error": f"no reply ({type(exc).__name__})"}
        out["kernel_alive"] = km.is_alive()
        out["oom_control"] = (group / "memory.oom_control").read_text().split()
        out["max_usage_mb"] = int((group / "memory.max_usage_in_bytes").read_text()) / 2**20
        return out
    finally:
        for km, _kc in kernels:
            km.shutdown_kernel(now=True)
        time.sleep(1.0)
        try:
            group.rmdir()
        except OSError:
            pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--modes", nargs="+", default=["isolated", "in-process"])
    ap.add_argument("--methods", nargs="+", default=["spawn"])
    ap.add_argument("--json", type=Path)
    ap.add_argument(
        "--oom-check",
        type=int,
        metavar="MB",
        help="instead: train all seven in a memory cgroup (v1) of MB, beside a second kernel",
    )
    ap.add_argument("--features", default="all", help="feature set of --oom-check")
    ap.add_argument("--oom-in-process", action="store_true", help="--oom-check, in the kernel")
    args = ap.parse_args()
    if args.oom_check:
        got = oom_check(
            args.oom_check, args.features, ballast=True, isolated=not args.oom_in_process
        )
        print(json.dumps(got, indent=1))
        if args.json:
            args.json.write_text(json.dumps(got, indent=1))
        return
    rows = []
    for _ in range(args.runs):
        for mode in args.modes:
            for method in args.methods if mode == "isolated" else ["-"]:
                load = os.getloadavg()
                row = one_run(mode == "isolated", method if mode == "isolated" else "spawn")
                row["method"] = method
                row["load_before"] = load
                row["load_after"] = os.getloadavg()
                rows.append(row)
                t, a = row["train"], row["again"]
                print(
                    f"{mode:10s} {method:10s} load {load[0]:4.1f}-{row['load_after'][0]:4.1f} | "
                    f"notebook {row['rss_notebook']:.0f} MB, panels {row['rss_panels']:.0f} MB | "
                    f"train {t['wall']:.1f} s wall, kernel CPU {t['kernel_cpu']:.1f} s, "
                    f"children CPU {t['children_cpu']:.1f} s, peak kernel "
                    f"{t['peak_kernel']:.0f} MB, kernel+children {t['peak_total']:.0f} MB, "
                    f"after {t['rss_after']:.0f} MB; cached {sum(t['cached'].values())} | "
                    f"again (cache) {a['wall']:.2f} s wall, CPU {a['kernel_cpu']:.2f}+"
                    f"{a['children_cpu']:.2f} s, after {a['rss_after']:.0f} MB | "
                    f"loaded {t['loaded']} | children after {t['children_after']} | "
                    f"error {t['error']!r}",
                    flush=True,
                )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    sys.exit(main())
