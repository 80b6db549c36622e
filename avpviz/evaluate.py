"""Cross-validation of the classifiers: out-of-fold scores, metrics, timings, cache.

Four schemes (:data:`CV_SCHEMES`, described for menus in :data:`CV_DESCRIPTIONS`):

``"stratified"``
    The paper's protocol (Experiment 2): stratified 5-fold cross-validation
    over all samples, shuffled with a seed. At 600 Hz neighbouring samples are
    near copies, so almost every test sample has a twin a millisecond away in
    the training folds: the scores measure memory more than detection.
``"runs"``
    Runs held out: every test fold is a set of whole runs (contiguous logging
    segments, :func:`avpviz.dataset.segment_runs`), built on scikit-learn's
    :class:`~sklearn.model_selection.StratifiedGroupKFold` with the runs as
    groups and class x subset as the strata, so each test fold holds runs of
    every attack subset when there are enough of them (:func:`fold_coverage`
    says when there are not). A subset whose class has fewer runs than folds
    (e.g. one continuous parked log) cannot be held out run by run: its runs
    are cut into ``2 n_splits`` contiguous chunks that act as the groups
    (:func:`run_groups`), and training drops the ``gap`` samples on either
    side of a test chunk of the same run. So a one-recording subset (the parked
    car) is tested on chunks of the very recording the folds train on, 0.1 s
    away: it measures memory of that recording, not detection of a new one.
``"recordings"``
    Recordings held out: the groups are recordings (:func:`recording_ids`: a
    stretch of one subset without a time gap over :data:`RECORDING_GAP_S`), and
    a recording is never cut. Within each stratum (class x subset) the
    recordings are dealt to folds with a seed, largest first to the fold with
    the fewest rows of that stratum; a stratum with fewer recordings than folds
    is held out one recording per fold (leave-one-recording-out for it), so a
    subset that is a single recording is tested once, whole, by models that
    never saw any of it (:func:`recording_plan` says so). No gap is needed.
``"blocked"``
    Time blocks per class: the samples of each class, with the subsets joined
    end to end in load order, are cut into ``n_splits`` equal contiguous
    blocks, dealt to folds with a seed. A block can span or miss whole subsets,
    so a fold may test the attacks of one subset only and train on the other:
    the fold-to-fold spread then comes from which subset a fold tests, not from
    how driving varies. Training drops every sample within ``gap`` samples of a
    test sample of the same run (``gap`` = the feature window, at least
    :data:`MIN_GAP`).

:func:`cross_validate` returns a :class:`CVResult`: out-of-fold attack scores
per model, the fold of each sample, per-fold and mean +/- std metrics
(precision, recall, F1 and accuracy of the attack class at the model's
threshold, ROC AUC, PR AUC), fit and predict seconds. It works on the rows in
a canonical order (subsets sorted by name, time order within each), so folds,
fits and scores do not depend on the order the files were loaded in; the
result's arrays are in the order of the data as given. Results are stored per
model through :mod:`avpviz.store` (the disk cache and the shipped results),
keyed by the data's fingerprint, the feature set, the model and its
parameters, the scheme, the number of folds and the seed.

Scores are stored on a grid of 1/65535 (16 bits); metrics are computed on the
stored scores, so a cached and a fresh result agree exactly.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
import warnings
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from avpviz import _utils, store
from avpviz import catalog as _catalog
from avpviz._imports import lazy_module
from avpviz._utils import precision_recall_f1, run_ends, run_starts
from avpviz.cvresult import N_SPLITS, CVResult, summarize
from avpviz.dataset import Dataset, scenario_kinds, segment_runs
from avpviz.errors import AVPDataError
from avpviz.features import FEATURE_SETS, WINDOWS, build_features, parse_drop_columns

# scikit-learn (through avpviz.models) is imported when a model is first trained, not with
# this module: the app's page reads results and schemes long before (see avpviz.catalog).
_models = lazy_module("avpviz.models")

__all__ = [
    "CV_SCHEMES",
    "DETECTOR_THRESHOLD",
    "METRICS",
    "N_SPLITS",
    "CV_DESCRIPTIONS",
    "DETECTOR_FEATURES",
    "canonical_order",
    "cross_validate",
    "cv_key",
    "fold_coverage",
    "fold_importance",
    "mean_importance",
    "RECORDING_GAP_S",
    "recording_folds",
    "recording_ids",
    "recording_plan",
    "rule_text",
    "run_groups",
    "scheme_gap",
    "fold_metrics",
    "make_splits",
    "table_iii",
]

#: Cross-validation schemes accepted by :func:`make_splits` and :func:`cross_validate`.
CV_SCHEMES: tuple[str, ...] = ("stratified", "runs", "recordings", "blocked")

#: A time gap longer than this ends a recording [s] (see :func:`recording_ids`).
RECORDING_GAP_S = 1.0

#: Features the normal-only detectors are trained on by default, wherever they are
#: trained: they score distance from normal behaviour, which the model residuals and
#: depth-consistency features measure; on the raw paper columns a parked normal car
#: and a blinded camera look alike (physics-residual F1 0.014 there on the bundled data).
DETECTOR_FEATURES = "physics"

#: One-line label and description of each scheme, for menus and reports.
CV_DESCRIPTIONS: dict[str, tuple[str, str]] = {
    "stratified": (
        "stratified 5-fold (paper)",
        "rows shuffled into folds with the class shares kept; a test row's neighbour 1-2 ms away "
        "is almost always in training",
    ),
    "runs": (
        "runs held out",
        "whole runs per test fold, stratified by class and subset; a subset with fewer runs "
        "than folds (the one parked recording) is cut into contiguous chunks with a gap, so its "
        "test chunks are scored by models trained on the other chunks of the same recording",
    ),
    "recordings": (
        "recordings held out",
        "whole recordings (no time gap over 1 s) per test fold, never cut; a subset with fewer "
        "recordings than folds is held out one recording per fold, so a one-recording subset "
        "is tested whole by models that never saw any of it",
    ),
    "blocked": (
        "time blocks per class",
        "each class cut into contiguous blocks across the subsets joined end to end; a fold "
        "may test one attack subset only",
    ),
}


#: Metrics per fold, in table order.
METRICS: tuple[str, ...] = _utils.METRICS

# Table III keeps the paper's spelling "F1 Score" (the shipped REPORT.md prints it).
_METRIC_LABELS = {**_utils.METRIC_LABELS, "f1": "F1 Score"}

#: Alarm threshold of the supervised classifiers (class with the larger probability).
CLASSIFIER_THRESHOLD = 0.5
#: Alarm threshold of the normal-only detectors, ``T = 1 - a`` for a target
#: false-alarm rate ``a`` of 1 % on normal data.
DETECTOR_THRESHOLD = 0.99

#: Smallest blocked-CV gap [samples], even for features without a window: 0.1 s at
#: 600 Hz, longer than the held steering (8.4 ms) and distance (10 ms) values, so one
#: held reading never sits on both sides of a block edge.
MIN_GAP = 60

_Q = 65535.0  # score grid


# --------------------------------------------------------------------------- splits


def _near(mask: np.ndarray, run: np.ndarray, gap: int) -> np.ndarray:
    """Samples within ``gap`` samples of a ``mask`` sample of the same run (mask included)."""
    if gap <= 0:
        return mask.copy()
    starts, ends = run_starts(run), run_ends(run)
    c = np.concatenate([[0], np.cumsum(mask)])
    i = np.arange(mask.size)
    lo = np.maximum(i - gap, starts)
    hi = np.minimum(i + gap, ends)
    return (c[hi + 1] - c[lo]) > 0


def _check_classes(y: np.ndarray, n_splits: int) -> np.ndarray:
    classes, counts = np.unique(y, return_counts=True)
    if classes.size < 2:
        raise AVPDataError(
            "cross-validation needs normal and attack samples; found only "
            + ("attack" if classes.size and classes[0] == 1 else "normal"),
            "cv",
        )
    if counts.min() < n_splits:
        c = int(classes[np.argmin(counts)])
        raise AVPDataError(
            f"only {int(counts.min())} {'attack' if c == 1 else 'normal'} samples "
            f"for {n_splits} folds",
            "cv",
        )
    return classes


def _codes(values: Any, n: int, what: str = "subset") -> np.ndarray:
    values = np.asarray(values)
    if values.shape != (n,):
        raise AVPDataError(f"{what} must have one entry per sample ({n}), got {values.shape}", "cv")
    return np.unique(values.astype(str), return_inverse=True)[1].ravel().astype(np.int64)


def run_groups(
    y: Any, run: Any, subset: Any, n_splits: int = N_SPLITS
) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """Groups of the "runs" scheme: whole runs, or contiguous chunks of too few runs.

    A stratum (class x subset) with at least ``n_splits`` runs keeps each run
    as one group. A stratum with fewer runs than folds cannot put a run in
    every test fold, so its samples, in order, are cut into ``2 n_splits``
    contiguous chunks of about equal length (never across a run boundary), and
    each chunk is a group.

    Parameters
    ----------
    y, run : array_like of int, shape (n,)
        Labels and run ids (samples in time order within a run).
    subset : array_like, shape (n,)
        Subset of each sample (any hashable codes).
    n_splits : int

    Returns
    -------
    groups : numpy.ndarray of int, shape (n,)
    chunked : list of (label, subset code, n_runs)
        The strata that were cut into chunks, with how many runs they had.
    """
    y = np.asarray(y).astype(np.int64)
    run = np.asarray(run).astype(np.int64)
    sub = np.unique(np.asarray(subset).astype(str), return_inverse=True)[1].ravel()
    # A group never spans two strata, even if a run mixes labels.
    _, groups = np.unique(np.column_stack([run, y, sub]), axis=0, return_inverse=True)
    groups = groups.ravel().astype(np.int64)
    chunked = []
    next_id = int(groups.max(initial=-1)) + 1
    for c in np.unique(y):
        for s_ in np.unique(sub[y == c]):
            idx = np.flatnonzero((y == c) & (sub == s_))
            n_runs = np.unique(run[idx]).size
            if n_runs >= n_splits:
                continue
            m = 2 * n_splits
            chunk = np.minimum((np.arange(idx.size) * m) // max(idx.size, 1), m - 1)
            # a new chunk also starts at every run boundary inside the stratum
            new = np.r_[True, (chunk[1:] != chunk[:-1]) | (run[idx][1:] != run[idx][:-1])]
            groups[idx] = next_id + np.cumsum(new) - 1
            next_id = int(groups[idx].max()) + 1
            chunked.append((int(c), int(s_), int(n_runs)))
    return groups, chunked


def recording_ids(
    t: Any, y: Any = None, subset: Any = None, gap_s: float = RECORDING_GAP_S
) -> np.ndarray:
    """Recording of each row: a stretch of one subset and label without a time gap over ``gap_s``.

    A new recording starts where the subset or the label changes, where time
    steps back, or where the step to the previous row exceeds ``gap_s``. Runs
    (:func:`avpviz.dataset.segment_runs`) are cut at 20 median steps (34 ms at
    600 Hz), so a recording is one or more whole runs: a continuous log is one
    recording, however long.

    Parameters
    ----------
    t : array_like of float, shape (n,)
        Timestamps [s], in time order within each subset.
    y : array_like of int, shape (n,), optional
        Labels.
    subset : array_like, shape (n,), optional
        Subset (file) of each row.
    gap_s : float
        Longest step inside a recording [s].

    Returns
    -------
    numpy.ndarray of int, shape (n,)
        0, 1, ... in row order.
    """
    t = np.asarray(t, dtype=float)
    n = t.size
    if t.ndim != 1:
        raise AVPDataError(f"t must be a 1-D array, got shape {t.shape}", "cv")
    if not np.isfinite(t).all():
        raise AVPDataError("recordings need finite timestamps; t has NaN or inf", "cv")
    if not float(gap_s) > 0:
        raise AVPDataError(f"the recording gap must be positive, got {gap_s!r} s", "cv")
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    dt = np.diff(t)
    new = (dt > float(gap_s)) | (dt < 0)
    for other in (y, subset):
        if other is not None:
            codes = _codes(other, n, "y" if other is y else "subset")
            new |= codes[1:] != codes[:-1]
    return np.concatenate([[0], np.cumsum(new)]).astype(np.int64)


def recording_folds(
    y: Any, recording: Any, subset: Any = None, n_splits: int = N_SPLITS, seed: int = 0
) -> np.ndarray:
    """Test fold of each row under "recordings held out".

    Within each stratum (class x subset) the recordings are dealt largest first
    (equal sizes in a seeded random order) to the fold holding the fewest rows
    of that stratum so far (ties: the fold with the fewest rows in all, then
    the lowest number); the folds are then numbered in a seeded random order,
    so the seed decides which fold tests what. A stratum with fewer recordings than folds therefore puts each of
    its recordings in a fold of its own (leave-one-recording-out for it), and
    one with a single recording is tested once, whole.

    Parameters
    ----------
    y : array_like of int, shape (n,)
    recording : array_like of int, shape (n,)
        Recording ids (:func:`recording_ids`); rows of one id go to one fold.
    subset : array_like, shape (n,), optional
    n_splits : int
    seed : int

    Returns
    -------
    numpy.ndarray of int, shape (n,)
        Fold 0 .. n_splits - 1 of each row.
    """
    y = np.asarray(y).astype(np.int64)
    n = y.size
    rec = _codes(recording, n)
    sub = np.zeros(n, dtype=np.int64) if subset is None else _codes(subset, n)
    strata = _codes(np.char.add(y.astype(str), np.char.add("|", sub.astype(str))), n)
    rng = np.random.default_rng(seed)
    fold_of_rec = np.full(int(rec.max(initial=-1)) + 1, -1, dtype=np.int64)
    total = np.zeros(n_splits, dtype=np.int64)
    sizes = np.bincount(rec, minlength=fold_of_rec.size)
    for st in range(int(strata.max(initial=-1)) + 1):
        recs = np.unique(rec[strata == st])
        recs = recs[rng.permutation(recs.size)]
        recs = recs[np.argsort(-sizes[recs], kind="stable")]
        here = np.zeros(n_splits, dtype=np.int64)
        for r in recs:
            k = int(np.lexsort((np.arange(n_splits), total, here))[0])
            fold_of_rec[r] = k
            here[k] += sizes[r]
            total[k] += sizes[r]
    return rng.permutation(n_splits)[fold_of_rec[rec]]


def recording_plan(
    y: Any, recording: Any, subset: Any, fold: Any, t: Any = None, n_splits: int = N_SPLITS
) -> dict:
    """How "recordings held out" tested each stratum, in words.

    Parameters
    ----------
    y, recording, subset, fold : array_like, shape (n,)
    t : array_like of float, optional
        Timestamps [s], for the length of a single recording.
    n_splits : int

    Returns
    -------
    dict
        ``strata``: list of ``{"label", "subset", "recordings", "folds",
        "held_out_whole"}`` (``held_out_whole``: the stratum is one recording,
        so its figures come from one fold whose models never saw it), and
        ``text``: one or two sentences saying so.
    """
    y = np.asarray(y).astype(int)
    rec = np.asarray(recording)
    sub = np.asarray(subset).astype(str)
    fold = np.asarray(fold)
    tt = None if t is None else np.asarray(t, dtype=float)
    out = []
    single, loro = [], []
    for c in (0, 1):
        for s_ in sorted(set(sub[y == c])):
            m = (y == c) & (sub == s_)
            n_rec = int(np.unique(rec[m]).size)
            folds = sorted(set(fold[m].tolist()))
            whole = n_rec == 1
            out.append(
                {
                    "label": c,
                    "subset": s_,
                    "recordings": n_rec,
                    "folds": folds,
                    "held_out_whole": whole,
                }
            )
            what = f"{s_} ({'attack' if c else 'normal'})"
            if whole:
                dur = "" if tt is None else f", {float(np.ptp(tt[m])):.1f} s"
                single.append(f"{what} is one recording{dur}, tested whole in fold {folds[0]}")
            elif n_rec < n_splits:
                loro.append(f"{what} has {n_rec} recordings, one per fold")
    parts = []
    if single:
        parts.append(
            "; ".join(single)
            + ": it cannot be both trained on and tested, so its figures are those of models "
            "that never saw any of it, and the other folds train on it."
        )
    if loro:
        parts.append("Fewer recordings than folds: " + "; ".join(loro) + ".")
    if not parts:
        parts.append(f"Every subset has at least {n_splits} recordings: no recording is cut.")
    return {"strata": out, "text": " ".join(parts)}


@_utils.memo_on_identity()
def fold_coverage(y: Any, subset: Any, fold: Any) -> dict:
    """Which attack subsets each test fold holds.

    Parameters
    ----------
    y : array_like of int, shape (n,)
    subset : array_like of str, shape (n,)
    fold : array_like of int, shape (n,)
        Test fold of each sample (-1: never tested).

    Returns
    -------
    dict
        ``attack_subsets`` (sorted names), ``per_fold`` (fold -> list of the
        attack subsets it tests), ``complete`` (every fold tests every attack
        subset) and ``text``, one sentence saying so.
    """
    y = np.asarray(y)
    subset = np.asarray(subset).astype(str)
    fold = np.asarray(fold)
    names = sorted(set(subset[y == 1]))
    per_fold = {}
    for k in sorted(set(fold[fold >= 0].tolist())):
        per_fold[int(k)] = sorted(set(subset[(fold == k) & (y == 1)]))
    missing = {k: [s for s in names if s not in v] for k, v in per_fold.items()}
    complete = all(not m for m in missing.values())
    if len(names) < 2:
        text = f"All attack rows come from one subset ({', '.join(names) or 'none'})."
    elif complete:
        text = f"Every test fold holds attack rows of each of {', '.join(names)}."
    else:
        parts = [f"fold {k} has none of {', '.join(m)}" for k, m in missing.items() if m]
        text = "Not every test fold holds every attack subset: " + "; ".join(parts) + "."
    return {"attack_subsets": names, "per_fold": per_fold, "complete": complete, "text": text}


def make_splits(
    y: Any,
    run: Any,
    scheme: str,
    n_splits: int = N_SPLITS,
    seed: int = 0,
    gap: int = 0,
    blocks_per_fold: int = 1,
    subset: Any = None,
    t: Any = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Train/test index pairs of a cross-validation scheme.

    Parameters
    ----------
    y : array_like of int, shape (n,)
        Labels (0 normal, 1 attack).
    run : array_like of int, shape (n,)
        Contiguous segment id of each sample (samples in time order within a run).
    scheme : {"stratified", "runs", "recordings", "blocked"}
        See the module docstring.
    n_splits : int
        Number of folds, at least 2.
    seed : int
        Seed of the shuffle (stratified), of the dealing of blocks (blocked), or
        of the order of equally spread groups (runs: ``StratifiedGroupKFold``
        places groups greedily, largest class spread first, so the seed only
        breaks ties and often changes nothing).
    gap : int
        Blocked and runs: training leaves out samples within ``gap`` samples of a
        test sample of the same run [samples] (under "runs" only chunks of a cut
        run have such neighbours).
    blocks_per_fold : int
        Blocked only: contiguous blocks per class in each fold.
    subset : array_like of str, shape (n,), optional
        Runs and recordings: subset of each sample, the second stratum beside
        the class (default: one subset).
    t : array_like of float, shape (n,), optional
        Recordings only: timestamps [s], from which :func:`recording_ids` finds
        the recordings. Without it every run is taken as a recording.

    Returns
    -------
    list of (train_idx, test_idx)
        Sorted integer indices; the test sets partition ``range(n)``.

    Raises
    ------
    AVPDataError
        Unknown scheme, bad sizes, a class with fewer samples than blocks, or
        fewer groups than folds.
    """
    if scheme not in CV_SCHEMES:
        raise AVPDataError(
            f"cv scheme must be one of {', '.join(CV_SCHEMES)}, not {scheme!r}", "cv"
        )
    y = np.asarray(y)
    run = np.asarray(run)
    if y.ndim != 1 or run.shape != y.shape:
        raise AVPDataError(
            f"y and run must be 1-D arrays of the same length, got {y.shape} and {run.shape}", "cv"
        )
    n_splits, gap, blocks_per_fold = int(n_splits), int(gap), int(blocks_per_fold)
    if n_splits < 2:
        raise AVPDataError(f"n_splits must be at least 2, got {n_splits}", "cv")
    if gap < 0:
        raise AVPDataError(f"gap must be 0 or more samples, got {gap}", "cv")
    if blocks_per_fold < 1:
        raise AVPDataError(f"blocks_per_fold must be at least 1, got {blocks_per_fold}", "cv")
    from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold  # at first use

    classes = _check_classes(y, n_splits)
    n = y.size
    if scheme == "stratified":
        skf = StratifiedKFold(n_splits=n_splits, shuffle=True, random_state=seed)
        return [(tr, te) for tr, te in skf.split(np.zeros((n, 1)), y)]
    if scheme == "runs":
        sub = np.zeros(n, dtype=np.int64) if subset is None else _codes(subset, n)
        groups, _ = run_groups(y, run, sub, n_splits)
        strata = _codes(np.char.add(y.astype(str), np.char.add("|", sub.astype(str))), n)
        n_groups = np.unique(groups).size
        if n_groups < n_splits:
            raise AVPDataError(f"only {n_groups} runs or chunks for {n_splits} folds", "cv")
        sgkf = StratifiedGroupKFold(n_splits=n_splits, shuffle=True, random_state=seed)
        out = []
        with warnings.catch_warnings():
            # "The least populated class has only k members": said by fold_coverage instead.
            warnings.simplefilter("ignore", UserWarning)
            folds = list(sgkf.split(np.zeros((n, 1)), strata, groups))
        for _, te in folds:
            test = np.zeros(n, dtype=bool)
            test[te] = True
            train = ~_near(test, run, gap)
            out.append((np.flatnonzero(train), np.sort(te)))
        return out
    if scheme == "recordings":
        return _recording_splits(y, run, subset, t, n_splits, seed)

    rng = np.random.default_rng(seed)
    fold = np.full(n, -1)
    m = n_splits * blocks_per_fold
    for c in classes:
        idx = np.flatnonzero(y == c)
        if idx.size < m:
            raise AVPDataError(
                f"only {idx.size} {'attack' if c == 1 else 'normal'} samples for {m} blocks", "cv"
            )
        edges = np.linspace(0, idx.size, m + 1).round().astype(int)
        deal = rng.permutation(m) % n_splits
        for b in range(m):
            fold[idx[edges[b] : edges[b + 1]]] = deal[b]
    out = []
    for k in range(n_splits):
        test = fold == k
        train = ~_near(test, run, gap)
        out.append((np.flatnonzero(train), np.flatnonzero(test)))
    return out


def _recording_splits(
    y: np.ndarray, run: np.ndarray, subset: Any, t: Any, n_splits: int, seed: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The "recordings" branch of :func:`make_splits`."""
    n = y.size
    sub = np.zeros(n, dtype=np.int64) if subset is None else _codes(subset, n)
    if t is None:
        rec = recording_ids(
            np.zeros(n), y, np.char.add(np.char.add(sub.astype(str), "|"), run.astype(str))
        )
    else:
        tt = np.asarray(t, dtype=float)
        if tt.shape != y.shape:
            raise AVPDataError(f"t must have one entry per sample ({n}), got {tt.shape}", "cv")
        rec = recording_ids(tt, y, sub)
    n_rec = int(rec.max(initial=-1)) + 1
    if n_rec < n_splits:
        raise AVPDataError(f"only {n_rec} recordings for {n_splits} folds", "cv")
    fold = recording_folds(y, rec, sub, n_splits, seed)
    out = []
    for k in range(n_splits):
        test = fold == k
        for c in (0, 1):
            if not np.any(~test & (y == c)):
                what = "attack" if c == 1 else "normal"
                raise AVPDataError(
                    f"every {what} row is in one recording: the fold that tests it has no "
                    f"{what} rows to train on",
                    "cv",
                )
        out.append((np.flatnonzero(~test), np.flatnonzero(test)))
    return out


# --------------------------------------------------------------------------- metrics


def fold_metrics(
    y: np.ndarray, scores: np.ndarray, threshold: float = CLASSIFIER_THRESHOLD
) -> dict:
    """Attack-class metrics of one fold.

    A sample is flagged when ``score > threshold``. ``precision = TP / (TP + FP)``
    (NaN when nothing is flagged), ``recall = TP / (TP + FN)``,
    ``f1 = 2 TP / (2 TP + FP + FN)``, ``accuracy = (TP + TN) / n``, ROC AUC and PR
    AUC (average precision) of the scores (NaN when the fold has one class).
    """
    from sklearn.metrics import average_precision_score, roc_auc_score  # at first use: see catalog

    y = np.asarray(y).astype(int)
    s = np.asarray(scores, dtype=float)
    flag = s > threshold
    tp = int(np.sum(flag & (y == 1)))
    fp = int(np.sum(flag & (y == 0)))
    fn = int(np.sum(~flag & (y == 1)))
    tn = int(np.sum(~flag & (y == 0)))
    both = 0 < y.sum() < y.size
    precision, recall, f1 = precision_recall_f1(tp, fp, fn)
    return {
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "accuracy": (tp + tn) / y.size if y.size else math.nan,
        "roc_auc": float(roc_auc_score(y, s)) if both else math.nan,
        "pr_auc": float(average_precision_score(y, s)) if both else math.nan,
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "tn": tn,
    }


# --------------------------------------------------------------------------- run


def _frame_of(data: Dataset | pd.DataFrame) -> tuple[pd.DataFrame, str]:
    if isinstance(data, Dataset):
        data.check_trainable()
        return data.frame(), data.fingerprint()
    if isinstance(data, pd.DataFrame):
        if "label" not in data:
            raise AVPDataError("the frame has no 'label' column (0 normal, 1 attack)", "cv")
        frame = data
        if "run" not in frame:
            frame = frame.assign(run=segment_runs(frame["t"].to_numpy(float)))
        h = pd.util.hash_pandas_object(frame.drop(columns=["subset"], errors="ignore"), index=False)
        return frame, hashlib.sha256(h.to_numpy().tobytes()).hexdigest()[:16]
    raise AVPDataError(
        f"cross-validation needs a Dataset or DataFrame, got {type(data).__name__}", "cv"
    )


def _scenarios_of(frame: pd.DataFrame) -> dict[str, str]:
    try:
        return scenario_kinds(frame)
    except AVPDataError:
        return {}


def canonical_order(frame: pd.DataFrame) -> np.ndarray:
    """Row order that does not depend on the order subsets were loaded in.

    Subsets sorted by name, rows of a subset in their own (time) order. Run ids
    are renumbered in that order by :func:`cross_validate`.

    Returns
    -------
    numpy.ndarray of int
        ``frame.iloc[order]`` is the canonical frame.
    """
    if "subset" not in frame:
        return np.arange(len(frame))
    sub = frame["subset"].astype(str).to_numpy()
    return np.lexsort((np.arange(sub.size), sub))


def _check_models(models: Iterable[str]) -> list[str]:
    if isinstance(models, str):
        models = [m for m in models.split(",") if m.strip()]
    keys = [m.strip() for m in models]
    if not keys:
        raise AVPDataError("no models chosen", "models")
    for k in keys:
        _models.describe_model(k)
    if len(set(keys)) != len(keys):
        raise AVPDataError(f"a model is listed twice: {','.join(keys)}", "models")
    return keys


def scheme_gap(cv: str, window: int) -> int:
    """Samples left out of training beside a test sample of the same run [samples].

    Stratified: 0 (the paper's protocol). Runs and blocked: the feature window,
    at least :data:`MIN_GAP`. Under "runs" it only matters inside a run cut into
    chunks (:func:`run_groups`); whole held-out runs have no neighbour in training.
    """
    return max(int(window), MIN_GAP) if cv in ("runs", "blocked") else 0


def cv_key(
    fingerprint: str,
    feature_set: str,
    include_armed: bool,
    windows: tuple[int, int],
    cv: str,
    gap: int,
    seed: int,
    n_splits: int,
    drop_columns: tuple[str, ...] = (),
) -> str:
    """Key of a cross-validation set-up: every input that changes a model's scores.

    ``drop_columns`` enters the key only when not empty, so the keys of the
    set-ups without dropped columns (and the shipped results) stay as they were.
    """
    key = {
        "v": store.CACHE_VERSION,
        "data": fingerprint,
        "features": feature_set,
        "armed": bool(include_armed),
        "windows": list(windows) if feature_set != "paper" else None,
        "cv": cv,
        "gap": gap,
        "seed": seed,
        "n_splits": n_splits,
    }
    if drop_columns:
        key["drop"] = sorted(drop_columns)
    return store.hash_key(key)


#: Held-out rows per fold behind the permutation importance (a seeded, stratified subsample).
IMPORTANCE_ROWS = 1000
#: Shuffles of each column in the permutation importance.
IMPORTANCE_REPEATS = 2


def _roc_auc(y: np.ndarray, s: np.ndarray) -> float:
    """``sklearn.metrics.roc_auc_score(y, s)`` of 0/1 labels holding both classes, the same
    number (its arithmetic: the ROC curve without collinear points, the trapezoid rule).

    Without sklearn's input checks, which cost about 5 ms a call; the permutation
    importance scores every column twice per fold. Scores that are not all finite go
    to sklearn, for its error.
    """
    from scipy.integrate import trapezoid
    from sklearn.metrics import roc_auc_score

    s = np.asarray(s)
    if s.dtype.kind != "f" or not np.isfinite(s).all():
        return float(roc_auc_score(y, s))
    order = np.argsort(-s, kind="stable")  # highest score first
    s, pos = s[order], (np.asarray(y)[order] == 1).astype(np.float64)
    # the counts at each distinct score's last row (they do not depend on the order of ties)
    idx = np.r_[np.flatnonzero(np.diff(s)), s.size - 1]
    tps = np.cumsum(pos)[idx]
    fps = 1 + idx - tps
    if fps.size > 2:
        keep = np.r_[True, np.logical_or(np.diff(fps, 2), np.diff(tps, 2)), True]
        fps, tps = fps[keep], tps[keep]
    tpr = np.r_[0.0, tps] / tps[-1]
    fpr = np.r_[0.0, fps] / fps[-1]
    return float(trapezoid(tpr, fpr))


def fold_importance(
    model: Any,
    X_test: np.ndarray,
    y_test: np.ndarray,
    seed: int,
    rows: int = IMPORTANCE_ROWS,
    repeats: int = IMPORTANCE_REPEATS,
) -> list[float] | None:
    """Permutation importance of each column on a held-out fold: the drop in ROC AUC [-].

    :func:`sklearn.inspection.permutation_importance` on a seeded subsample of
    ``rows`` test rows (the same share of each class as the fold), each column
    shuffled ``repeats`` times; the score is the ROC AUC of
    :func:`avpviz.models.attack_scores`, so classifiers, rules and detectors are
    measured alike. A column the model does not look at scores 0.

    Returns
    -------
    list of float or None
        Mean drop in ROC AUC per column; None when the fold holds one class.
    """
    from joblib import parallel_config
    from sklearn.inspection import permutation_importance

    y_test = np.asarray(y_test).astype(int)
    if not 0 < y_test.sum() < y_test.size:
        return None
    rng = np.random.default_rng(seed)
    idx = np.arange(y_test.size)
    if y_test.size > rows:
        from sklearn.model_selection import train_test_split

        idx, _ = train_test_split(idx, train_size=rows, stratify=y_test, random_state=seed)
        idx = np.sort(idx)
    Xs, ys = X_test[idx], y_test[idx]
    if not 0 < ys.sum() < ys.size:
        return None

    def auc(est: Any, X: np.ndarray, y: np.ndarray) -> float:
        return _roc_auc(y, _models.attack_scores(est, X))

    # Predictions one at a time: a forest's own threads per call (twice per column) cost
    # more than they save on a fold's 1,000 rows (measured 3-7x slower, more under load),
    # and their order of summing the trees' votes is not fixed.
    with parallel_config(backend="sequential"):
        res = permutation_importance(
            model, Xs, ys, scoring=auc, n_repeats=repeats, random_state=int(rng.integers(2**31))
        )
    return [float(v) for v in res.importances_mean]


def mean_importance(result: Any, key: str) -> dict[str, float] | None:
    """Mean permutation importance per feature over the folds (see :func:`fold_importance`).

    None for an entry computed without it (or folds of one class only).
    """
    per = [f.get("importance") for f in result.per_fold.get(key, [])]
    per = [p for p in per if p is not None]
    if not per or len(per[0]) != len(result.feature_names):
        return None
    mean = np.mean(np.asarray(per, dtype=float), axis=0)
    return {n: float(v) for n, v in zip(result.feature_names, mean, strict=True)}


def _run_model(
    key: str,
    X: np.ndarray,
    y: np.ndarray,
    splits: list[tuple[np.ndarray, np.ndarray]],
    names: list[str],
    seed: int,
    exact: bool,
    threshold: float,
    jobs: int,
    progress: Callable[[str, int, int], Any] | None,
    importance: bool = True,
) -> tuple[np.ndarray, list[dict]]:
    """Fit ``key`` on every training fold; out-of-fold scores and per-fold metrics."""
    spec = _models.MODELS[key]
    n_splits = len(splits)
    scores = np.full(y.size, np.nan)

    def run_fold(k: int) -> tuple[np.ndarray, dict]:
        tr, te = splits[k]
        model = _models.make_model(key, seed=seed, exact=exact)
        t0 = time.perf_counter()
        if spec.normal_only:
            model.fit(X[tr[y[tr] == 0]], feature_names=names)
        else:
            model.fit(X[tr], y[tr])
        t1 = time.perf_counter()
        s = _models.attack_scores(model, X[te])
        t2 = time.perf_counter()
        s = np.round(np.clip(s, 0.0, 1.0) * _Q) / _Q
        m = fold_metrics(y[te], s, threshold)
        m.update(
            fit_seconds=t1 - t0, predict_seconds=t2 - t1, n_train=int(tr.size), n_test=int(te.size)
        )
        if spec.rule:
            m["rule"] = model.describe(names, threshold)
        if importance:
            t3 = time.perf_counter()
            m["importance"] = fold_importance(model, X[te], y[te], seed + k)
            m["importance_seconds"] = time.perf_counter() - t3
        return s, m

    # Models that use their own threads (forest, neighbours) run fold by fold; the
    # single-threaded ones fit their folds side by side in threads (numpy, libsvm,
    # liblinear and the SGD solvers release the GIL). Results do not depend on it.
    workers = 1 if key in _models.MULTITHREADED else jobs
    done: list[Any] = [None] * n_splits  # (scores, metrics) per fold, all set below
    # One BLAS thread: on a shared or 1-CPU machine idle BLAS threads spin-wait
    # (measured here: an MLP fit 30x slower with two BLAS threads under load).
    # Convergence warnings of capped iterations are expected and labelled in the note.
    with warnings.catch_warnings(), threadpool_limits(limits=1, user_api="blas"):
        warnings.simplefilter("ignore")
        if workers == 1:
            for k in range(n_splits):
                if progress is not None:
                    progress(key, k, n_splits)
                done[k] = run_fold(k)
        else:
            if progress is not None:
                progress(key, 0, n_splits)
            with ThreadPoolExecutor(max_workers=workers) as pool:
                futures = {pool.submit(run_fold, k): k for k in range(n_splits)}
                for i, fut in enumerate(as_completed(futures), start=1):
                    done[futures[fut]] = fut.result()
                    if progress is not None and i < n_splits:
                        progress(key, i, n_splits)
    folds_info: list[dict] = []
    for k, (_, te) in enumerate(splits):
        s_k, m_k = done[k]
        scores[te] = s_k
        folds_info.append(m_k)
    return scores, folds_info


def _canonical_splits(frame: pd.DataFrame, cv: str, n_splits: int, seed: int, gap: int):
    """Rows in :func:`canonical_order`, its inverse, labels, runs, subsets, splits and folds."""
    order = canonical_order(frame)
    back = np.empty_like(order)
    back[order] = np.arange(order.size)
    y = frame["label"].to_numpy().astype(np.int8)[order]
    raw_run = frame["run"].to_numpy().astype(np.int64)[order]
    run = pd.factorize(raw_run)[0].astype(np.int64)  # renumbered in canonical order
    subset = (
        frame["subset"].astype(str).to_numpy(dtype=object)
        if "subset" in frame
        else np.full(len(frame), "data", dtype=object)
    )
    splits = make_splits(
        y,
        run,
        cv,
        n_splits=n_splits,
        seed=seed,
        gap=gap,
        subset=subset[order].astype(str),
        t=frame["t"].to_numpy(float)[order],
    )
    fold = np.full(y.size, -1, dtype=np.int64)
    for k, (_, te) in enumerate(splits):
        fold[te] = k
    return order, back, y, run, subset, splits, fold


class _Setup(NamedTuple):
    """What every model of one :func:`cross_validate` call shares (canonical row order)."""

    X: np.ndarray
    y: np.ndarray
    splits: list
    names: list[str]
    fold: np.ndarray
    back: np.ndarray
    common: str
    where: Path
    readers: list
    cache: bool


class _ModelRun(NamedTuple):
    """One model's record in a :class:`CVResult` (scores in the caller's row order)."""

    scores: np.ndarray
    per_fold: list[dict]
    fit_seconds: float
    predict_seconds: float
    note: str
    threshold: float
    cached: bool
    entry: str


def _model_run(key, setup: _Setup, seed, exact, n_splits, jobs, progress, importance) -> _ModelRun:
    """One model of :func:`cross_validate`: its stored entry if there is one, else its folds."""
    spec = _models.MODELS[key]
    proto = _models.make_model(key, seed=seed, exact=exact)
    name = store.entry_name(setup.common, key, _models.model_params(proto))
    threshold = DETECTOR_THRESHOLD if spec.normal_only else CLASSIFIER_THRESHOLD
    note = "" if (exact or spec.exact) and not spec.normal_only else spec.note
    if exact and spec.normal_only:
        note = "trained on normal samples only"
    # Entries hold scores in the caller's row order (what the app and the shipped
    # results index), so the fold hash is of that order too.
    fold_out = setup.fold[setup.back]
    hit = store.find_entry(name, fold_out, setup.readers) if setup.cache else None
    if hit is not None:
        scores_in, info = hit
        if progress is not None:
            progress(key, n_splits, n_splits)
        return _ModelRun(
            scores_in, info["per_fold"], float(info["fit_seconds"]),
            float(info["predict_seconds"]), note, threshold, True, name,
        )  # fmt: skip
    scores, folds_info = _run_model(
        key, setup.X, setup.y, setup.splits, setup.names, seed, exact, threshold, jobs,
        progress, importance,
    )  # fmt: skip
    run = _ModelRun(
        scores[setup.back],
        folds_info,
        float(sum(f["fit_seconds"] for f in folds_info)),
        float(sum(f["predict_seconds"] for f in folds_info)),
        note,
        threshold,
        False,
        name,
    )
    if setup.cache:
        try:
            store.save_entry(
                setup.where / name,
                run.scores,
                fold_out,
                {
                    "per_fold": folds_info,
                    "fit_seconds": run.fit_seconds,
                    "predict_seconds": run.predict_seconds,
                    "model": key,
                    "params": _models.model_params(proto),
                },
            )
        except OSError:
            pass  # a read-only cache only costs the next run its time
    if progress is not None:
        progress(key, n_splits, n_splits)
    return run


def cross_validate(  # long: a 55-line numpydoc docstring (every argument); the code is 81 lines
    data: Dataset | pd.DataFrame,
    models: Iterable[str] = _catalog.PAPER_MODELS,
    feature_set: str = "paper",
    cv: str = "stratified",
    seed: int = 0,
    n_splits: int = N_SPLITS,
    include_armed: bool = True,
    progress: Callable[[str, int, int], Any] | None = None,
    cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
    exact: bool = False,
    windows: tuple[int, int] = WINDOWS,
    use_shipped: bool = True,
    n_jobs: int | None = None,
    drop_columns: Any = (),
    importance: bool = True,
) -> CVResult:
    """Cross-validate models on a dataset and collect out-of-fold scores and metrics.

    Three steps per model: the key of the set-up (:func:`cv_key`), load the
    entry from the cache or the shipped results, or run the folds
    (:func:`avpviz.store.find_entry`), then store a fresh entry
    (:func:`avpviz.store.save_entry`).

    Parameters
    ----------
    data : Dataset or pandas.DataFrame
        A :class:`~avpviz.dataset.Dataset`, or a frame with canonical columns,
        ``label`` and (optionally) ``run`` and ``subset``.
    models : iterable of str
        Registry keys (:data:`avpviz.models.MODELS`). Normal-only detectors
        train on the normal samples of each training fold.
    feature_set : {"paper", "physics", "all"}
    cv : {"stratified", "runs", "recordings", "blocked"}
    seed : int
        Seed of the folds and of every model.
    n_splits : int
    include_armed : bool
        Keep ``ArmDisarm`` in the paper columns.
    progress : callable, optional
        ``progress(model, fold, n_folds)`` before each fit, and once per model
        with ``fold == n_folds`` when it is done (cached models: only that call).
    cache : bool
        Read and write the on-disk cache.
    cache_dir : path, optional
        Default :func:`avpviz.store.default_cache_dir`.
    exact : bool
        The libraries' exact estimators instead of the fast variants.
    windows : (int, int)
        Feature windows (see :func:`avpviz.features.build_features`).
    use_shipped : bool
        Also read entries from :func:`avpviz.store.shipped_dir` (read-only).
    n_jobs : int, optional
        Folds fitted side by side (threads) for single-threaded models; default
        the number of CPUs, at most 2. With ``n_jobs > 1``, ``progress`` reports
        the number of folds done so far instead of the fold about to start.
    drop_columns : str or iterable of str
        Paper columns left out of the features
        (:func:`avpviz.features.parse_drop_columns`: names or the preset
        ``"standing-car"``); part of the cache key.
    importance : bool
        Also compute each fitted model's permutation importance on its
        held-out fold (:func:`fold_importance`), stored per fold with the
        results (``per_fold[k]["importance"]``; :func:`mean_importance` averages it).

    Returns
    -------
    CVResult
        Arrays in the row order of ``data``; the work itself ran in
        :func:`canonical_order`, so the same files loaded in another order give
        the same scores row for row.
    """
    if cv not in CV_SCHEMES:
        raise AVPDataError(f"cv scheme must be one of {', '.join(CV_SCHEMES)}, not {cv!r}", "cv")
    if feature_set not in FEATURE_SETS:
        raise AVPDataError(
            f"feature set must be one of {', '.join(FEATURE_SETS)}, not {feature_set!r}", "features"
        )
    keys = _check_models(models)
    seed, n_splits = int(seed), int(n_splits)
    jobs = min(2, os.cpu_count() or 1) if n_jobs is None else max(1, int(n_jobs))
    frame, fingerprint = _frame_of(data)
    # Features are built per run on the frame as given (they never cross runs), then
    # everything is done in the canonical order and mapped back at the end.
    drop = parse_drop_columns(drop_columns)
    feats = build_features(
        frame, feature_set, include_armed=include_armed, windows=windows, drop_columns=drop
    )
    order, back, y, run, subset, splits, fold = _canonical_splits(
        frame, cv, n_splits, seed, scheme_gap(cv, feats.window)
    )
    X = feats.X[order]
    gap = scheme_gap(cv, feats.window)
    for k, (tr, _te) in enumerate(splits):
        if tr.size == 0:  # e.g. every training row within the gap beside a test row
            why = (
                f" once the {gap} samples beside its test rows (same run) are left out"
                if gap
                else ""
            )
            raise AVPDataError(
                f"fold {k + 1} of the '{cv}' scheme has no training rows{why}: the data is "
                f"too short for it with the '{feature_set}' features (load more data, or use "
                "the paper features)",
                "cv",
            )

    common = cv_key(fingerprint, feature_set, include_armed, windows, cv, gap, seed, n_splits, drop)
    where = Path(cache_dir) if cache_dir is not None else store.default_cache_dir()
    readers = [where] + ([store.shipped_dir()] if use_shipped else [])

    setup = _Setup(X, y, splits, list(feats.names), fold, back, common, where, readers, cache)
    runs = {
        key: _model_run(key, setup, seed, exact, n_splits, jobs, progress, importance)
        for key in keys
    }

    # Laser truth where a subset has it (simulated), -1 where it is unknown (real files).
    laser = frame["laser"].fillna(-1).to_numpy() if "laser" in frame else None
    return CVResult(
        scheme=cv,
        feature_set=feature_set,
        seed=seed,
        models=keys,
        y=y[back],
        run=frame["run"].to_numpy().astype(np.int64),
        subset=subset,
        t=frame["t"].to_numpy(float),
        laser=None if laser is None else laser.astype(np.int8),
        fold=fold[back],
        scores={k: r.scores for k, r in runs.items()},
        per_fold={k: r.per_fold for k, r in runs.items()},
        summary={k: summarize(r.per_fold) for k, r in runs.items()},
        fit_seconds={k: r.fit_seconds for k, r in runs.items()},
        predict_seconds={k: r.predict_seconds for k, r in runs.items()},
        notes={k: r.note for k, r in runs.items()},
        thresholds={k: r.threshold for k, r in runs.items()},
        n_splits=n_splits,
        include_armed=bool(include_armed),
        gap=gap,
        fingerprint=fingerprint,
        cached={k: r.cached for k, r in runs.items()},
        feature_names=list(feats.names),
        exact=bool(exact),
        entries={k: r.entry for k, r in runs.items()},
        scenarios=_scenarios_of(frame),
        drop_columns=drop,
    )


# --------------------------------------------------------------------------- tables


def rule_text(result: CVResult, key: str) -> str:
    """The rule a rule model learnt, per fold, in words.

    ``"attack if ArmDisarm <= 0.5 (every fold)"``, or the folds of each rule
    when they differ (``"attack if ... (folds 0, 2); attack if ... (fold 1)"``).
    Empty for a model that is not a rule, or an entry written before rules
    were recorded.
    """
    texts = [f.get("rule") for f in result.per_fold.get(key, [])]
    if not texts or any(t is None for t in texts):
        return ""
    if len(set(texts)) == 1:
        return f"{texts[0]} (every fold)"
    by: dict[str, list[int]] = {}
    for k, t in enumerate(texts):
        by.setdefault(str(t), []).append(k)
    return "; ".join(
        f"{t} (fold{'s' if len(ks) > 1 else ''} {', '.join(map(str, ks))})" for t, ks in by.items()
    )


def table_iii(result: CVResult, metrics: Iterable[str] = METRICS, std: bool = True) -> str:
    """The paper's Table III layout: metrics as rows, models as columns, mean +/- std.

    The best model of each row is marked with ``*``. Models with an approximation
    carry a footnote mark (``a``, ``b``, ...) explained under the table, and the
    normal-only detectors are labelled with their alarm threshold.

    Parameters
    ----------
    result : CVResult
    metrics : iterable of str
        Rows, from :data:`METRICS`.
    std : bool
        Show ``± std`` over folds.

    Returns
    -------
    str
        Plain text, no trailing newline.
    """
    metrics = list(metrics)
    for m in metrics:
        if m not in METRICS:
            raise AVPDataError(f"unknown metric '{m}'; choose from {', '.join(METRICS)}", "table")
    keys = list(result.models)
    marks: dict = {}
    foot: list[str] = []
    for k in keys:
        note = result.notes.get(k, "")
        if note:
            mark = "abcdefghijklmnop"[len(foot)]
            marks[k] = mark
            foot.append(f"  {mark}) {k.upper()}: {note}")
    heads = [k.upper() + marks.get(k, "") for k in keys]
    cells: list[list[str]] = []
    for m in metrics:
        means = np.array([result.summary[k][m]["mean"] for k in keys], dtype=float)
        best = np.nanmax(means) if np.isfinite(means).any() else np.nan
        row = []
        for k, mu in zip(keys, means, strict=True):
            sd = result.summary[k][m]["std"]
            if not np.isfinite(mu):
                txt = "n/a"
            else:
                txt = f"{mu:.3f}" + (f" ± {sd:.3f}" if std and np.isfinite(sd) else "")
                txt += "*" if np.isfinite(best) and round(mu, 3) == round(best, 3) else " "
            row.append(txt)
        cells.append(row)
    label_w = max(len(_METRIC_LABELS[m]) for m in metrics)
    widths = [max(len(h), *(len(r[j]) for r in cells)) for j, h in enumerate(heads)]
    armed = "with" if result.include_armed else "without"
    title = (
        f"Table III: {result.scheme} {result.n_splits}-fold CV, '{result.feature_set}' features "
        f"({armed} ArmDisarm), seed {result.seed}, {result.n:,} samples"
        + (f", gap {result.gap} samples" if result.scheme == "blocked" else "")
        + (f", without {', '.join(result.drop_columns)}" if result.drop_columns else "")
    )
    lines = [title]
    lines.append(
        "Metrics".ljust(label_w)
        + " | "
        + " | ".join(h.rjust(w) for h, w in zip(heads, widths, strict=True))
    )
    lines.append("-" * len(lines[-1]))
    for m, row in zip(metrics, cells, strict=True):
        lines.append(
            _METRIC_LABELS[m].ljust(label_w)
            + " | "
            + " | ".join(c.rjust(w) for c, w in zip(row, widths, strict=True))
        )
    lines.append("* best in the row (mean over folds ± std).")
    det = [k.upper() for k in keys if _catalog.MODELS.get(k) and _catalog.MODELS[k].normal_only]
    if det:
        lines.append(
            f"Normal-only detectors ({', '.join(det)}) alarm at score > {DETECTOR_THRESHOLD:g} "
            "(1 % target false-alarm rate); classifiers at > 0.5."
        )
    rules = [k for k in keys if _catalog.MODELS.get(k) and _catalog.MODELS[k].rule]
    for k in rules:
        text = rule_text(result, k)
        lines.append(
            f"{k.upper()} is a rule, not a classifier ({_catalog.MODELS[k].name.lower()})"
            + (f": {text}." if text else ".")
        )
    if foot:
        lines.append("Approximations (fast defaults; exact variants selectable):")
        lines += foot
    return "\n".join(lines)
