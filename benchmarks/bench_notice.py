"""The cut-off notices against the 2 s the user is promised: the suite's tests, run alone.

Run: ``python benchmarks/bench_notice.py [--bound 2] [--repeat 1] [--json OUT]``.
Needs Chromium (see tests/browser.py), and a quiet machine: the bound is what a
user's page shows with nothing else running, not beside a test suite.

The suite checks that a page cut off from its kernel or its server says so
(``avp-disconnected``) within ``$AVPVIZ_NOTICE_BOUND_S`` (10 s by default there:
two workers share two cores). This runs the same tests, and only them, with the
bound set to ``--bound`` [s], and exits with pytest's status (non-zero when a
notice came later than the bound):

- the page's kernel SIGKILLed on a working page (tests/test_launch_browser.py);
- the server SIGTERMed with a page open (tests/test_launch_browser.py);
- four pages whose kernel is SIGKILLed the moment the page completes
  (tests/test_attacks.py, issue 27).

Each test prints its delays (cut -> notice visible, measured in the test
process); they are collected here, with the wall time and the load average
before and after each run. For the CPU seconds, run it in a cgroup (the README's
figures: ``cgcpu``, a cpuacct-cgroup wrapper): the servers' kernels and Chromium's
processes are not all this process's waited-for children.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: The tests that bound a notice (node ids; pytest fails loudly if one is renamed).
TESTS = (
    "tests/test_launch_browser.py::test_killed_kernel_is_announced_within_the_notice_bound",
    "tests/test_launch_browser.py::test_token_gates_the_page_and_its_server_stopping_is_announced",
    "tests/test_attacks.py::test_a_kernel_killed_while_its_page_connects_is_announced",
)
#: A line the tests print: "<what> -> notice after 0.80[, 0.73 ...] s (bound 2 s)".
DELAYS = re.compile(r"([a-z][a-z ]*[a-z]) -> notice after ([0-9.]+(?:, [0-9.]+)*) s \(bound")


def run_once(bound: float) -> dict:
    """One pytest run of :data:`TESTS` with the bound: its delays, status, wall and load."""
    env = {**os.environ, "AVPVIZ_NOTICE_BOUND_S": f"{bound:g}"}
    cmd = [sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider", *TESTS]
    load_before = os.getloadavg()[0]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    wall = time.monotonic() - t0
    delays: dict[str, list[float]] = {}
    for what, values in DELAYS.findall(proc.stdout):
        delays.setdefault(what, []).extend(float(v) for v in values.split(", "))
    summary = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
    return {
        "returncode": proc.returncode,
        "summary": summary,
        "delays_s": delays,
        "wall_s": round(wall, 1),
        "load_before": round(load_before, 2),
        "load_after": round(os.getloadavg()[0], 2),
        "output": proc.stdout[-4000:] + proc.stderr[-2000:] if proc.returncode else "",
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bound", type=float, default=2.0, help="[s] notice bound (default 2)")
    parser.add_argument("--repeat", type=int, default=1, help="pytest runs (default 1)")
    parser.add_argument("--json", type=Path, help="write the runs' figures here")
    args = parser.parse_args(argv)
    load = os.getloadavg()[0]
    if load > 1.0:
        print(f"note: load average {load:.2f} before the run; the bound is for a quiet machine")
    runs = []
    for i in range(args.repeat):
        run = run_once(args.bound)
        runs.append(run)
        said = "; ".join(
            f"{what} {', '.join(f'{d:.2f}' for d in ds)}" for what, ds in run["delays_s"].items()
        )
        print(
            f"run {i + 1}: {run['summary']} | notice after [s]: {said or 'none printed'} "
            f"| bound {args.bound:g} s | wall {run['wall_s']} s "
            f"| load {run['load_before']} -> {run['load_after']}"
        )
        if run["returncode"]:
            print(run["output"], file=sys.stderr)
    every = [d for run in runs for ds in run["delays_s"].values() for d in ds]
    if every:
        print(f"{len(every)} notices: max {max(every):.2f} s, bound {args.bound:g} s")
    if args.json:
        args.json.write_text(json.dumps({"bound_s": args.bound, "runs": runs}, indent=1) + "\n")
    failed = [run["returncode"] for run in runs if run["returncode"]]
    # six notices a run (one, one, four): fewer means a test printed nothing
    if not failed and len(every) < 6 * len(runs):
        print(f"only {len(every)} notice delays printed", file=sys.stderr)
        return 1
    return failed[0] if failed else 0


if __name__ == "__main__":
    sys.exit(main())
