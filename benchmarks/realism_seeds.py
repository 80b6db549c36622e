"""Realism of the simulated attack subsets over several seeds (the table of ``data/DATA.md``).

For each seed, simulates the moving (``attack1``) and parked (``attack2``)
attack subsets, writes them as the bundled files are written (so the numbers
are those of ``avpviz compare`` on a file), and compares each with its real
file: the two-sample AUC beside that of the real file's first half against its
second half (computed once per real file), the number of the suite's metrics
within tolerance, the verdict (:func:`avpviz.realism.verdict`), the forest's
three most important columns and the metrics missed. At most
two seeds run at a time (``--jobs``), the machine being shared.

To judge a change of the simulator's parameters, run it on many seeds: what
one seed's few runs happen to do moves many metrics by more than their
tolerance, so a change tuned on a handful of seeds mostly fits their luck
(DATA.md). ``--set PART.FIELD=VALUE`` replaces a :class:`SimConfig`
field, ``--no-auc`` skips the two-sample test (seconds per seed) and the
last lines count, per metric, the seeds that miss it.

``--bootstrap N`` measures how closely any log can match a real file of a
few runs: it resamples the real file's own runs N times
(:func:`avpviz.realism.run_bootstrap`) and counts the resampled files that
pass every metric against the real one; it also counts the seeds that are,
on every metric, within the tolerance or the real runs' 95 % spread
(:func:`avpviz.realism.run_spread`), and the verdict then judges each metric
on "within the tolerance or that spread" (``--bootstrap 200`` gives the
verdict of ``avpviz compare --spread``). The parked file is one continuous
run: it has no run-level resample, and keeps the fixed tolerances.

The real files are not in the repository (no licence); without them this
prints why and exits with status 0.

Usage::

    python benchmarks/realism_seeds.py [--seeds 0,1,2,3,4,2023] [--jobs 2] [--real DIR]
        [--kinds attack1,attack2] [--no-auc] [--set laser.spell_median=0.9 ...] [--bootstrap 200]
"""

from __future__ import annotations

import argparse
import ast
import collections
import dataclasses
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from avpviz import realism, simulate
from avpviz.dataset import read_log
from avpviz.errors import AVPDataError

REAL = {"attack1": "AVP-Abnormal-Dataset-1.csv", "attack2": "AVP-Abnormal-Dataset-2.csv"}


def config_with(settings: list[str]) -> simulate.SimConfig:
    """A :class:`SimConfig` with ``PART.FIELD=VALUE`` replacements (VALUE a Python literal)."""
    cfg = simulate.SimConfig()
    for item in settings:
        key, sep, text = item.partition("=")
        part, dot, name = key.strip().partition(".")
        if not sep or not dot:
            raise ValueError(
                f"--set {item!r}: expected PART.FIELD=VALUE, e.g. laser.spell_median=0.9"
            )
        if not hasattr(cfg, part) or not dataclasses.is_dataclass(getattr(cfg, part)):
            raise ValueError(f"--set {item!r}: SimConfig has no part {part!r}")
        section = getattr(cfg, part)
        if name not in {f.name for f in dataclasses.fields(section)}:
            raise ValueError(f"--set {item!r}: {type(section).__name__} has no field {name!r}")
        try:
            value = ast.literal_eval(text.strip())
        except (ValueError, SyntaxError):
            raise ValueError(f"--set {item!r}: {text!r} is not a Python literal") from None
        cfg = dataclasses.replace(cfg, **{part: dataclasses.replace(section, **{name: value})})
    return cfg


def _one(
    kind: str,
    seed: int,
    real_dir: str,
    cfg: simulate.SimConfig | None = None,
    auc: bool = True,
    spread: dict | None = None,
    halves: dict | None = None,
) -> dict:
    cfg = simulate.SimConfig() if cfg is None else cfg
    frame = simulate.simulate_subset(kind, simulate.DEFAULT_ROWS[kind], seed, cfg)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{kind}.csv"
        path.write_bytes(simulate.to_csv_bytes(frame))
        sim = read_log(path)
    real = read_log(Path(real_dir) / REAL[kind])
    rows = realism.compare(sim, real, two_sample=auc, spread=spread or False, halves_test=halves)
    metrics, test = (rows[:-1], rows[-1]) if auc else (rows, None)
    top = sorted(test["importances"].items(), key=lambda kv: -kv[1])[:3] if test else []
    verdict = realism.verdict(rows)
    return {
        "kind": kind,
        "seed": seed,
        "auc": test["sim"] if test else float("nan"),
        "halves_auc": test["real"] if test else float("nan"),
        "ok": sum(r["ok"] for r in metrics),
        "within_either": verdict["metrics_ok"] if spread else None,
        "realistic": verdict["passed"],
        "rule": verdict["rule"],
        "n": len(metrics),
        "importances": top,
        "missed": [
            f"{r['metric']} ({r['sim']:.3g} vs {r['real']:.3g})" for r in metrics if not r["ok"]
        ],
        "missed_names": [r["metric"] for r in metrics if not r["ok"]],
        # outside both the tolerance and the real runs' spread (with --bootstrap)
        "beyond_spread": [r["metric"] for r in metrics if not r.get("within_spread", True)],
    }


def bootstrap_line(kind: str, real: object, boot: list[dict]) -> str:
    """How often files resampled from the real file's own runs pass the suite against it."""
    n = len(boot)
    base = realism.measure(real)
    misses = [[m.name for m in realism.METRICS if not m.ok(b[m.name], base[m.name])] for b in boot]
    counts = collections.Counter(name for miss in misses for name in miss)
    n_metrics = len(realism.METRICS)
    return (
        f"{kind}: real runs resampled ({n} files of as many runs as the real one, seed 0): "
        f"every metric within tolerance on {sum(not m for m in misses)} of {n}; "
        f"mean {sum(n_metrics - len(m) for m in misses) / n:.1f} of {n_metrics}; by metric: "
        + ("; ".join(f"{name} {k}" for name, k in counts.most_common()) or "none")
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", default="0,1,2,3,4,2023")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--real", default=str(Path(__file__).resolve().parents[2] / "shared" / "avp-real")
    )
    parser.add_argument("--kinds", default="attack1,attack2")
    parser.add_argument("--no-auc", action="store_true", help="skip the two-sample tests")
    parser.add_argument("--set", action="append", default=[], metavar="PART.FIELD=VALUE")
    parser.add_argument(
        "--bootstrap",
        type=int,
        default=0,
        metavar="N",
        help="also resample the real files' own runs N times: how often they pass, and which "
        "seeds stay within the tolerance or the real runs' 95 %% spread on every metric "
        "(the verdict then uses that spread)",
    )
    return parser


def _real_bars(args, kinds: list[str]) -> tuple[dict, dict, list[str]]:
    """Per kind: the real runs' spread (with --bootstrap), the real halves' AUC, bootstrap lines."""
    spreads, halves, boot_lines = {}, {}, []
    for kind in kinds:
        real = read_log(Path(args.real) / REAL[kind])
        if not args.no_auc:
            halves[kind] = realism.halves_auc(real)
        if not args.bootstrap:
            continue
        try:
            boot = realism.run_bootstrap(real, args.bootstrap, seed=0)
        except AVPDataError as exc:  # one continuous run: the fixed tolerances only
            boot_lines.append(f"{kind}: real runs resampled: {exc}")
            continue
        boot_lines.append(bootstrap_line(kind, real, boot))
        spreads[kind] = realism.run_spread(real, resamples=boot)
    return spreads, halves, boot_lines


_LABEL = {"attack1": "moving", "attack2": "parked"}


def _print_table(results: dict, seeds: list[int], kinds: list[str], halves: dict) -> None:
    head = []
    for k in kinds:
        bar = f" (real halves {halves[k]['auc']:.3f})" if k in halves else ""
        head += [
            f"{_LABEL[k]}: AUC{bar}",
            f"{_LABEL[k]}: metrics within tolerance",
            f"{_LABEL[k]}: within the tolerance or the spread",
            f"{_LABEL[k]}: realistic",
        ]
    print("| seed | " + " | ".join(head) + " |")
    print("|---|" + "---|" * len(head))
    for seed in seeds:
        cells = []
        for kind in kinds:
            r = results[kind, seed]
            either = "-" if r["within_either"] is None else f"{r['within_either']} of {r['n']}"
            cells += [
                "-" if kind not in halves else f"{r['auc']:.3f}",
                f"{r['ok']} of {r['n']}",
                either,
                "yes" if r["realistic"] else "no",
            ]
        print(f"| {seed} | " + " | ".join(cells) + " |")


def _print_summary(results: dict, seeds: list[int], kind: str, halves: dict, spread: bool) -> None:
    rs = [results[kind, s] for s in seeds]
    print(
        f"{kind}: realistic on {sum(r['realistic'] for r in rs)} of {len(rs)} seeds "
        f"(rule: {rs[0]['rule']})"
    )
    counts = collections.Counter(m for r in rs for m in r["missed_names"])
    every = sum(r["ok"] == r["n"] for r in rs)
    auc = ""
    if kind in halves:
        bar = halves[kind]["auc"]
        aucs = [r["auc"] for r in rs]
        auc = (
            f"; AUC at most the real halves' {bar:.3f}: {sum(a <= bar for a in aucs)} "
            f"(mean {sum(aucs) / len(aucs):.3f})"
        )
    print(
        f"{kind}: every metric within tolerance on {every} of {len(rs)} seeds{auc}; "
        f"{sum(counts.values())} misses in all, by metric (seeds): "
        + ("; ".join(f"{m} {n}" for m, n in counts.most_common()) or "none")
    )
    if spread:
        beyond = collections.Counter(m for r in rs for m in r["beyond_spread"])
        print(
            f"{kind}: within the tolerance or the real runs' 95 % spread on every metric: "
            f"{sum(not r['beyond_spread'] for r in rs)} of {len(rs)} seeds; beyond both, by "
            "metric (seeds): " + ("; ".join(f"{m} {n}" for m, n in beyond.most_common()) or "none")
        )


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
        kinds = [k.strip() for k in args.kinds.split(",")]
        if not seeds or any(s < 0 for s in seeds) or not set(kinds) <= set(REAL):
            raise ValueError("--seeds must be non-negative integers, --kinds from attack1,attack2")
        if args.bootstrap < 0:
            raise ValueError(f"--bootstrap must be 0 or more, got {args.bootstrap}")
        cfg = config_with(args.set)
    except (ValueError, TypeError, AVPDataError) as exc:
        print(f"realism_seeds: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    missing = [name for name in REAL.values() if not (Path(args.real) / name).is_file()]
    if missing:
        print(f"real files not found in {args.real}: {', '.join(missing)}; nothing to compare")
        return 0
    spreads, halves, boot_lines = _real_bars(args, kinds)
    jobs = [(kind, seed) for seed in seeds for kind in kinds]
    with ProcessPoolExecutor(max_workers=max(1, min(args.jobs, 2))) as pool:
        futures = [
            pool.submit(
                _one, kind, seed, args.real, cfg, not args.no_auc, spreads.get(kind),
                halves.get(kind),
            )
            for kind, seed in jobs
        ]  # fmt: skip
        results = {(r["kind"], r["seed"]): r for r in (f.result() for f in futures)}
    _print_table(results, seeds, kinds, halves)
    print()
    for (kind, seed), r in sorted(results.items()):
        imp = ", ".join(f"{k} {v:.2f}" for k, v in r["importances"]) or "-"
        print(f"{kind} seed {seed}: importances {imp}; missed: {'; '.join(r['missed']) or 'none'}")
    print()
    for kind in kinds:
        _print_summary(results, seeds, kind, halves, kind in spreads)
    for line in boot_lines:
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
