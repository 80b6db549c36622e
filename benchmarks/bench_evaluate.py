"""Benchmark: the paper's protocol, fast defaults against the libraries' exact estimators.

(a) fast: the seven classifiers of Table III with avpviz's fast defaults, five
    stratified folds, paper features, on the bundled 88,976-row dataset;
(b) naive: the same folds with each library's default estimator (exact RBF SVC
    with 5-fold calibrated probabilities, full random forest, default MLP ...).

Both run without the cache, in one process, through
:func:`avpviz.evaluate.cross_validate` (same folds: the split depends only on
the labels and the seed). Prints per-model fit/predict seconds and F1 of both,
the total wall times and their ratio, and writes them as JSON.

Usage::

    python benchmarks/bench_evaluate.py                      # both (the naive part takes long)
    python benchmarks/bench_evaluate.py --part naive --out /tmp/naive.json
    python benchmarks/bench_evaluate.py --part fast --naive-json /tmp/naive.json
    python benchmarks/bench_evaluate.py --part fast --cv runs,recordings --no-importance

The default model list is the seven classifiers and the two rules (``rule``,
``flagall``); the permutation importance on the held-out folds runs unless
``--no-importance`` (its total seconds are in the JSON, ``importance_seconds``).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from avpviz import evaluate, models
from avpviz.dataset import bundled_dataset


def run(ds, exact: bool, seed: int, keys, cv: str = "stratified", importance: bool = True) -> dict:
    start = time.perf_counter()

    def progress(model, fold, n):
        print(
            f"  [{time.perf_counter() - start:8.1f} s] {model} fold {fold}/{n}",
            file=sys.stderr,
            flush=True,
        )

    t0 = time.perf_counter()
    c0 = time.process_time()
    res = evaluate.cross_validate(
        ds,
        keys,
        feature_set="paper",
        cv=cv,
        seed=seed,
        cache=False,
        exact=exact,
        progress=progress,
        # The naive reference fits fold after fold, as a plain scikit-learn loop would.
        n_jobs=1 if exact else None,
        importance=importance,
    )
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {
        "cpu_seconds": cpu,
        "cv": cv,
        "exact": exact,
        "wall_seconds": wall,
        "importance": importance,
        "importance_seconds": float(
            sum(f.get("importance_seconds", 0.0) for k in keys for f in res.per_fold[k])
        ),
        "models": {
            k: {
                "f1": res.summary[k]["f1"]["mean"],
                "f1_std": res.summary[k]["f1"]["std"],
                "roc_auc": res.summary[k]["roc_auc"]["mean"],
                "fit_seconds": res.fit_seconds[k],
                "predict_seconds": res.predict_seconds[k],
                "note": res.notes[k],
            }
            for k in keys
        },
        "fold_sizes": [int(np.sum(res.fold == f)) for f in range(res.n_splits)],
    }


def table(fast: dict, naive: dict | None) -> str:
    lines = [
        "| model | fast fit+predict [s] | fast F1 | naive fit+predict [s] | naive F1 | F1 diff |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for k, f in fast["models"].items():
        n = (naive or {}).get("models", {}).get(k)
        ft = f["fit_seconds"] + f["predict_seconds"]
        if n:
            nt = n["fit_seconds"] + n["predict_seconds"]
            lines.append(
                f"| {k} | {ft:.1f} | {f['f1']:.4f} | {nt:.1f} | {n['f1']:.4f} | {f['f1'] - n['f1']:+.4f} |"
            )
        else:
            lines.append(f"| {k} | {ft:.1f} | {f['f1']:.4f} | - | - | - |")
    lines.append(f"\nfast total wall: {fast['wall_seconds']:.1f} s")
    if "cpu_seconds" in fast:
        # CPU seconds of all threads: about what a quiet machine needs, wall >= cpu / cores.
        lines.append(f"fast total CPU: {fast['cpu_seconds']:.1f} s (all threads)")
    if naive:
        lines.append(f"naive total wall: {naive['wall_seconds']:.1f} s")
        lines.append(f"ratio naive / fast: {naive['wall_seconds'] / fast['wall_seconds']:.1f}x")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", type=Path, default=None, help="folder of the sim-*.csv.gz files")
    p.add_argument("--part", default="fast,naive", help="fast, naive or both (comma list)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--cv", default="stratified", help="comma list of schemes for the fast part (runs, blocked)"
    )
    p.add_argument("--models", default=",".join(models.PAPER_MODELS + models.RULE_MODELS))
    p.add_argument(
        "--no-importance",
        action="store_true",
        help="skip the permutation importance (its seconds are reported when it runs)",
    )
    p.add_argument("--naive-json", type=Path, default=None, help="reuse a recorded naive run")
    p.add_argument("--out", type=Path, default=None, help="write the figures as JSON")
    args = p.parse_args(argv)
    parts = [x.strip() for x in args.part.split(",") if x.strip()]
    keys = [k.strip() for k in args.models.split(",")]
    t = time.perf_counter()
    ds = bundled_dataset(args.data)
    print(f"loaded {ds.rows:,} rows in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    out = {
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "rows": ds.rows,
        "seed": args.seed,
    }
    schemes = [x.strip() for x in args.cv.split(",") if x.strip()]
    if "fast" in parts:
        for cv in schemes:
            print(f"fast defaults, {cv} CV ...", file=sys.stderr)
            out[f"fast_{cv}"] = run(ds, False, args.seed, keys, cv, not args.no_importance)
        out["fast"] = out[f"fast_{schemes[0]}"]
    if args.naive_json:
        out["naive"] = json.loads(args.naive_json.read_text()).get("naive")
    elif "naive" in parts:
        print("naive reference (exact estimators) ...", file=sys.stderr)
        out["naive"] = run(ds, True, args.seed, keys, importance=not args.no_importance)
    for cv in schemes if "fast" in parts else []:
        print(f"\n{cv} CV:")
        print(table(out[f"fast_{cv}"], out.get("naive") if cv == "stratified" else None))
    if args.out:
        args.out.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
