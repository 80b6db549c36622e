"""What the paper's protocol hides: one small function per finding, each naming its source.

Every finding function takes the grid of cross-validation results
(``(feature_set, scheme) -> CVResult``) and the data as loaded (a
:class:`~avpviz.dataset.Dataset` or a frame), and returns a :class:`Finding`
or ``None`` when the grid or the data cannot support it (a missing cell, a
column the data lack). :func:`protocol_findings` runs them all in order.

Each finding says where its numbers come from (:attr:`Finding.source`):

- ``"data"``: computed from the data as loaded, naming the subsets and whether
  they are real or simulated;
- ``"simulator"``: computed from simulated data, but what it measures is an
  assumption of avpviz's simulator (a column or a behaviour the real files do
  not have), so it says nothing about the real car;
- ``"paper"``: a check on numbers printed in the paper (:func:`paper_checks`).

Findings that need simulated-only columns (``laser``) appear only when every
subset behind them is simulated.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from avpviz import catalog  # the registry: no scikit-learn import
from avpviz._utils import memo_on_identity
from avpviz.dataset import Dataset
from avpviz.errors import AVPDataError

__all__ = [
    "FINDINGS",
    "Finding",
    "data_source",
    "normal_note",
    "paper_checks",
    "rule_vs_classifiers",
    "verdict",
    "protocol_findings",
]


@dataclass(frozen=True)
class Finding:
    """One finding: a sentence and where its numbers come from.

    Attributes
    ----------
    key : str
        Short id (``"neighbour_leak"``).
    text : str
        One sentence.
    source : {"data", "simulator", "paper"}
    source_text : str
        Which data (subsets, real or simulated) or which assumption.
    """

    key: str
    text: str
    source: str
    source_text: str

    def to_json(self) -> dict:
        """``{"key", "text", "source", "source_text"}``."""
        return {
            "key": self.key,
            "text": self.text,
            "source": self.source,
            "source_text": self.source_text,
        }


# --------------------------------------------------------------------------- data helpers


def _frame(data: Dataset | pd.DataFrame | None) -> pd.DataFrame | None:
    if data is None:
        return None
    return data.frame() if isinstance(data, Dataset) else data


def _origins(data: Dataset | pd.DataFrame | None) -> dict[str, str]:
    """Subset name -> 'real', 'simulated' or 'uploaded'."""
    if isinstance(data, Dataset):
        return {
            s.name: ("simulated" if s.simulated else s.provenance.get("origin", "real"))
            for s in data
        }
    frame = _frame(data)
    if frame is None or "subset" not in frame:
        return {}
    out = {}
    for name, part in frame.groupby("subset", sort=True):
        sim = "laser" in part and part["laser"].notna().all()
        out[str(name)] = "simulated" if sim else "unknown origin"
    return out


def data_source(data: Dataset | pd.DataFrame | None, subsets: list[str] | None = None) -> str:
    """``"data as loaded: simulated subsets a, b; real subset c"``."""
    origins = _origins(data)
    if subsets is not None:
        origins = {k: v for k, v in origins.items() if k in subsets}
    if not origins:
        return "data as loaded"
    by: dict[str, list[str]] = {}
    for name, o in sorted(origins.items()):
        by.setdefault(o, []).append(name)
    parts = [f"{o} subset{'s' if len(n) > 1 else ''} {', '.join(n)}" for o, n in sorted(by.items())]
    return "data as loaded: " + "; ".join(parts)


def _all_simulated(data) -> bool:
    o = _origins(data)
    return bool(o) and all(v == "simulated" for v in o.values())


def _kind(data) -> str:
    """Findings about the data's own structure are simulator assumptions on simulated data."""
    return "simulator" if _all_simulated(data) else "data"


# --------------------------------------------------------------------------- result helpers


def _supervised(result) -> list[str]:
    """The classifiers of a result: trained on both classes, rules not counted."""
    return [
        k for k in result.models if not catalog.MODELS[k].normal_only and not catalog.MODELS[k].rule
    ]


def _rules(result) -> list[str]:
    return [k for k in result.models if catalog.MODELS[k].rule]


def _best(result, supervised_only: bool = True) -> str:
    keys = _supervised(result) if supervised_only else list(result.models)
    keys = keys or list(result.models)
    f1 = [result.summary[k]["f1"]["mean"] for k in keys]
    f1 = [-1.0 if not np.isfinite(v) else v for v in f1]
    return keys[int(np.argmax(f1))]


def _mean_f1(result) -> float:
    v = [result.summary[k]["f1"]["mean"] for k in _supervised(result)]
    v = [x for x in v if np.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


def _mean_std(result) -> float:
    v = [result.summary[k]["f1"]["std"] for k in _supervised(result)]
    v = [x for x in v if np.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


def _flag_rate(result, key: str, mask: np.ndarray) -> float:
    s = result.scores[key][mask]
    s = s[np.isfinite(s)]
    return float(np.mean(s > result.thresholds.get(key, 0.5))) if s.size else math.nan


def neighbour_in_train(result) -> tuple[float, float]:
    """Share of test samples whose previous or next sample (same run) is in training, and dt [ms].

    A neighbour counts only when it is in the training set of the sample's own
    test fold: with a gap (runs, blocked) neighbours within the gap are left out.
    """
    fold, run, t = result.fold, result.run, result.t
    same = run[1:] == run[:-1]
    diff = same & (fold[1:] != fold[:-1]) & (fold[1:] >= 0) & (fold[:-1] >= 0)
    has = np.zeros(fold.size, dtype=bool)
    has[1:] |= diff
    has[:-1] |= diff
    if result.gap > 0:
        has[:] = False  # neighbours within the gap are never in training
    dt = np.diff(t)[same]
    tested = fold >= 0
    share = float(has[tested].mean()) if tested.any() else math.nan
    return share, float(np.median(dt) * 1e3) if dt.size else math.nan


def _cell(grid, fs, scheme):
    return grid.get((fs, scheme))


def _clf_cell(grid, fs, scheme):
    """A grid cell that holds classifiers (a cell of normal-only detectors alone is skipped:
    sentences about "the classifiers" must not average detectors or an empty list)."""
    r = grid.get((fs, scheme))
    return r if r is not None and _supervised(r) else None


# --------------------------------------------------------------------------- findings


def neighbour_leak(grid, data) -> Finding | None:
    """Share of stratified test rows with a 1-2 ms neighbour in training (vs held-out runs)."""
    strat = next((r for (f, s), r in sorted(grid.items()) if s == "stratified"), None)
    if strat is None:
        return None
    share, dt_ms = neighbour_in_train(strat)
    other = [r for (f, s), r in sorted(grid.items()) if s == "runs"]
    tail = ""
    if other:
        o_share, _ = neighbour_in_train(other[0])
        tail = f"; with runs held out, {o_share:.0%} do"
    return Finding(
        "neighbour_leak",
        f"Under stratified CV {share:.0%} of test samples have a neighbour {dt_ms:.1f} ms away "
        f"in the training folds, a near copy at 600 Hz{tail}.",
        "data",
        data_source(data),
    )


def scheme_f1(grid, data, feature_set: str = "paper") -> Finding | None:
    """Mean F1 of the classifiers and of the best one under each scheme present."""
    cells = [
        (s, _clf_cell(grid, feature_set, s))
        for s in ("stratified", "runs", "recordings", "blocked")
    ]
    cells = [(s, r) for s, r in cells if r is not None]
    if len(cells) < 2:
        return None
    parts = []
    for s, r in cells:
        b = _best(r)
        parts.append(
            f"{_mean_f1(r):.3f} {'(' + s + ')'} with {b.upper()} best at {r.summary[b]['f1']['mean']:.3f}"
        )
    return Finding(
        f"scheme_f1_{feature_set}",
        f"With the {feature_set} features the classifiers' mean F1 is " + "; ".join(parts) + ".",
        "data",
        data_source(data),
    )


def blocked_spread(grid, data, feature_set: str = "paper") -> Finding | None:
    """Why time blocks spread: folds that test one attack subset only (per-fold F1 of the best)."""
    from avpviz.evaluate import fold_coverage

    b = _cell(grid, feature_set, "blocked")
    if b is None:
        return None
    cov = fold_coverage(b.y, b.subset, b.fold)
    if cov["complete"] or len(cov["attack_subsets"]) < 2:
        return None
    k = _supervised(b)[0] if _supervised(b) else b.models[0]
    per = ", ".join(f"{f['f1']:.2f}" for f in b.per_fold[k])
    only = {
        f: v[0]
        for f, v in cov["per_fold"].items()
        if len(v) == 1 and len(cov["attack_subsets"]) > 1
    }
    groups: dict[str, list[int]] = {}
    for f, name in only.items():
        groups.setdefault(name, []).append(f)
    where = "; ".join(
        f"fold{'s' if len(fs) > 1 else ''} {', '.join(map(str, fs))} only {name}"
        for name, fs in sorted(groups.items())
    )
    r = _cell(grid, feature_set, "runs")
    tail = ""
    if r is not None:
        tail = (
            f"; with runs held out, stratified by class and subset, {k.upper()}'s F1 is "
            f"{r.summary[k]['f1']['mean']:.3f} ± {r.summary[k]['f1']['std']:.3f} against "
            f"{b.summary[k]['f1']['mean']:.3f} ± {b.summary[k]['f1']['std']:.3f}"
        )
    return Finding(
        f"blocked_spread_{feature_set}",
        f"Time blocks per class test attacks of one subset in some folds ({where}), so "
        f"{k.upper()}'s F1 per fold ({feature_set} features) swings: {per}{tail}.",
        "data",
        data_source(data),
    )


def stratified_gain(grid, data, feature_set: str = "paper") -> Finding | None:
    """Which classifiers score higher under stratified CV than with runs held out."""
    a, r = _clf_cell(grid, feature_set, "stratified"), _clf_cell(grid, feature_set, "runs")
    if a is None or r is None:
        return None
    keys = [k for k in _supervised(a) if k in r.summary]
    if not keys:
        return None
    diffs = {k: a.summary[k]["f1"]["mean"] - r.summary[k]["f1"]["mean"] for k in keys}
    up = [k for k in keys if diffs[k] > 0.01]
    flat = [k for k in keys if abs(diffs[k]) <= 0.01]
    down = [k for k in keys if diffs[k] < -0.01]
    parts = []
    if up:
        parts.append(
            "higher under stratified CV for "
            + ", ".join(f"{k.upper()} (+{diffs[k]:.3f})" for k in up)
        )
    if flat:
        parts.append("within 0.01 for " + ", ".join(k.upper() for k in flat))
    if down:
        parts.append("lower for " + ", ".join(f"{k.upper()} ({diffs[k]:+.3f})" for k in down))
    return Finding(
        f"stratified_gain_{feature_set}",
        f"Against runs held out ({feature_set} features), F1 is " + "; ".join(parts) + ": "
        "shuffled folds reward models that memorise near copies, not all models.",
        "data",
        data_source(data),
    )


def trivial_baseline(grid, data) -> Finding | None:
    """F1 of flagging everything (2p / (1 + p)) and how many classifiers do no better."""
    cells = [(fs, r) for (fs, s), r in sorted(grid.items()) if s == "runs" and _supervised(r)]
    if not cells:
        return None
    p = float(np.mean(cells[0][1].y == 1))
    base = 2 * p / (1 + p)
    parts = []
    for fs, r in cells:
        sup = _supervised(r)
        below = sum(r.summary[k]["f1"]["mean"] <= base for k in sup)
        parts.append(f"{below} of {len(sup)} with the {fs} features")
    return Finding(
        "trivial_baseline",
        f"Flagging every sample as an attack scores F1 = {base:.3f} here (attack share "
        f"{p:.1%}); with runs held out the classifiers that do no better are "
        + " and ".join(parts)
        + ".",
        "data",
        data_source(data),
    )


def physics_vs_paper(grid, data, scheme: str = "runs") -> Finding | None:
    """Mean and best F1 with the physics features against the paper's columns."""
    p, q = _clf_cell(grid, "paper", scheme), _clf_cell(grid, "physics", scheme)
    if p is None or q is None:
        return None
    mp, mq = _mean_f1(p), _mean_f1(q)
    verb = "raise" if mq > mp else "lower"
    bp, bq = _best(p), _best(q)
    return Finding(
        f"physics_vs_paper_{scheme}",
        f"Under {scheme} CV the physics features {verb} the classifiers' mean F1 from {mp:.3f} "
        f"(paper columns) to {mq:.3f}; best {bq.upper()} {q.summary[bq]['f1']['mean']:.3f} "
        f"against {bp.upper()} {p.summary[bp]['f1']['mean']:.3f}.",
        "data",
        data_source(data),
    )


def subset_recall(grid, data, feature_set: str = "paper") -> Finding | None:
    """Recall of the best classifier on each attack subset, runs held out."""
    r = _cell(grid, feature_set, "runs")
    if r is None:
        return None
    names = sorted(set(r.subset[r.y == 1]))
    if len(names) < 2:
        return None
    k = _best(r)
    parts = [f"{_flag_rate(r, k, (r.subset == n) & (r.y == 1)):.0%} on {n}" for n in names]
    return Finding(
        f"subset_recall_{feature_set}",
        f"With runs held out and the {feature_set} features, {k.upper()}'s recall is "
        + " and ".join(parts)
        + ".",
        "data",
        data_source(data, names),
    )


def laser_off(grid, data) -> Finding | None:
    """Simulated only: share of attack rows logged with the laser off, and how they are flagged."""
    if not _all_simulated(data):
        return None
    for (fs, scheme), r in sorted(grid.items()):
        if r.laser is None or scheme != "runs":
            continue
        attack = r.y == 1
        off = attack & (r.laser == 0)
        if not off.any():
            continue
        k = _best(r)
        return Finding(
            "laser_off",
            f"In the simulated attack subsets {off.sum() / attack.sum():.0%} of the rows labelled "
            "attack have the laser off (labels are per file); with the "
            f"{fs} features and runs held out, {k.upper()} flags "
            f"{_flag_rate(r, k, attack & (r.laser == 1)):.0%} of laser-on rows, "
            f"{_flag_rate(r, k, off):.0%} of laser-off attack rows and "
            f"{_flag_rate(r, k, r.y == 0):.0%} of normal rows.",
            "simulator",
            "simulator assumption: the laser's on/off schedule is avpviz's (the real files have "
            "no laser column); " + data_source(data),
        )
    return None


def label_clash(grid, data) -> Finding | None:
    """Share of rows whose paper columns have an exact copy carrying the other label."""
    from avpviz.features import build_features

    frame = _frame(data)
    if frame is None or "label" not in frame:
        return None
    try:
        X = build_features(frame, "paper").X
    except AVPDataError:
        return None
    _, group = np.unique(X, axis=0, return_inverse=True)
    group = group.ravel()
    y = frame["label"].to_numpy().astype(int)
    lo = np.full(group.max() + 1, 1)
    hi = np.zeros(group.max() + 1, dtype=int)
    np.minimum.at(lo, group, y)
    np.maximum.at(hi, group, y)
    clash = float(np.mean(lo[group] != hi[group]))
    if clash == 0:
        return None
    kind = _kind(data)
    why = (
        "in the simulator a parked car reads the same with or without the laser"
        if kind == "simulator"
        else "identical readings under both labels"
    )
    return Finding(
        "label_clash",
        f"{clash:.0%} of the rows have an exact copy in the paper's columns that carries the "
        f"other label ({why}), so no per-sample classifier can be right on all of them.",
        kind,
        (
            "simulator assumption (parked normal and parked attack stops); "
            if kind == "simulator"
            else ""
        )
        + data_source(data),
    )


def armdisarm(grid, data) -> Finding | None:
    """Precision and recall of the rule 'ArmDisarm = 0 means attack'."""
    frame = _frame(data)
    if frame is None or "armed" not in frame or "label" not in frame:
        return None
    armed = frame["armed"].to_numpy()
    y = frame["label"].to_numpy()
    if not ((y == 1).any() and (y == 0).any()):
        return None
    a0 = float(np.mean(armed[y == 1] == 0))
    n0 = float(np.mean(armed[y == 0] == 0))
    flagged = armed == 0
    prec = float(np.mean(y[flagged] == 1)) if flagged.any() else math.nan
    kind = _kind(data)
    return Finding(
        "armdisarm",
        f"ArmDisarm is 0 on {a0:.0%} of attack rows and {n0:.0%} of normal rows: the rule "
        f"'disarmed means attack' alone has precision {prec:.2f} and recall {a0:.2f}"
        + (
            (
                ", a figure that rests on the simulator's normal mix, in which no normal run parks "
                "disarmed (the paper lists no parked normal scenario; whether the real normal file "
                "has one is not known)."
                if n0 == 0
                else ", a figure that rests on the simulator's parked normal runs, which the paper "
                "never lists."
            )
            if kind == "simulator"
            else "."
        ),
        kind,
        (
            "simulator assumption (how often a normal run parks disarmed); "
            if kind == "simulator"
            else ""
        )
        + data_source(data),
    )


def best_detector(grid, data) -> Finding | None:
    """The best normal-only detector (ROC AUC) with runs held out."""
    det = [
        (k, r)
        for (fs, s), r in sorted(grid.items())
        if s == "runs"
        for k in r.models
        if catalog.MODELS[k].normal_only
    ]
    if not det:
        return None
    k, r = max(det, key=lambda kr: np.nan_to_num(kr[1].summary[kr[0]]["roc_auc"]["mean"]))
    s = r.summary[k]
    return Finding(
        "best_detector",
        f"The best normal-only detector, which never sees an attack in training, is "
        f"{k.upper()} on the {r.feature_set} features with ROC AUC {s['roc_auc']['mean']:.3f} "
        f"and F1 {s['f1']['mean']:.3f} (precision {s['precision']['mean']:.2f}) with runs held out.",
        "data",
        data_source(data),
    )


def real_vs_simulated(grid, data, seed: int = 0) -> Finding | None:
    """Mixed real and simulated subsets: how well a classifier tells their rows apart.

    A two-sample test: a logistic regression on the paper's columns, 5-fold CV
    grouped by run, predicts real (1) against simulated (0); ROC AUC 0.5 means
    the sources look alike to it, 1.0 that a model can learn the source instead
    of the attack.
    """
    origins = _origins(data)
    if {"real", "simulated"} - set(origins.values()):
        return None
    frame: Any = _frame(data)  # a frame: the origins above came from data
    from sklearn.linear_model import LogisticRegression
    from sklearn.metrics import roc_auc_score
    from sklearn.model_selection import GroupKFold, cross_val_predict
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from avpviz.features import build_features

    X = build_features(frame, "paper", include_armed=False).X
    real = np.array([origins.get(str(s)) == "real" for s in frame["subset"]], dtype=int)
    run = frame["run"].to_numpy()
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(real.size, size=min(real.size, 20000), replace=False))
    groups = run[idx]
    if np.unique(groups).size < 2:
        return None
    cv = GroupKFold(n_splits=min(5, np.unique(groups).size))
    p = cross_val_predict(
        make_pipeline(StandardScaler(), LogisticRegression(max_iter=500)),
        X[idx],
        real[idx],
        groups=groups,
        cv=cv,
        method="predict_proba",
    )[:, 1]
    auc = float(roc_auc_score(real[idx], p))
    return Finding(
        "real_vs_simulated",
        f"Real and simulated rows are mixed: a logistic regression on the paper's columns "
        f"tells them apart with ROC AUC {auc:.3f} (runs held out, {idx.size:,} rows), so a "
        "classifier can learn the source instead of the attack.",
        "data",
        data_source(data),
    )


#: Schemes in the order a verdict prefers them (the most honest first).
VERDICT_SCHEMES: tuple[str, ...] = ("recordings", "runs", "blocked", "stratified")

_SCHEME_WORDS = {
    "recordings": "Recordings held out",
    "runs": "Runs held out (the parked recording cut into chunks)",
    "blocked": "Time blocks held out",
    "stratified": "Stratified folds (the paper's; near copies in training)",
}


def _normal_subsets(result) -> list[str]:
    return sorted(set(np.asarray(result.subset)[np.asarray(result.y) == 0].astype(str)))


def normal_note(data, result=None) -> str:
    """``"rests on the simulated normal subset sim-normal ..."`` when the normal class is simulated."""
    origins = _origins(data)
    if result is not None:
        names = _normal_subsets(result)
    else:
        frame = _frame(data)
        if frame is None or "label" not in frame or "subset" not in frame:
            return ""
        names = sorted(set(frame.loc[frame["label"] == 0, "subset"].astype(str)))
    sim = [n for n in names if origins.get(n) == "simulated"]
    if not sim:
        return ""
    return (
        f"rests on the simulated normal subset{'s' if len(sim) > 1 else ''} {', '.join(sim)} "
        "(an assumption of the simulator: no real normal file here)"
    )


def _verdict_cell(grid):
    for scheme in VERDICT_SCHEMES:
        for fs in ("paper", "physics", "all"):
            r = _clf_cell(grid, fs, scheme)
            if r is not None:
                return fs, scheme, r
    return None


@memo_on_identity(maxsize=16)
def verdict(grid, data) -> Finding | None:
    """The detector judged where it matters: laser on a moving car, with the most honest folds.

    The cell with classifiers under the first scheme of :data:`VERDICT_SCHEMES`
    present; "best" is the largest share of moving-car attack rows flagged minus
    the share of normal rows flagged, at each model's own threshold
    (:func:`avpviz.scenarios.best_for`). Beside it the best single-column rule
    (``rule``) and, where there is one, the parked car.
    """
    from avpviz import scenarios as sc
    from avpviz.evaluate import rule_text

    cell = _verdict_cell(grid)
    if cell is None:
        return None
    fs, scheme, r = cell
    kinds = sc._kinds(r)
    moving = [n for n, k in kinds.items() if k == "moving"]
    best = sc.best_for(r, _supervised(r), "moving")
    if best is None:
        return None
    k, a, n = best
    text = (
        f"{_SCHEME_WORDS[scheme]}, laser on a moving car ({', '.join(moving)}; {fs} features): "
        f"the best classifier, {k.upper()}, flags {a:.1%} of its attack rows at {n:.1%} false "
        "alarms (normal rows flagged)"
        + (", no better than flagging rows at random" if a <= n else "")
    )
    rules = [q for q in _rules(r) if q == "rule"] or _rules(r)
    if rules:
        rb = sc.best_for(r, rules, "moving")
        if rb is not None:
            words = rule_text(r, rb[0])
            text += (
                f"; the best single-column rule ({words or catalog.MODELS[rb[0]].name}), "
                f"{rb[1]:.1%} at {rb[2]:.1%}"
            )
    else:
        text += "; no rule was trained beside it"
    parked = sc.best_for(r, _supervised(r), "parked")
    if parked is not None:
        text += (
            f". On the parked car the best classifier, {parked[0].upper()}, flags "
            f"{parked[1]:.1%} of its rows"
        )
    note = normal_note(data, r)
    return Finding(
        "verdict",
        text + ".",
        "data",
        data_source(data, [*moving, *_normal_subsets(r)]) + (f"; {note}" if note else ""),
    )


#: Two F1 figures closer than this count as equal [-].
F1_TIE = 0.005


def rule_vs_classifiers(grid, data) -> Finding | None:
    """Where the best single-column rule matches or beats every classifier (F1)."""
    from avpviz.evaluate import rule_text

    hits = []
    for (fs, scheme), r in sorted(grid.items()):
        sup = _supervised(r)
        if "rule" not in r.models or not sup:
            continue
        f_rule = r.summary["rule"]["f1"]["mean"]
        b = _best(r)
        f_best = r.summary[b]["f1"]["mean"]
        if np.isfinite(f_rule) and f_rule >= f_best - F1_TIE:
            hits.append(
                f"{scheme} CV with the {fs} features: the rule ({rule_text(r, 'rule')}) "
                f"F1 {f_rule:.3f}, the best classifier {b.upper()} {f_best:.3f}"
            )
    if not hits:
        return None
    return Finding(
        "rule_beats_classifiers",
        "A single-column rule matches or beats every classifier (F1 within "
        f"{F1_TIE} or above) under " + "; ".join(hits) + ".",
        "data",
        data_source(data),
    )


#: The findings in report order: (function, keyword arguments).
FINDINGS: tuple[tuple[Callable[..., Finding | None], dict[str, Any]], ...] = (
    (verdict, {}),
    (rule_vs_classifiers, {}),
    (neighbour_leak, {}),
    (scheme_f1, {"feature_set": "paper"}),
    (scheme_f1, {"feature_set": "physics"}),
    (blocked_spread, {"feature_set": "paper"}),
    (stratified_gain, {"feature_set": "paper"}),
    (stratified_gain, {"feature_set": "physics"}),
    (trivial_baseline, {}),
    (physics_vs_paper, {"scheme": "stratified"}),
    (physics_vs_paper, {"scheme": "runs"}),
    (subset_recall, {"feature_set": "paper"}),
    (laser_off, {}),
    (label_clash, {}),
    (armdisarm, {}),
    (best_detector, {}),
    (real_vs_simulated, {}),
)


#: Findings whose figures come from classifiers trained (or rules fitted) on the normal
#: class as well, or from the normal rows' share: they say when that class is simulated.
NORMAL_DEPENDENT: tuple[str, ...] = (
    "rule_beats_classifiers",
    "scheme_f1",
    "blocked_spread",
    "stratified_gain",
    "trivial_baseline",
    "physics_vs_paper",
    "subset_recall",
    "armdisarm",
    "best_detector",
    "label_clash",
)


def protocol_findings(grid: dict, data: Dataset | pd.DataFrame | None = None) -> list[Finding]:
    """Every finding the grid and the data support, in report order.

    A finding of :data:`NORMAL_DEPENDENT` gets :func:`normal_note` added to its
    source when the normal class is simulated (the verdict adds its own).
    """
    out = []
    note = normal_note(data)
    for fn, kw in FINDINGS:
        f = fn(grid, data, **kw)
        if f is None:
            continue
        if note and f.key.startswith(NORMAL_DEPENDENT) and note not in f.source_text:
            f = Finding(f.key, f.text, f.source, f"{f.source_text}; {note}")
        out.append(f)
    return out


# --------------------------------------------------------------------------- the paper


def paper_checks() -> list[dict]:
    """The paper's printed numbers that do not fit together, each with the check computed.

    Returns
    -------
    list of dict
        ``{"key", "claim", "check", "source"}``: what the paper prints, the
        computation that shows the inconsistency, and ``"paper"``.
    """
    from avpviz import vehicle

    out = []
    n_normal, n_attack = 45_001, 43_975  # Table II: samples of the released files
    t4_normal, t4_attack = 3_893, 13_902  # Table IV: samples behind one fold
    share = t4_attack / (t4_normal + t4_attack)
    strat = n_attack / (n_normal + n_attack)
    out.append(
        {
            "key": "table_iv_fold",
            "claim": f"Table IV counts {t4_normal:,} normal and {t4_attack:,} attack samples "
            f"({1 - share:.0%} / {share:.0%}).",
            "check": f"{t4_normal + t4_attack:,} rows is one fifth of the {n_normal + n_attack:,} "
            f"samples, so one test fold of 5; but a stratified split of {n_normal:,} normal and "
            f"{n_attack:,} attack samples gives each fold about {n_normal / 5:,.0f} normal and "
            f"{n_attack / 5:,.0f} attack ({strat:.1%} attack), not {share:.1%}. avpviz pools "
            "all folds of the chosen model instead.",
            "source": "paper",
        }
    )
    recall = 0.894
    out.append(
        {
            "key": "table_iii_vs_iv",
            "claim": "Table III: RF recall 0.894 at T = 0.5; Table IV: almost no attack sample "
            "misclassified for T between 0.4 and 0.5.",
            "check": f"Recall 0.894 at T = 0.5 misses {1 - recall:.1%} of attacks, about "
            f"{(1 - recall) * t4_attack:,.0f} of Table IV's {t4_attack:,} attack samples; "
            "lowering T to 0.4 can only recover those with scores in (0.4, 0.5], which near-zero "
            "misses would need for nearly all of them.",
            "source": "paper",
        }
    )
    recalls = {"LR": 0.872, "RF": 0.894, "XGB": 0.876, "KNN": 0.877, "SVC": 0.913, "MLP": 0.874}
    recalls["NB"] = 0.923
    above = sorted((k for k, v in recalls.items() if v > recalls["RF"]), key=lambda k: recalls[k])
    out.append(
        {
            "key": "rf_recall",
            "claim": "The text says Random Forest achieved the highest accuracy, precision, recall "
            "and F1 score (Experiment 2), and Table III prints RF's recall in bold.",
            "check": "Table III's own recall row gives RF "
            f"{recalls['RF']:.3f}, below "
            + " and ".join(f"{k} {recalls[k]:.3f}" for k in above)
            + f": {len(above)} classifiers have a higher recall than RF.",
            "source": "paper",
        }
    )
    printed = (1.1598, -3.6244)
    rep = vehicle.model_report(vehicle.QCAR_PAPER, convention="paper")
    a22, b2 = float(np.asarray(rep["A"])[1][1]), float(np.asarray(rep["B"]).ravel()[1])
    iz = vehicle.QCAR_PAPER.Iz
    # Both entries scale with 1 / Iz, so the Iz behind the printed ones is Iz * computed / printed.
    iz_a, iz_b = iz * a22 / printed[0], iz * b2 / printed[1]
    out.append(
        {
            "key": "iz",
            "claim": f"The paper prints the yaw-rate row entries A22 = {printed[0]} and "
            f"B2 = {printed[1]} for the QCar with Iz = {iz} kg m^2.",
            "check": f"Its own parameters give A22 = {a22:.4f} and B2 = {b2:.4f}; the printed "
            f"values follow from Iz = {iz_a:.6f} (A22) and {iz_b:.6f} (B2) kg m^2, so the paper "
            f"computed with an Iz of about {0.5 * (iz_a + iz_b):.6f}, not the {iz} it lists.",
            "source": "paper",
        }
    )
    ev = sorted(float(re) for re, _im in rep["eigenvalues"])
    out.append(
        {
            "key": "eq15_unstable",
            "claim": "Equation 15 is presented as the vehicle's lateral model.",
            "check": "As printed (no -v_x coupling in the v_y row) its state matrix at "
            f"v_x = 1 m/s has eigenvalues {', '.join(f'{e:+.4f}' for e in ev)} 1/s: "
            + (
                "growing modes, so integrated from a measured state it diverges."
                if max(ev) > 0
                else "no growing mode."
            ),
            "source": "paper",
        }
    )
    return out
