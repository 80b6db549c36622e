"""``avpviz reproduce``: the paper's Experiment 2 (and 3), and what its protocol hides.

:func:`reproduce` cross-validates the chosen classifiers with the chosen
feature set under each chosen CV scheme, and only those
(:func:`avpviz.evaluate.cross_validate`); the normal-only detectors are trained
on :data:`DETECTOR_FEATURES` unless asked otherwise. It adds

- the paper's Table IV (detection margins) for the best model of each scheme,
  all folds pooled (:func:`avpviz.threshold.margin_table`);
- event-level metrics where the data carry laser ground truth;
- with ``report=True`` (or by default when every scheme is asked for) the
  report (:func:`protocol_report`): every scheme with the paper's and the
  physics features, and the findings of :mod:`avpviz.findings`, each naming its
  source. That grid is computed, or read from the cache and the shipped
  results, only then.

:func:`main` is the CLI entry (``avpviz.cli`` parses the arguments).
``make results`` (``python -m avpviz.reproduce --ship``) recomputes the shipped
results for the bundled dataset into ``data/results/`` with ``REPORT.md``.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from avpviz import evaluate, events, scenarios, store, threshold
from avpviz import findings as _findings
from avpviz import models as _models
from avpviz._utils import json_clean
from avpviz.cvresult import CVResult, merge_results
from avpviz.dataset import Dataset, bundled_dataset, moving_car_only, read_subset
from avpviz.errors import AVPDataError
from avpviz.evaluate import CV_SCHEMES
from avpviz.features import FEATURE_SETS, parse_drop_columns

__all__ = [
    "format_margin_table",
    "load_data",
    "main",
    "protocol_findings",
    "protocol_report",
    "reproduce",
    "ship",
]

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

#: Feature sets of the report's grid (every scheme of :data:`CV_SCHEMES` for each).
REPORT_FEATURES: tuple[str, ...] = ("paper", "physics")

#: Features of the normal-only detectors unless asked otherwise (see evaluate).
DETECTOR_FEATURES = evaluate.DETECTOR_FEATURES

_best = _findings._best
_neighbour_in_train = _findings.neighbour_in_train


def protocol_findings(
    grid: dict[tuple[str, str], CVResult], data: Dataset | pd.DataFrame | None = None
) -> list[_findings.Finding]:
    """Every finding the grid supports (see :mod:`avpviz.findings`)."""
    return _findings.protocol_findings(grid, data)


def _grid_table(
    grid: dict[tuple[str, str], CVResult],
    metric: str = "f1",
    first: str = "features / CV",
    keys: list[str] | None = None,
) -> str:
    if keys is None:
        keys = []
        for r in grid.values():
            keys += [k for k in r.models if k not in keys]
    order = {s: i for i, s in enumerate(CV_SCHEMES)}
    cells = sorted(grid, key=lambda c: (c[0], order.get(c[1], 9)))
    head = f"| {first} | " + " | ".join(k.upper() for k in keys) + " |"
    lines = [head, "|---|" + "---:|" * len(keys)]
    for fs, scheme in cells:
        r = grid[(fs, scheme)]
        vals = []
        for k in keys:
            if k in r.summary:
                m = r.summary[k][metric]
                vals.append(f"{m['mean']:.3f} ± {m['std']:.3f}")
            else:
                vals.append("-")
        lines.append(f"| {fs} / {scheme} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def _scheme_lines(grid: dict[tuple[str, str], CVResult]) -> list[str]:
    """What each scheme does, with the numbers of these data."""
    out = []
    for scheme in CV_SCHEMES:
        cells = [r for (fs, s), r in sorted(grid.items()) if s == scheme]
        if not cells:
            continue
        r = cells[0]
        label, desc = evaluate.CV_DESCRIPTIONS[scheme]
        share, dt = _neighbour_in_train(r)
        sizes = [int(np.sum(r.fold == k)) for k in range(r.n_splits)]
        cov = evaluate.fold_coverage(r.y, r.subset, r.fold)
        gaps = ", ".join(f"{c.gap} ({c.feature_set})" for c in cells)
        extra = ""
        if scheme == "runs":
            _, chunked = evaluate.run_groups(
                r.y, pd.factorize(r.run)[0], np.asarray(r.subset).astype(str), r.n_splits
            )
            names = sorted(set(np.asarray(r.subset).astype(str)))
            if chunked:
                extra = (
                    " Cut into contiguous chunks (fewer runs than folds): "
                    + ", ".join(
                        f"{names[s]} ({'attack' if c else 'normal'}, {n} run{'s' if n != 1 else ''})"
                        for c, s, n in chunked
                    )
                    + "."
                )
            else:
                extra = " Every stratum has at least as many runs as folds: no run is cut."
        if scheme == "recordings":
            rec = evaluate.recording_ids(r.t, r.y, np.asarray(r.subset).astype(str))
            extra = (
                " " + evaluate.recording_plan(r.y, rec, r.subset, r.fold, r.t, r.n_splits)["text"]
            )
        out.append(
            f"- **{scheme}** ({label}): {desc}. Test folds of {min(sizes):,}-{max(sizes):,} "
            f"rows; {share:.0%} of test rows have a neighbour ({dt:.1f} ms) in training; "
            f"gap {gaps} samples. {cov['text']}{extra}"
        )
    return out


def _merge(a: CVResult, b: CVResult) -> CVResult:
    """The models of two results of the same set-up (same data, scheme, folds) in one."""
    if a.fingerprint != b.fingerprint or not np.array_equal(a.fold, b.fold):
        raise AVPDataError("cannot merge results of different data or folds", "reproduce")
    return merge_results(a, b)


def protocol_report(  # long: one report assembled in the order it prints (tables, findings, notes)
    data: Dataset | pd.DataFrame,
    models: Iterable[str] = _models.PAPER_MODELS + _models.RULE_MODELS,
    seed: int = 0,
    cache: bool = True,
    progress: Callable[[str, int, int], Any] | None = None,
    have: dict[tuple[str, str], CVResult] | None = None,
    source: str = "",
    cache_dir: str | Path | None = None,
    schemes: Iterable[str] = CV_SCHEMES,
) -> dict:
    """The report: every scheme with the paper's and the physics features, and the findings.

    Parameters
    ----------
    data : Dataset or DataFrame
    models : iterable of str
    seed : int
    cache : bool
    progress : callable, optional
        As for :func:`avpviz.evaluate.cross_validate`, called with the model key
        prefixed by the grid cell (``"paper/runs:rf"``).
    have : dict, optional
        Cells already computed, ``(feature_set, scheme) -> CVResult``.
    source : str
        Dataset description for the markdown heading.
    cache_dir : path, optional
    schemes : iterable of str
        Schemes of the grid.

    Returns
    -------
    dict
        ``findings`` (list of :class:`avpviz.findings.Finding`), ``markdown``,
        ``f1`` (``"fs/scheme" -> model -> mean``), ``grid``.
    """
    keys = list(models)
    grid: dict[tuple[str, str], Any] = {}  # CVResult per cell, all set by the loop
    for fs in REPORT_FEATURES:
        for scheme in schemes:
            r = (have or {}).get((fs, scheme))
            missing = [k for k in keys if r is None or k not in r.models]
            if missing:
                cell = f"{fs}/{scheme}"
                prog = (
                    None
                    if progress is None
                    else (lambda m, k, n, c=cell: progress(f"{c}:{m}", k, n))
                )
                new = evaluate.cross_validate(
                    data, missing, feature_set=fs, cv=scheme, seed=seed, cache=cache,
                    progress=prog, cache_dir=cache_dir,
                )  # fmt: skip
                r = new if r is None else _merge(r, new)
            grid[(fs, scheme)] = r
    findings = protocol_findings(grid, data)
    any_r = next(iter(grid.values()))
    approx = sorted(
        {f"{k.upper()}: {r.notes[k]}" for r in grid.values() for k in r.models if r.notes.get(k)}
    )
    md = [
        "# What the paper's protocol hides",
        "",
        f"Data: {source or 'dataset'} ({any_r.n:,} samples, {int(np.sum(any_r.y == 1)):,} attack), "
        f"fingerprint `{any_r.fingerprint}`; {any_r.n_splits} folds, seed {seed}. "
        "Generated by `make results` (`avpviz reproduce`); every number below is computed "
        "from these data.",
        "",
        "## The cross-validation schemes",
        "",
        *_scheme_lines(grid),
        "",
        "Row order: every result is computed on the rows sorted by subset name (time order "
        "within each) and mapped back, so loading the same files in another order gives the same "
        "scores; k-NN merges identical training rows and lets rows tied at the 5th distance share "
        "the last places by their counts, so its vote does not depend on row order either.",
        "",
        "## The verdict",
        "",
        *[f"{f.text} *[{f.source_text}]*" for f in findings if f.key == "verdict"],
        "",
        "## Flagged rows per scenario (paper features, each model at its own threshold)",
        "",
        "The share of each subset's rows flagged, moving-car attack first; the normal column is "
        "the false-alarm share. A rule (RULE, FLAGALL) is trained and scored on the same folds.",
        "",
        scenario_markdown(grid, "paper"),
        "",
        "## Findings",
        "",
        "Each finding names its source: the data as loaded (real or simulated subsets), or an "
        "assumption of the simulator.",
        "",
        *[f"- {f.text} *[{f.source_text}]*" for f in findings],
        "",
        "## F1 of the attack class (mean ± std over folds)",
        "",
        _grid_table(grid, "f1"),
        "",
        "## ROC AUC and PR AUC (mean ± std over folds)",
        "",
        "The normal-only detectors (IFOREST, OCSVM, PHYSRES) beside the classifiers. They are "
        f"trained on the {evaluate.DETECTOR_FEATURES} features by default: they score distance "
        "from normal behaviour, which the model residuals measure; on the paper's columns they "
        "are shown here only for comparison.",
        "",
        "ROC AUC:",
        "",
        _grid_table(grid, "roc_auc"),
        "",
        "PR AUC (average precision):",
        "",
        _grid_table(grid, "pr_auc"),
        "",
        "## The paper beside avpviz",
        "",
        *[f"- **{c['claim']}** {c['check']}" for c in _findings.paper_checks()],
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


def scenario_markdown(grid: dict[tuple[str, str], CVResult], feature_set: str = "paper") -> str:
    """Markdown table: per scheme and model, the share of each subset's rows flagged."""
    order = {s: i for i, s in enumerate(CV_SCHEMES)}
    cells = sorted(
        ((s, r) for (fs, s), r in grid.items() if fs == feature_set), key=lambda c: order[c[0]]
    )
    if not cells:
        return ""
    names = list(scenarios._kinds(cells[0][1]))
    kinds = scenarios._kinds(cells[0][1])
    head = "| CV | model | " + " | ".join(
        f"{scenarios.KIND_LABELS.get(kinds[n], kinds[n])} ({n})" for n in names
    )
    lines = [head + " |", "|---|---|" + "---:|" * len(names)]
    for scheme, r in cells:
        for k in r.models:
            if _models.MODELS[k].normal_only:
                continue
            rows = {x["subset"]: x for x in scenarios.scenario_rates(r, k).at()}
            vals = [f"{rows[n]['share']:.1%}" if n in rows else "-" for n in names]
            lines.append(f"| {scheme} | {k.upper()} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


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
        ev = events.event_metrics(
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


def reproduce(  # long: the protocol run in the order it prints; 37 lines are its docstring
    data: Dataset,
    models: Iterable[str] = _models.PAPER_MODELS + _models.RULE_MODELS,
    feature_set: str = "paper",
    cv: Iterable[str] = CV_SCHEMES,
    seed: int = 0,
    cache: bool = True,
    progress: Callable[[str, int, int], Any] | None = None,
    report: bool | None = None,
    source: str = "",
    cache_dir: str | Path | None = None,
    detector_features: str | None = DETECTOR_FEATURES,
    drop_columns: Any = (),
) -> dict:
    """Run the protocol and collect everything ``avpviz reproduce`` prints and writes.

    Parameters
    ----------
    data : Dataset
    models : iterable of str
    feature_set : {"paper", "physics", "all"}
        Features of the classifiers.
    cv : iterable of str
        The schemes to run, and only those.
    seed : int
    cache : bool
    progress : callable, optional
    report : bool, optional
        Also build the report (:func:`protocol_report`), which needs every
        scheme with the paper's and the physics features. None: only when every
        scheme of :data:`CV_SCHEMES` is asked for.
    source : str
    cache_dir : path, optional
    detector_features : str, optional
        Features of the normal-only detectors (default :data:`DETECTOR_FEATURES`);
        None: the classifiers' ``feature_set``.
    drop_columns : str or iterable of str
        Paper columns left out of the classifiers' features
        (:func:`avpviz.features.parse_drop_columns`); the report (which needs
        the full columns) is then not built.

    Returns
    -------
    dict
        ``results`` (scheme -> CVResult of the classifiers, and of the detectors
        when they share the features), ``detectors`` (scheme -> CVResult of the
        detectors on ``detector_features``, when those differ), ``tables`` (scheme
        -> Table III text), ``table_iv`` (scheme -> {"model", "rows", "text"}),
        ``events`` (scheme -> dict or None), ``findings`` (of the report when
        built, else those the schemes run support), ``report`` (or None).
    """
    keys = _split_list(models, _models.MODELS, "model", "--models")
    schemes = _split_list(cv, CV_SCHEMES, "cv scheme", "--cv")
    if feature_set not in FEATURE_SETS:
        raise AVPDataError(
            f"unknown feature set '{feature_set}'; choose from {', '.join(FEATURE_SETS)}",
            "--features",
        )
    det_fs = feature_set if detector_features is None else detector_features
    if det_fs not in FEATURE_SETS:
        raise AVPDataError(
            f"unknown feature set '{det_fs}'; choose from {', '.join(FEATURE_SETS)}", "--features"
        )
    split = det_fs != feature_set
    main_keys = [k for k in keys if not (split and _models.MODELS[k].normal_only)]
    det_keys = [k for k in keys if split and _models.MODELS[k].normal_only]
    drop = parse_drop_columns(drop_columns)
    if report is None:
        report = set(schemes) == set(CV_SCHEMES) and not drop

    def run(fs: str, scheme: str, ks: list[str], dropped: tuple[str, ...] = ()) -> CVResult:
        prog = (
            None
            if progress is None
            else (lambda m, k, n, c=f"{fs}/{scheme}": progress(f"{c}:{m}", k, n))
        )
        return evaluate.cross_validate(
            data, ks, feature_set=fs, cv=scheme, seed=seed, cache=cache, progress=prog,
            cache_dir=cache_dir, drop_columns=dropped,
        )  # fmt: skip

    results, detectors, tables, table_iv, events, scen = {}, {}, {}, {}, {}, {}
    for scheme in schemes:
        parts = []
        if main_keys:
            r = run(feature_set, scheme, main_keys, drop)
            results[scheme] = r
            parts.append(evaluate.table_iii(r))
        if det_keys:
            d = run(det_fs, scheme, det_keys)
            detectors[scheme] = d
            parts.append(
                evaluate.table_iii(d)
                + f"\nNormal-only detectors on the {det_fs} features (they score distance from "
                "normal behaviour, which the model residuals measure; pass "
                f"--detector-features {feature_set} to train them on the {feature_set} features)."
            )
        tables[scheme] = "\n\n".join(parts)
        r = results.get(scheme) or detectors[scheme]
        best = _best(r)
        rows = threshold.margin_table(r.y, r.scores[best], folds=r.fold)
        table_iv[scheme] = {
            "model": best,
            "rows": rows,
            "text": format_margin_table(
                rows,
                f"Table IV: detection margins for {best.upper()} ({scheme} CV), all folds pooled",
            ),
        }
        events[scheme] = {"model": best, "metrics": _events(r, best)}
        scen[scheme] = _scenario_block(results.get(scheme), detectors.get(scheme))
    have = {} if drop else {(feature_set, s): r for s, r in results.items()}
    rep = None
    # Findings the cells already run support (no further cross-validation).
    cells = {(feature_set, s): r for s, r in results.items()}
    for s, d in detectors.items():
        cells.setdefault((det_fs, s), d)
    found = protocol_findings(cells, data)
    if report:
        rep = protocol_report(
            data, keys, seed=seed, cache=cache, progress=progress, have=have, source=source,
            cache_dir=cache_dir,
        )  # fmt: skip
    findings = rep["findings"] if rep is not None else found
    return {
        "results": results,
        "detectors": detectors,
        "tables": tables,
        "table_iv": table_iv,
        "events": events,
        "scenarios": scen,
        "verdict": next((f for f in findings if f.key == "verdict"), None),
        "findings": findings,
        "report": rep,
    }


def _scenario_block(*parts: CVResult | None) -> dict:
    """Per model of the results given: flagged shares per scenario at its own threshold."""
    out: dict = {}
    for r in parts:
        if r is None:
            continue
        for k in r.models:
            out[k] = {
                "features": r.feature_set,
                "threshold": r.thresholds.get(k, 0.5),
                "rows": scenarios.scenario_summary(r, k),
            }
    return out


def _format_scenario_block(block: dict, scheme: str) -> str:
    """Text: the best classifier's and every rule's flagged shares per scenario."""
    keys = list(block)
    clf = [k for k in keys if not _models.MODELS[k].normal_only and not _models.MODELS[k].rule]
    rules = [k for k in keys if _models.MODELS[k].rule]
    lines = [f"Flagged rows per scenario ({scheme} CV, each model at its own threshold):"]
    for k in clf + rules:
        rows = block[k]["rows"]
        lines.append(
            scenarios.format_scenarios(rows, f" {k.upper()} (T = {block[k]['threshold']:g}):")
        )
    return "\n".join(lines)


def to_json(out: dict, data: Dataset | None = None) -> dict:
    """JSON-serialisable form of :func:`reproduce`'s output (no per-sample arrays)."""
    rep = out.get("report")
    doc = {
        "results": {s: r.to_json() for s, r in out["results"].items()},
        "detectors": {s: r.to_json() for s, r in out.get("detectors", {}).items()},
        "tables": out["tables"],
        "table_iv": {
            s: {"model": v["model"], "rows": v["rows"]} for s, v in out["table_iv"].items()
        },
        "events": out["events"],
        "scenarios": out.get("scenarios", {}),
        "importance": _importance_json(out),
        "verdict": None if out.get("verdict") is None else out["verdict"].to_json(),
        "findings": [f.to_json() for f in out.get("findings", [])],
        "report": None
        if rep is None
        else {
            "findings": [f.to_json() for f in rep["findings"]],
            "markdown": rep["markdown"],
            "f1": rep["f1"],
        },
    }
    if data is not None:
        doc["dataset"] = {
            "subsets": {s.name: {"rows": s.rows, "label": s.label, **s.provenance} for s in data},
            "rows": data.rows,
            "fingerprint": data.fingerprint(),
        }
    return json_clean(doc)


def _importance_json(out: dict) -> dict:
    """Scheme -> model -> feature -> mean permutation importance (classifiers and detectors)."""
    doc: dict = {}
    for group in ("results", "detectors"):
        for s, r in out.get(group, {}).items():
            doc.setdefault(s, {}).update({k: evaluate.mean_importance(r, k) for k in r.models})
    return doc


def scores_frame(out: dict) -> pd.DataFrame:
    """Out-of-fold scores of every scheme run, long format with ``cv`` and ``features`` columns."""
    parts = []
    for group in ("results", "detectors"):
        for scheme, r in out.get(group, {}).items():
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
    keys = _split_list(args.models, _models.MODELS, "model", "--models")
    schemes = _split_list(args.cv, CV_SCHEMES, "cv scheme", "--cv")
    if args.features not in FEATURE_SETS:
        raise AVPDataError(
            f"unknown feature set '{args.features}'; choose from {', '.join(FEATURE_SETS)}",
            "--features",
        )
    report = True if getattr(args, "report", False) else None
    if getattr(args, "no_report", False):
        report = False
    data_dir = getattr(args, "data", None)
    data = load_data(data_dir)
    source = f"AVP-Dataset files in {data_dir}" if data_dir else "bundled simulated dataset"
    if getattr(args, "moving_only", False):
        data = moving_car_only(data)
        source += f", moving-car attack only ({', '.join(data.names)})"
    print(f"Data: {source}, {data.rows:,} samples", file=sys.stderr)
    out = reproduce(
        data,
        keys,
        feature_set=args.features,
        cv=schemes,
        seed=args.seed,
        cache=not args.no_cache,
        progress=_stderr_progress(),
        report=report,
        source=source,
        detector_features=getattr(args, "detector_features", None) or DETECTOR_FEATURES,
        drop_columns=getattr(args, "drop_columns", None) or (),
    )
    blocks = []
    for scheme in schemes:
        blocks.append(out["tables"][scheme])
        blocks.append(out["table_iv"][scheme]["text"])
        ev = out["events"][scheme]
        if ev["metrics"] is not None:
            blocks.append(_format_events(ev["metrics"], ev["model"]))
        if out["scenarios"].get(scheme):
            blocks.append(_format_scenario_block(out["scenarios"][scheme], scheme))
    if out["verdict"] is not None:
        v = out["verdict"]
        blocks.append(f"Verdict: {v.text} [{v.source_text}]")
    if out["findings"]:
        head = (
            "What the protocol hides (each finding with its source):"
            if out["report"] is not None
            else "Findings from the schemes run (each with its source; --report for all):"
        )
        blocks.append(
            head + "\n" + "\n".join(f"- {f.text} [{f.source_text}]" for f in out["findings"])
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
    models: Sequence[str] = _models.PAPER_MODELS + _models.RULE_MODELS + _models.NORMAL_ONLY_MODELS,
    seed: int = 0,
    data_directory: str | Path | None = None,
    cache: bool = True,
) -> Path:
    """Compute and write the shipped results for the bundled dataset (``make results``).

    Runs the report's grid (every scheme with the paper's and the physics
    features) and writes it with :func:`avpviz.store.write_shipped` into
    ``directory`` (default ``data/results``), with ``REPORT.md``.
    """
    ds = bundled_dataset(data_directory)
    rep = protocol_report(
        ds,
        list(models),
        seed=seed,
        cache=cache,
        progress=_stderr_progress(),
        source="bundled simulated dataset",
    )
    mixes = normal_mix_table(
        rep["grid"],
        [m for m in models if m not in _models.NORMAL_ONLY_MODELS],
        seed=seed,
        cache=cache,
        progress=_stderr_progress(),
    )
    return store.write_shipped(rep["grid"], directory, rep["markdown"] + "\n\n" + mixes)


def normal_mix_table(
    grid: dict[tuple[str, str], CVResult],
    models: Sequence[str] = _models.PAPER_MODELS + _models.RULE_MODELS,
    seed: int = 0,
    cache: bool = True,
    progress: Callable[[str, int, int], Any] | None = None,
) -> str:
    """Table III under both normal mixes of the simulator, as markdown.

    The normal subset is a simulator assumption (no real normal file here), so
    the report shows how much the classifiers' F1 depends on it: the bundled
    data (default ``paper`` mix) beside the same seed simulated with the
    ``with-parked`` mix (parked, disarmed normal runs added), paper features,
    every CV scheme.

    Parameters
    ----------
    grid : dict
        The report's grid on the bundled data; its ``("paper", scheme)`` cells
        are the default mix's rows.
    models : sequence of str
        Models cross-validated on the ``with-parked`` mix; default the paper's
        classifiers and the rules (:func:`ship` passes its own, less the normal-only
        detectors, so a grid of two models costs two models here too).
    seed, cache, progress
        As for :func:`avpviz.evaluate.cross_validate`.
    """
    import tempfile

    from avpviz import simulate

    rows = {("paper (bundled)", s): grid[("paper", s)] for s in CV_SCHEMES if ("paper", s) in grid}
    cfg = simulate.SimConfig(normal_mix=simulate.NORMAL_MIXES["with-parked"])
    with tempfile.TemporaryDirectory() as d:
        simulate.write_dataset(d, config=cfg)
        other = bundled_dataset(d)
    for s in CV_SCHEMES:
        rows[("with-parked", s)] = evaluate.cross_validate(
            other,
            list(models),
            "paper",
            s,
            seed=seed,
            cache=cache,
            progress=progress,
        )
    return "\n".join(
        [
            "## Table III under both normal mixes (a simulator assumption)",
            "",
            "F1 of the attack class (mean ± std over 5 folds), paper features with ArmDisarm. "
            "The real normal file cannot be had here, so its scenario mix is assumed "
            "(`avpviz simulate --normal-mix`, see `data/DATA.md`): `paper` is the paper's own list "
            "(driving at different speeds, obstacle braking, obstacle following), the bundled "
            "data; `with-parked` adds parked, disarmed normal runs, simulated here with the same "
            f"seed ({simulate.DEFAULT_SEED}).",
            "",
            _grid_table(
                rows,
                "f1",
                first="normal mix / CV",
                keys=list(_models.PAPER_MODELS + _models.RULE_MODELS),
            ),
        ]
    )


if __name__ == "__main__":  # pragma: no cover
    import argparse

    p = argparse.ArgumentParser(description="Write the shipped results for the bundled dataset.")
    p.add_argument("--ship", action="store_true", required=True)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument(
        "--data", type=Path, default=None, help="folder of the bundled sim-*.csv.gz files"
    )
    p.add_argument("--no-cache", action="store_true", help="recompute every entry")
    a = p.parse_args()
    print(ship(a.out, data_directory=a.data, cache=not a.no_cache))
