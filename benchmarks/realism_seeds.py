"""Realism of the simulated attack subsets over several seeds (the table of ``data/DATA.md``).

For each seed, simulates the moving (``attack1``) and parked (``attack2``)
attack subsets, writes them as the bundled files are written (so the numbers
are those of ``avpviz compare`` on a file), and compares each with its real
file: the two-sample AUC, the number of the suite's metrics within tolerance,
the forest's three most important columns and the metrics missed. At most
two seeds run at a time (``--jobs``), the machine being shared.

The real files are not in the repository (no licence); without them this
prints why and exits with status 0.

Usage::

    python benchmarks/realism_seeds.py [--seeds 0,1,2,3,4,2023] [--jobs 2] [--real DIR]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from avpviz import realism, simulate
from avpviz.dataset import read_log

REAL = {"attack1": "AVP-Abnormal-Dataset-1.csv", "attack2": "AVP-Abnormal-Dataset-2.csv"}


def _one(kind: str, seed: int, real_dir: str) -> dict:
    frame = simulate.simulate_subset(kind, simulate.DEFAULT_ROWS[kind], seed)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{kind}.csv"
        path.write_bytes(simulate.to_csv_bytes(frame))
        sim = read_log(path)
    rows = realism.compare(sim, read_log(Path(real_dir) / REAL[kind]))
    metrics, test = rows[:-1], rows[-1]
    top = sorted(test["importances"].items(), key=lambda kv: -kv[1])[:3]
    return {
        "kind": kind,
        "seed": seed,
        "auc": test["sim"],
        "ok": sum(r["ok"] for r in metrics),
        "n": len(metrics),
        "importances": top,
        "missed": [
            f"{r['metric']} ({r['sim']:.3g} vs {r['real']:.3g})" for r in metrics if not r["ok"]
        ],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", default="0,1,2,3,4,2023")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--real", default=str(Path(__file__).resolve().parents[2] / "shared" / "avp-real")
    )
    args = parser.parse_args(argv)
    missing = [name for name in REAL.values() if not (Path(args.real) / name).is_file()]
    if missing:
        print(f"real files not found in {args.real}: {', '.join(missing)}; nothing to compare")
        return 0
    seeds = [int(s) for s in args.seeds.split(",")]
    jobs = [(kind, seed) for seed in seeds for kind in REAL]
    with ProcessPoolExecutor(max_workers=max(1, min(args.jobs, 2))) as pool:
        futures = [pool.submit(_one, kind, seed, args.real) for kind, seed in jobs]
        results = {(r["kind"], r["seed"]): r for r in (f.result() for f in futures)}
    print(
        "| seed | moving: AUC | moving: metrics within tolerance | parked: AUC | parked: metrics within tolerance |"
    )
    print("|---|---|---|---|---|")
    for seed in seeds:
        a, b = results["attack1", seed], results["attack2", seed]
        print(
            f"| {seed} | {a['auc']:.3f} | {a['ok']} of {a['n']} | {b['auc']:.3f} | {b['ok']} of {b['n']} |"
        )
    print()
    for (kind, seed), r in sorted(results.items()):
        imp = ", ".join(f"{k} {v:.2f}" for k, v in r["importances"])
        print(f"{kind} seed {seed}: importances {imp}; missed: {'; '.join(r['missed']) or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
