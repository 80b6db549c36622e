"""``avpviz reproduce``: the paper's Experiment 2 (and 3), and what its protocol hides.

:func:`reproduce` cross-validates the chosen models with the chosen feature set
under each chosen CV scheme (:func:`avpviz.evaluate.cross_validate`), then adds

- the paper's Table IV (detection margins) for the best model of each scheme
  (:func:`avpviz.threshold.margin_table`);
- event-level metrics where the data carry laser ground truth
  (:func:`avpviz.threshold.event_metrics`);
- a short report, one sentence per finding, comparing stratified with blocked
  CV and the paper's features with the physics features
  (:func:`protocol_report`); this needs the 2 x 2 grid of results, computed
  (or read from the cache / the shipped results) as needed.

:func:`main` is the CLI entry (``avpviz.cli`` parses the arguments).
``python -m avpviz.reproduce --ship`` recomputes the shipped results for the
bundled dataset into ``data/results/`` (with ``REPORT.md``).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from avpviz import evaluate, models, threshold
from avpviz.dataset import Dataset, bundled_dataset, read_subset
from avpviz.errors import AVPDataError
from avpviz.evaluate import CV_SCHEMES, CVResult
from avpviz.features import FEATURE_SETS, build_features

__all__ = [
    "format_margin_table",
    "load_data",
    "main",
    "protocol_findings",
    "protocol_report",
    "reproduce",
    "ship",
]

#: Feature sets and schemes of the report's grid.
REPORT_FEATURES: tuple[str, ...] = ("paper", "physics")

#: k-of-n filter shown beside the raw alarms in the event metrics (0.1 s at 600 Hz).
EVENT_FILTER: tuple[int, int] = (30, 60)


# --------------------------------------------------------------------------- inputs


def load_data(directory: str | Path | None = None) -> Dataset:
    """The three real AVP files from ``directory``, or the bundled simulated dataset.

    Parameters
    ----------
    directory : path, optional
        Folder holding ``AVP-Normal-Dataset.csv``, ``AVP-Abnormal-Dataset-1.csv``
        and ``AVP-Abnormal-Dataset-2.csv`` (see ``avpviz fetch``). None: the
        bundled simulated data.
    """
    if directory is None:
        return bundled_dataset()
    from avpviz.fetch import REAL_FILES

    d = Path(directory)
    if not d.is_dir():
        raise AVPDataError("is not a folder", str(d))
    ds = Dataset()
    for file, info in REAL_FILES.items():
        path = d / file
        if not path.is_file():
            raise AVPDataError(
                f"{file} not found (download it with: avpviz fetch --dir {d})", str(d)
            )
        ds = ds.add(
            read_subset(
                path, label=info["label"], name=info["subset"], provenance={"origin": "real"}
            )
        )
    return ds


def _split_list(
    text: str | Iterable[str], allowed: Iterable[str], what: str, option: str = "reproduce"
) -> list[str]:
    items = (
        [s.strip() for s in text.split(",")] if isinstance(text, str) else [s.strip() for s in text]
    )
    items = [s for s in items if s]
    allowed = list(allowed)
    if not items:
        raise AVPDataError(f"no {what} given; choose from {', '.join(allowed)}", option)
    for s in items:
        if s not in allowed:
            raise AVPDataError(f"unknown {what} '{s}'; choose from {', '.join(allowed)}", option)
    if len(set(items)) != len(items):
        raise AVPDataError(f"a {what} is listed twice: {','.join(items)}", option)
    return items


# --------------------------------------------------------------------------- report


def _best(result: CVResult, supervised_only: bool = True) -> str:
    keys = [k for k in result.models if not (supervised_only and models.MODELS[k].normal_only)]
    keys = keys or list(result.models)
    f1 = [result.summary[k]["f1"]["mean"] for k in keys]
    f1 = [-1.0 if not np.isfinite(v) else v for v in f1]
    return keys[int(np.argmax(f1))]


def _mean_f1(result: CVResult) -> float:
    v = [result.summary[k]["f1"]["mean"] for k in result.models if not models.MODELS[k].normal_only]
    v = [x for x in v if np.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


def _mean_std(result: CVResult) -> float:
    v = [result.summary[k]["f1"]["std"] for k in result.models if not models.MODELS[k].normal_only]
    v = [x for x in v if np.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


def _neighbour_in_train(result: CVResult) -> tuple[float, float]:
    """Share of test samples whose previous or next sample (same run) was in training, and its dt [ms]."""
    fold, run, t = result.fold, result.run, result.t
    same = run[1:] == run[:-1]
    diff = same & (fold[1:] != fold[:-1]) & (fold[1:] >= 0) & (fold[:-1] >= 0)
    has = np.zeros(fold.size, dtype=bool)
    has[1:] |= diff
    has[:-1] |= diff
    if result.scheme == "blocked" and result.gap > 0:
        # Neighbours within the gap are left out of training: none is in the training set.
        has[:] = False
    dt = np.diff(t)[same]
    return float(has[fold >= 0].mean()), float(np.median(dt) * 1e3) if dt.size else math.nan


def _flag_rate(result: CVResult, key: str, mask: np.ndarray) -> float:
    s = result.scores[key][mask]
    s = s[np.isfinite(s)]
    return float(np.mean(s > result.thresholds.get(key, 0.5))) if s.size else math.nan


def protocol_findings(
    grid: dict[tuple[str, str], CVResult], frame: pd.DataFrame | None = None
) -> list[str]:
    """One sentence per finding from a grid of results ``(feature_set, scheme) -> CVResult``.

    Uses whichever cells are present; ``frame`` (the dataset's frame) adds the
    ``ArmDisarm`` finding.
    """
    out: list[str] = []
    strat = next((r for (f, s), r in grid.items() if s == "stratified"), None)
    if strat is not None:
        share, dt_ms = _neighbour_in_train(strat)
        blocked = [r for (f, s), r in grid.items() if s == "blocked"]
        tail = ""
        if blocked:
            blk = max(blocked, key=lambda r: r.gap)
            b_share, _ = _neighbour_in_train(blk)
            tail = (
                f"; under blocked CV, with {blk.gap} samples left out at each block edge, none does"
                if blk.gap > 0
                else f"; under blocked CV only {b_share:.2%} do (at the block edges)"
            )
        out.append(
            f"Under stratified CV {share:.0%} of test samples have a neighbour {dt_ms:.1f} ms "
            f"away in the training folds, a near copy at 600 Hz{tail}."
        )
    for fs in FEATURE_SETS:
        a, b = grid.get((fs, "stratified")), grid.get((fs, "blocked"))
        if a is None or b is None:
            continue
        ba, bb = _best(a), _best(b)
        out.append(
            f"With the {fs} features the mean F1 of the classifiers falls from {_mean_f1(a):.3f} "
            f"(stratified) to {_mean_f1(b):.3f} (blocked); the best, "
            f"{ba.upper()}, from {a.summary[ba]['f1']['mean']:.3f} to {b.summary[ba]['f1']['mean']:.3f}"
            + (
                f" (best under blocked CV: {bb.upper()}, {b.summary[bb]['f1']['mean']:.3f})."
                if bb != ba
                else "."
            )
        )
        out.append(
            f"With the {fs} features the fold-to-fold spread of F1 (mean std over classifiers) "
            f"grows from {_mean_std(a):.3f} (stratified) to {_mean_std(b):.3f} (blocked): "
            "contiguous stretches of driving differ, and shuffled folds average that away."
        )
    # The trivial detector that flags every sample: F1 = 2 p / (1 + p) at prevalence p.
    blocked = [(fs, r) for (fs, s), r in sorted(grid.items()) if s == "blocked"]
    if blocked:
        p_att = float(np.mean(blocked[0][1].y == 1))
        base = 2 * p_att / (1 + p_att)
        parts = []
        for fs, r in blocked:
            sup = [k for k in r.models if not models.MODELS[k].normal_only]
            below = sum(r.summary[k]["f1"]["mean"] <= base for k in sup)
            parts.append(f"{below} of {len(sup)} with the {fs} features")
        out.append(
            f"Flagging every sample as an attack scores F1 = {base:.3f} on these data; under "
            f"blocked CV the classifiers that do no better are " + " and ".join(parts) + "."
        )
    for scheme in CV_SCHEMES:
        p, q = grid.get(("paper", scheme)), grid.get(("physics", scheme))
        if p is None or q is None:
            continue
        mp, mq = _mean_f1(p), _mean_f1(q)
        verb = "raise" if mq > mp else "lower"
        out.append(
            f"Under {scheme} CV the physics features {verb} the mean F1 from {mp:.3f} (paper "
            f"columns) to {mq:.3f}, best {_best(q).upper()} {q.summary[_best(q)]['f1']['mean']:.3f} "
            f"against {_best(p).upper()} {p.summary[_best(p)]['f1']['mean']:.3f}."
        )
    # Laser ground truth: per-row labels follow the file, not the laser.
    for (fs, scheme), r in sorted(grid.items()):
        if r.laser is None or scheme != "blocked":
            continue
        attack = r.y == 1
        off = attack & (r.laser == 0)
        if not off.any():
            continue
        k = _best(r)
        on_rate = _flag_rate(r, k, attack & (r.laser == 1))
        off_rate = _flag_rate(r, k, off)
        normal_rate = _flag_rate(r, k, r.y == 0)
        out.append(
            f"{off.sum() / attack.sum():.0%} of the rows labelled attack were logged with the laser "
            "off (labels are per file), rows a detector of the blinding itself should not flag; "
            f"with the {fs} features under blocked CV, {k.upper()} flags {on_rate:.0%} of "
            f"laser-on rows, {off_rate:.0%} of laser-off attack rows and {normal_rate:.0%} of "
            "normal rows."
        )
        break
    # Which attack subset carries the score.
    b = grid.get(("paper", "blocked"))
    if b is not None:
        k = _best(b)
        parts = []
        for name in pd.unique(b.subset[b.y == 1]):
            parts.append(f"{_flag_rate(b, k, (b.subset == name) & (b.y == 1)):.0%} on {name}")
        out.append(
            f"Under blocked CV with the paper features, {k.upper()}'s recall is "
            + " and ".join(parts)
            + "."
        )
    if frame is not None and "label" in frame:
        try:
            X = build_features(frame, "paper").X
        except AVPDataError:
            X = None
        if X is not None:
            _, group = np.unique(X, axis=0, return_inverse=True)
            group = group.ravel()
            y = frame["label"].to_numpy().astype(int)
            lo = np.full(group.max() + 1, 1)
            hi = np.zeros(group.max() + 1, dtype=int)
            np.minimum.at(lo, group, y)
            np.maximum.at(hi, group, y)
            clash = float(np.mean(lo[group] != hi[group]))
            if clash > 0:
                out.append(
                    f"{clash:.0%} of the rows have an exact copy in the paper's columns that carries "
                    "the other label (a parked car reads the same with or without the laser), so "
                    "no per-sample classifier can be right on all of them."
                )
    if frame is not None and "armed" in frame:
        armed = frame["armed"].to_numpy()
        y = frame["label"].to_numpy()
        a0 = float(np.mean(armed[y == 1] == 0)) if (y == 1).any() else math.nan
        n0 = float(np.mean(armed[y == 0] == 0)) if (y == 0).any() else math.nan
        flagged = armed == 0
        prec = float(np.mean(y[flagged] == 1)) if flagged.any() else math.nan
        out.append(
            f"ArmDisarm is 0 on {a0:.0%} of attack rows and {n0:.0%} of normal rows: the rule "
            f"'disarmed means attack' alone has precision {prec:.2f} and recall {a0:.2f}, "
            "so the paper's columns partly identify the parked-car subset, not the attack "
            "(switch the flag off with include_armed=False)."
        )
    det = [
        (k, r)
        for (fs, s), r in sorted(grid.items())
        if s == "blocked"
        for k in r.models
        if models.MODELS[k].normal_only
    ]
    if det:
        k, r = max(det, key=lambda kr: np.nan_to_num(kr[1].summary[kr[0]]["roc_auc"]["mean"]))
        out.append(
            f"The best normal-only detector, which never sees an attack in training, is "
            f"{k.upper()} on the {r.feature_set} features with ROC AUC "
            f"{r.summary[k]['roc_auc']['mean']:.3f} under blocked CV."
        )
    return out


def _grid_table(grid: dict[tuple[str, str], CVResult]) -> str:
    keys: list[str] = []
    for r in grid.values():
        keys += [k for k in r.models if k not in keys]
    cells = sorted(grid)
    head = "| features / CV | " + " | ".join(k.upper() for k in keys) + " |"
    lines = [head, "|---|" + "---:|" * len(keys)]
    for fs, scheme in cells:
        r = grid[(fs, scheme)]
        vals = []
        for k in keys:
            if k in r.summary:
                m = r.summary[k]["f1"]
                vals.append(f"{m['mean']:.3f} ± {m['std']:.3f}")
            else:
                vals.append("-")
        lines.append(f"| {fs} / {scheme} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def protocol_report(
    data: Dataset | pd.DataFrame,
    models_: Iterable[str] = models.PAPER_MODELS,
    seed: int = 0,
    cache: bool = True,
    progress: Callable[[str, int, int], Any] | None = None,
    have: dict[tuple[str, str], CVResult] | None = None,
    source: str = "",
    cache_dir: str | Path | None = None,
) -> dict:
    """The stratified-vs-blocked, paper-vs-physics report.

    Parameters
    ----------
    data : Dataset or DataFrame
    models_ : iterable of str
    seed : int
    cache : bool
    progress : callable, optional
        As for :func:`avpviz.evaluate.cross_validate`, called with the model key
        prefixed by the grid cell (``"paper/blocked:rf"``).
    have : dict, optional
        Cells already computed, ``(feature_set, scheme) -> CVResult``.
    source : str
        Dataset description for the markdown heading.

    Returns
    -------
    dict
        ``findings`` (list of str), ``markdown``, ``f1`` (``"fs/scheme" -> model -> mean``).
    """
    keys = list(models_)
    grid: dict[tuple[str, str], CVResult] = {}
    for fs in REPORT_FEATURES:
        for scheme in CV_SCHEMES:
            r = (have or {}).get((fs, scheme))
            if r is None or not set(keys) <= set(r.models):
                cell = f"{fs}/{scheme}"
                prog = (
                    None
                    if progress is None
                    else (lambda m, k, n, c=cell: progress(f"{c}:{m}", k, n))
                )
                r = evaluate.cross_validate(
                    data, keys, feature_set=fs, cv=scheme, seed=seed, cache=cache,
                    progress=prog, cache_dir=cache_dir,
                )  # fmt: skip
            grid[(fs, scheme)] = r
    frame = data.frame() if isinstance(data, Dataset) else data
    findings = protocol_findings(grid, frame)
    any_r = next(iter(grid.values()))
    approx = sorted(
        {f"{k.upper()}: {r.notes[k]}" for r in grid.values() for k in r.models if r.notes.get(k)}
    )
    md = [
        "# What the paper's protocol hides",
        "",
        f"Data: {source or 'dataset'} ({any_r.n:,} samples, {int(np.sum(any_r.y == 1)):,} attack), "
        f"fingerprint `{any_r.fingerprint}`; {any_r.n_splits} folds, seed {seed}. "
        "Generated by `avpviz reproduce`.",
        "",
        "## Findings",
        "",
        *[f"- {s}" for s in findings],
        "",
        "## F1 of the attack class (mean ± std over folds)",
        "",
        _grid_table(grid),
        "",
        "Stratified: the paper's shuffled, stratified folds. Blocked: contiguous blocks of each "
        f"class with a gap between training and test as long as the feature window, at least "
        f"{evaluate.MIN_GAP} samples ({grid[('paper', 'blocked')].gap} for the paper features, "
        f"{grid[('physics', 'blocked')].gap} for the physics features).",
    ]
    if approx:
        md += ["", "Approximations (fast defaults):", "", *[f"- {a}" for a in approx]]
    return {
        "findings": findings,
        "markdown": "\n".join(md) + "\n",
        "f1": {
            f"{fs}/{s}": {k: r.summary[k]["f1"]["mean"] for k in r.models}
            for (fs, s), r in grid.items()
        },
        "grid": grid,
    }


# --------------------------------------------------------------------------- tables IV, events


def format_margin_table(rows: list[dict], title: str = "") -> str:
    """Text of the pooled rows of :func:`avpviz.threshold.margin_table` (the paper's Table IV)."""
    pooled = [r for r in rows if r["fold"] == "all"]
    lines = [title] if title else []
    lines.append(
        "Detection margin | Normal misclassified | Attack misclassified | FP rate | FN rate"
    )
    lines.append("-" * len(lines[-1]))
    for r in pooled:
        lines.append(
            f"{r['margin']:>16} | {r['normal_misclassified']:>20,} | {r['attack_misclassified']:>20,} | "
            f"{r['fp_rate']:7.4f} | {r['fn_rate']:7.5f}"
        )
    if pooled:
        lines.append(
            f"(all folds pooled: {pooled[0]['n_normal']:,} normal, {pooled[0]['n_attack']:,} attack samples)"
        )
    return "\n".join(lines)


def _events(result: CVResult, key: str) -> dict | None:
    if result.laser is None or (result.laser < 0).any():  # -1: a subset without laser truth
        return None
    s = result.scores[key]
    ok = np.isfinite(s)
    if not ok.all():
        return None
    T = result.thresholds.get(key, 0.5)
    out = {}
    for k, n in ((1, 1), EVENT_FILTER):
        ev = threshold.event_metrics(
            result.t, result.y, s, T, laser=result.laser, run=result.run, k=k, n=n
        )
        ev.pop("per_episode", None)
        out[f"{k}-of-{n}"] = ev
    return out


def _format_events(ev: dict, key: str) -> str:
    lines = [f"Event metrics for {key.upper()} (laser episodes of the simulated data):"]
    for name, e in ev.items():
        lines.append(
            f"  {name:>9}: {e['detected']}/{e['episodes']} episodes detected, median delay "
            f"{e['delay_median_s'] * 1e3:.0f} ms (max {e['delay_max_s'] * 1e3:.0f} ms), "
            f"{e['false_alarms_per_min']:.1f} false alarms per minute of normal driving"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------- run


def reproduce(
    data: Dataset,
    models_: Iterable[str] = models.PAPER_MODELS,
    feature_set: str = "paper",
    cv: Iterable[str] = CV_SCHEMES,
    seed: int = 0,
    cache: bool = True,
    progress: Callable[[str, int, int], Any] | None = None,
    report: bool = True,
    source: str = "",
    cache_dir: str | Path | None = None,
) -> dict:
    """Run the protocol and collect everything ``avpviz reproduce`` prints and writes.

    Returns
    -------
    dict
        ``results`` (scheme -> CVResult), ``tables`` (scheme -> Table III text),
        ``table_iv`` (scheme -> {"model", "rows", "text"}), ``events`` (scheme ->
        dict or None), ``report`` (see :func:`protocol_report`, or None).
    """
    keys = _split_list(models_, models.MODELS, "model", "--models")
    schemes = _split_list(cv, CV_SCHEMES, "cv scheme", "--cv")
    if feature_set not in FEATURE_SETS:
        raise AVPDataError(
            f"unknown feature set '{feature_set}'; choose from {', '.join(FEATURE_SETS)}",
            "--features",
        )
    results, tables, table_iv, events = {}, {}, {}, {}
    for scheme in schemes:
        prog = (
            None
            if progress is None
            else (lambda m, k, n, c=f"{feature_set}/{scheme}": progress(f"{c}:{m}", k, n))
        )
        r = evaluate.cross_validate(
            data, keys, feature_set=feature_set, cv=scheme, seed=seed, cache=cache, progress=prog,
            cache_dir=cache_dir,
        )  # fmt: skip
        results[scheme] = r
        tables[scheme] = evaluate.table_iii(r)
        best = _best(r)
        rows = threshold.margin_table(r.y, r.scores[best], folds=r.fold)
        table_iv[scheme] = {
            "model": best,
            "rows": rows,
            "text": format_margin_table(
                rows, f"Table IV: detection margins for {best.upper()} ({scheme} CV)"
            ),
        }
        events[scheme] = {"model": best, "metrics": _events(r, best)}
    rep = None
    if report:
        have = {(feature_set, s): r for s, r in results.items()}
        rep = protocol_report(
            data,
            keys,
            seed=seed,
            cache=cache,
            progress=progress,
            have=have,
            source=source,
            cache_dir=cache_dir,
        )
    return {
        "results": results,
        "tables": tables,
        "table_iv": table_iv,
        "events": events,
        "report": rep,
    }


def to_json(out: dict, data: Dataset | None = None) -> dict:
    """JSON-serialisable form of :func:`reproduce`'s output (no per-sample arrays)."""
    rep = out.get("report")
    doc = {
        "results": {s: r.to_json() for s, r in out["results"].items()},
        "tables": out["tables"],
        "table_iv": {
            s: {"model": v["model"], "rows": v["rows"]} for s, v in out["table_iv"].items()
        },
        "events": out["events"],
        "report": None
        if rep is None
        else {"findings": rep["findings"], "markdown": rep["markdown"], "f1": rep["f1"]},
    }
    if data is not None:
        doc["dataset"] = {
            "subsets": {s.name: {"rows": s.rows, "label": s.label, **s.provenance} for s in data},
            "rows": data.rows,
            "fingerprint": data.fingerprint(),
        }
    return evaluate._clean(doc)


def scores_frame(out: dict) -> pd.DataFrame:
    """Out-of-fold scores of every scheme run, long format with a ``cv`` column."""
    parts = []
    for scheme, r in out["results"].items():
        f = r.scores_frame()
        f.insert(0, "cv", scheme)
        f.insert(1, "features", r.feature_set)
        parts.append(f)
    return pd.concat(parts, ignore_index=True)


def _stderr_progress() -> Callable[[str, int, int], None]:
    start = time.perf_counter()

    def progress(model: str, fold: int, n: int) -> None:
        if fold == n:
            print(
                f"  {model} done [{time.perf_counter() - start:.1f} s]", file=sys.stderr, flush=True
            )

    return progress


def main(args) -> int:
    """Entry of ``avpviz reproduce`` (arguments parsed by :mod:`avpviz.cli`)."""
    keys = _split_list(args.models, models.MODELS, "model", "--models")
    schemes = _split_list(args.cv, CV_SCHEMES, "cv scheme", "--cv")
    if args.features not in FEATURE_SETS:
        raise AVPDataError(
            f"unknown feature set '{args.features}'; choose from {', '.join(FEATURE_SETS)}",
            "--features",
        )
    data_dir = getattr(args, "data", None)
    data = load_data(data_dir)
    source = f"real AVP-Dataset files in {data_dir}" if data_dir else "bundled simulated dataset"
    print(f"Data: {source}, {data.rows:,} samples", file=sys.stderr)
    out = reproduce(
        data,
        keys,
        feature_set=args.features,
        cv=schemes,
        seed=args.seed,
        cache=not args.no_cache,
        progress=_stderr_progress(),
        source=source,
    )
    blocks = []
    for scheme in out["results"]:
        blocks.append(out["tables"][scheme])
        blocks.append(out["table_iv"][scheme]["text"])
        ev = out["events"][scheme]
        if ev["metrics"] is not None:
            blocks.append(_format_events(ev["metrics"], ev["model"]))
    if out["report"] is not None:
        blocks.append(
            "What the protocol hides:\n" + "\n".join(f"- {s}" for s in out["report"]["findings"])
        )
    print("\n\n".join(blocks))
    if args.json is not None:
        try:
            Path(args.json).write_text(json.dumps(to_json(out, data), indent=2))
        except OSError as exc:
            raise AVPDataError(
                f"cannot write JSON ({exc.strerror or exc})", str(args.json)
            ) from None
    if args.scores is not None:
        try:
            scores_frame(out).to_csv(args.scores, index=False, float_format="%.6g")
        except OSError as exc:
            raise AVPDataError(
                f"cannot write scores ({exc.strerror or exc})", str(args.scores)
            ) from None
    return 0


# --------------------------------------------------------------------------- shipping


def ship(
    directory: str | Path | None = None,
    models_: Iterable[str] = models.PAPER_MODELS + models.NORMAL_ONLY_MODELS,
    seed: int = 0,
    data_directory: str | Path | None = None,
) -> Path:
    """Compute and write the shipped results for the bundled dataset.

    Writes, into ``directory`` (default ``data/results``): one entry per
    (feature set, scheme, model) for the report's grid, ``meta-<fingerprint>.npz``
    (labels, runs, subsets, times, laser), ``manifest.json`` and ``REPORT.md``.
    """
    ds = bundled_dataset(data_directory)
    d = Path(directory) if directory is not None else evaluate.shipped_dir()
    d.mkdir(parents=True, exist_ok=True)
    keys = list(models_)
    rep = protocol_report(
        ds,
        keys,
        seed=seed,
        cache=True,
        progress=_stderr_progress(),
        source="bundled simulated dataset",
    )
    grid = rep["grid"]
    any_r = next(iter(grid.values()))
    names = sorted(set(any_r.subset))
    meta = f"meta-{any_r.fingerprint}.npz"
    arrays = {
        "y": any_r.y.astype(np.int8),
        "run": any_r.run.astype(np.int32),
        "subset": np.array([names.index(s) for s in any_r.subset], dtype=np.int8),
        "t": any_r.t,
    }
    if any_r.laser is not None:
        arrays["laser"] = any_r.laser.astype(np.int8)
    for (fs, scheme), r in grid.items():
        arrays[f"fold_{fs}_{scheme}"] = r.fold.astype(np.int8)
    np.savez_compressed(d / meta, **arrays)
    entries = []
    for (fs, scheme), r in grid.items():
        for k in r.models:
            evaluate._save_entry(
                d / r.entries[k],
                r.scores[k],
                r.fold,
                {
                    "per_fold": r.per_fold[k],
                    "fit_seconds": r.fit_seconds[k],
                    "predict_seconds": r.predict_seconds[k],
                    "model": k,
                },
            )
        entries.append(
            {
                "feature_set": fs,
                "scheme": scheme,
                "seed": r.seed,
                "n_splits": r.n_splits,
                "include_armed": r.include_armed,
                "gap": r.gap,
                "files": {k: r.entries[k] for k in r.models},
                "notes": r.notes,
                "thresholds": r.thresholds,
                "feature_names": r.feature_names,
            }
        )
    manifest = {
        "fingerprint": any_r.fingerprint,
        "meta": meta,
        "subset_names": names,
        "cache_version": evaluate.CACHE_VERSION,
        "results": entries,
    }
    (d / "manifest.json").write_text(json.dumps(evaluate._clean(manifest), indent=1))
    (d / "REPORT.md").write_text(rep["markdown"])
    return d


if __name__ == "__main__":  # pragma: no cover
    import argparse

    p = argparse.ArgumentParser(description="Write the shipped results for the bundled dataset.")
    p.add_argument("--ship", action="store_true", required=True)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument(
        "--data", type=Path, default=None, help="folder of the bundled sim-*.csv.gz files"
    )
    a = p.parse_args()
    print(ship(a.out, data_directory=a.data))
