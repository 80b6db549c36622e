"""Benchmark: simulating the bundled dataset (88,976 rows) and the realism suite.

Times, each the best and median of ``--repeat`` runs in one process, wall
and CPU (user + sys; the CLI's child process included), with the load
average before and after (the machine is shared):

- ``simulate_dataset``: the three subsets in memory;
- ``write_dataset``: simulate, format, gzip and write;
- ``avpviz simulate --out DIR``: the whole command in a fresh interpreter
  (imports included; target: at most 2 s CPU);
- ``realism.measure`` on the moving-attack subset, and the two-sample test
  (``realism.two_sample_auc``) of that subset against itself.

Usage::

    python benchmarks/bench_simulate.py [--repeat 5] [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

from avpviz import realism, simulate


def _cpu() -> float:
    """CPU seconds (user + sys) of this process and of its finished children [s]."""
    me, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _times(func, repeat: int) -> dict:
    # wall time is contended on a shared machine; CPU time (user + sys, children
    # included for the CLI run) depends much less on the other load
    out, cpu = [], []
    for _ in range(repeat):
        start, cpu0 = time.perf_counter(), _cpu()
        func()
        out.append(time.perf_counter() - start)
        cpu.append(_cpu() - cpu0)
    return {
        "best_s": round(min(out), 3),
        "median_s": round(float(np.median(out)), 3),
        "cpu_best_s": round(min(cpu), 3),
        "cpu_median_s": round(float(np.median(cpu)), 3),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--out", default=None, help="write the figures as JSON")
    a = p.parse_args(argv)
    tmp = tempfile.mkdtemp()
    attack = simulate.simulate_subset("attack1", simulate.DEFAULT_ROWS["attack1"])
    res = {
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "python": platform.python_version(),
        "rows": sum(simulate.DEFAULT_ROWS.values()),
        "load_average_before": [round(x, 2) for x in os.getloadavg()],
        "simulate_dataset": _times(simulate.simulate_dataset, a.repeat),
        "write_dataset": _times(lambda: simulate.write_dataset(tmp), a.repeat),
        "cli_simulate": _times(
            lambda: subprocess.run(
                [sys.executable, "-m", "avpviz.cli", "simulate", "--out", tmp],
                check=True,
                capture_output=True,
            ),
            a.repeat,
        ),
        "realism_measure": _times(lambda: realism.measure(attack), a.repeat),
        "two_sample_auc": _times(lambda: realism.two_sample_auc(attack, attack), 1),
    }
    res["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(res, indent=2))
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(res, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
