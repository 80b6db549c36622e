"""Threshold sweep, error rates, detection margins, costs and event-level metrics.

The computation behind the app's threshold slider. The paper's detector (section III-A) is
``D = (f, M)`` with a score ``f(s, M)`` in [0, 1] and an alarm when the score *exceeds* the
threshold::

    D(s) = abnormal  if f(s, M) > T,   normal otherwise.

Throughout this module a sample is **flagged when score > T (strictly)**; label 1 (attack) is the
positive class. :func:`sweep` counts TP/FP/TN/FN once at every distinct threshold; afterwards a
lookup at any ``T`` is a binary search (``np.searchsorted``) and a few integer operations, with
no pass over the data, so a slider can call :meth:`Sweep.at` on every tick.

Conventions for undefined ratios (0/0), chosen so no ``ZeroDivision`` or ``RuntimeWarning`` is
ever raised:

- ``precision`` is ``nan`` when nothing is flagged (TP + FP = 0): undefined, not 1.0.
- ``fpr`` is ``nan`` without negatives, ``tpr``/``fnr``/``recall`` are ``nan`` without positives.
- ``f1 = 2 TP / (2 TP + FP + FN)``: equal to the harmonic mean of precision and recall where both
  are defined, 0 when nothing is flagged but attacks exist, ``nan`` only when there are no
  positives and nothing is flagged.

Event-level metrics (``k_of_n``, ``episodes``, ``event_metrics``) live in :mod:`avpviz.events`;
the names stay importable from here.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from functools import cached_property
from typing import Any

import numpy as np

from avpviz._utils import (
    as_1d,
    as_finite,
    check_len,
    div_array,
    div_scalar,
    labels_scores,
    memo_on_identity,
    positive_int,
    precision_recall_f1,
    py_scalar,
    threshold_value,
)
from avpviz.errors import AVPDataError

__all__ = [
    "PAPER_MARGINS",
    "RATE_NAMES",
    "Rates",
    "Sweep",
    "ThresholdView",
    "threshold_view",
    "fold_bands",
    "histograms",
    "margin_table",
    "operating_xy",
    "pr_points",
    "roc_points",
    "sweep",
    "threshold_for_fpr",
    "threshold_max_f1",
    "threshold_min_cost",
]

#: Detection margins [lo, hi] of the paper's Table IV.
PAPER_MARGINS: tuple[tuple[float, float], ...] = ((0.4, 0.5), (0.3, 0.5), (0.4, 0.6), (0.3, 0.6))

#: Ratio names shared by :class:`Rates`, :meth:`Sweep.at_many` and the sweep's derived arrays.
RATE_NAMES: tuple[str, ...] = (
    "fpr",
    "fnr",
    "tpr",
    "precision",
    "recall",
    "f1",
    "accuracy",
    "queue_rate",
)

_BAND_METRICS: tuple[str, ...] = ("fpr", "fnr", "precision", "recall", "f1", "queue_rate")


# --------------------------------------------------------------------------- validation


def _check_unit_interval(s: np.ndarray, name: str = "scores") -> None:
    bad = (s < 0) | (s > 1)
    if bad.any():
        raise AVPDataError(
            f"{name} must lie in [0, 1] for detection margins; {int(bad.sum())} values outside "
            f"(min {s.min():g}, max {s.max():g})"
        )


def _need_classes(n_pos: int, n_neg: int, what: str, pos: bool = True, neg: bool = True) -> None:
    if neg and n_neg == 0:
        raise AVPDataError(f"{what} needs at least one normal sample (label 0); found none")
    if pos and n_pos == 0:
        raise AVPDataError(f"{what} needs at least one attack sample (label 1); found none")


# --------------------------------------------------------------------------- ratios


def _ratios(tp, fp, tn, fn, n_pos, n_neg, div) -> dict[str, Any]:
    """The ratios of RATE_NAMES from counts; ``div`` returns nan on 0/0."""
    n = n_pos + n_neg
    # recall as TP / n_pos (the same as TP / (TP + FN)) and the precision and F1 of _utils
    recall = div(tp, n_pos)
    precision, _, f1 = precision_recall_f1(tp, fp, fn, div)
    return {
        "fpr": div(fp, n_neg),
        "fnr": div(fn, n_pos),
        "tpr": recall,
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "accuracy": div(tp + tn, n),
        "queue_rate": div(tp + fp, n),
    }


@dataclass(frozen=True)
class Rates:
    """Confusion counts and ratios at one threshold (flagged = score > threshold).

    Attributes
    ----------
    threshold : float
        Threshold T [score units]; ``-inf`` stands for "below every score" (flag all).
    tp, fp, tn, fn : int
        Attacks flagged, normals flagged, normals passed, attacks passed.
    fpr, fnr, tpr : float
        FP / n_neg, FN / n_pos, TP / n_pos (``nan`` when the class is absent).
    precision : float
        TP / (TP + FP); ``nan`` when nothing is flagged.
    recall : float
        Same as ``tpr``.
    f1 : float
        2 TP / (2 TP + FP + FN).
    accuracy : float
        (TP + TN) / n.
    queue_rate : float
        Share of all samples flagged, (TP + FP) / n: the alarm load an operator sees.
    n_pos, n_neg : int
        Attack and normal samples in the data.
    """

    threshold: float
    tp: int
    fp: int
    tn: int
    fn: int
    fpr: float
    fnr: float
    tpr: float
    precision: float
    recall: float
    f1: float
    accuracy: float
    queue_rate: float
    n_pos: int
    n_neg: int

    def as_dict(self) -> dict[str, Any]:
        """The fields as a plain dict (for readouts and JSON)."""
        return asdict(self)


_RATE_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Rates))


@dataclass(frozen=True, eq=False)
class Sweep:
    """Confusion counts at every distinct threshold, thresholds ascending.

    Entry ``i`` holds the counts for every ``T`` in ``[thresholds[i], thresholds[i+1])``
    (flagged = score > T). ``thresholds[0]`` is ``-inf`` (flag everything); the others are
    the distinct scores, so the last entry (``T >= max(score)``) flags nothing. Build it
    with :func:`sweep`.

    Attributes
    ----------
    thresholds : ndarray of float, shape (m + 1,)
        ``-inf`` then the m distinct scores, ascending.
    tp, fp, tn, fn : ndarray of int64, shape (m + 1,)
        Counts at each threshold; ``tp``, ``fp`` non-increasing, ``tn``, ``fn`` non-decreasing.
    n_pos, n_neg : int
        Attack (label 1) and normal (label 0) samples.
    """

    thresholds: np.ndarray
    tp: np.ndarray
    fp: np.ndarray
    tn: np.ndarray
    fn: np.ndarray
    n_pos: int
    n_neg: int

    def __post_init__(self) -> None:
        for name in ("thresholds", "tp", "fp", "tn", "fn"):
            arr = getattr(self, name)
            if arr.shape != self.thresholds.shape:
                raise AVPDataError(
                    f"Sweep.{name} has shape {arr.shape}, expected {self.thresholds.shape}"
                )
            arr.setflags(write=False)  # frozen means frozen: counts are shared with lookups

    @property
    def n(self) -> int:
        """Number of samples."""
        return self.n_pos + self.n_neg

    def _ratios_array(self) -> dict[str, np.ndarray]:
        return _ratios(self.tp, self.fp, self.tn, self.fn, self.n_pos, self.n_neg, div_array)

    @cached_property
    def _all_ratios(self) -> dict[str, np.ndarray]:
        out = self._ratios_array()
        for arr in out.values():
            arr.setflags(write=False)
        return out

    # Derived arrays, computed once on first access.
    @property
    def fpr(self) -> np.ndarray:
        """False-positive rate FP / n_neg at each threshold."""
        return self._all_ratios["fpr"]

    @property
    def fnr(self) -> np.ndarray:
        """False-negative rate FN / n_pos at each threshold."""
        return self._all_ratios["fnr"]

    @property
    def tpr(self) -> np.ndarray:
        """True-positive rate TP / n_pos at each threshold."""
        return self._all_ratios["tpr"]

    @property
    def recall(self) -> np.ndarray:
        """Recall, same as :attr:`tpr`."""
        return self._all_ratios["recall"]

    @property
    def precision(self) -> np.ndarray:
        """Precision TP / (TP + FP); ``nan`` where nothing is flagged."""
        return self._all_ratios["precision"]

    @property
    def f1(self) -> np.ndarray:
        """F1 = 2 TP / (2 TP + FP + FN) at each threshold."""
        return self._all_ratios["f1"]

    @property
    def accuracy(self) -> np.ndarray:
        """Accuracy (TP + TN) / n at each threshold."""
        return self._all_ratios["accuracy"]

    @property
    def queue_rate(self) -> np.ndarray:
        """Share of samples flagged (TP + FP) / n at each threshold."""
        return self._all_ratios["queue_rate"]

    def index(self, T: float) -> int:
        """Index of the entry that holds the counts for threshold ``T`` (O(log n)).

        ``i = searchsorted(thresholds, T, side="right") - 1``: the last threshold <= T, so
        ``T`` equal to a score value does not flag samples with that score.
        """
        T = threshold_value(T)
        return int(np.searchsorted(self.thresholds, T, side="right")) - 1

    def _rates_at(self, i: int, T: float) -> Rates:
        tp, fp, tn, fn = int(self.tp[i]), int(self.fp[i]), int(self.tn[i]), int(self.fn[i])
        r = _ratios(tp, fp, tn, fn, self.n_pos, self.n_neg, div_scalar)
        return Rates(T, tp, fp, tn, fn, n_pos=self.n_pos, n_neg=self.n_neg, **r)

    def at(self, T: float) -> Rates:
        """Counts and rates at threshold ``T`` (flagged = score > T), in O(log n).

        Parameters
        ----------
        T : float
            Threshold [score units]; any real number, ``±inf`` allowed, NaN rejected.

        Returns
        -------
        Rates
            With ``threshold = T`` as given.
        """
        T = threshold_value(T)
        i = int(np.searchsorted(self.thresholds, T, side="right")) - 1
        return self._rates_at(i, T)

    def at_many(self, Ts: Any) -> dict[str, np.ndarray]:
        """Vectorised :meth:`at`: one array per :class:`Rates` field, shaped like ``Ts``."""
        T = np.asarray(Ts, dtype=np.float64)
        if np.isnan(T).any():
            raise AVPDataError("Ts must not contain NaN")
        i = np.searchsorted(self.thresholds, T.ravel(), side="right") - 1
        tp, fp, tn, fn = self.tp[i], self.fp[i], self.tn[i], self.fn[i]
        out: dict[str, np.ndarray] = {
            "threshold": T.ravel().copy(),
            "tp": tp,
            "fp": fp,
            "tn": tn,
            "fn": fn,
        }
        out.update(_ratios(tp, fp, tn, fn, self.n_pos, self.n_neg, div_array))
        out["n_pos"] = np.full(i.shape, self.n_pos, dtype=np.int64)
        out["n_neg"] = np.full(i.shape, self.n_neg, dtype=np.int64)
        return {k: out[k].reshape(T.shape) for k in _RATE_FIELDS}


def sweep(labels: Any, scores: Any) -> Sweep:
    """Count TP/FP/TN/FN at every distinct threshold.

    One stable sort of the scores and a cumulative sum of the labels: with the distinct
    scores ``u`` ascending and ``last_j`` the sorted position of the last sample scoring
    ``u_j``, the samples with score ``<= u_j`` are the first ``last_j + 1``, so TP at
    ``T = u_j`` (flagged = score > T) is ``n_pos`` minus the attacks among them, and FP
    likewise. ``T = -inf`` (flag all) comes first. The counts are those of
    :func:`sklearn.metrics.confusion_matrix_at_thresholds` (which counts ``score >= t``,
    descending) shifted by one place, as a test checks; the page's kernel need not
    import scikit-learn and scipy (about 1 s of CPU and 70 MB) to show a threshold.

    Parameters
    ----------
    labels : array-like of 0/1 or bool, shape (n,)
        1 = attack (positive), 0 = normal.
    scores : array-like of float, shape (n,)
        Abnormality scores, any finite reals (probabilities, decision values).

    Returns
    -------
    Sweep
        A single class is allowed; ratios needing the missing class are ``nan``.

    Raises
    ------
    AVPDataError
        Labels not 0/1, scores not finite, lengths differ, or no samples.
    """
    y, s = labels_scores(labels, scores)
    n_pos = int(y.sum())
    n_neg = len(y) - n_pos
    order = np.argsort(s, kind="stable")
    ordered = s[order]
    new = np.ones(len(ordered), dtype=bool)
    new[1:] = ordered[1:] != ordered[:-1]
    distinct = ordered[new]
    last = np.r_[np.flatnonzero(new)[1:], len(ordered)] - 1  # last sample of each value
    pos_upto = np.cumsum(y[order].astype(np.int64))[last]  # attacks scoring <= u_j
    tp = np.concatenate([[n_pos], n_pos - pos_upto]).astype(np.int64)
    fp = np.concatenate([[n_neg], n_neg - (last + 1 - pos_upto)]).astype(np.int64)
    thresholds = np.concatenate([[-np.inf], distinct.astype(np.float64)])
    return Sweep(
        thresholds=thresholds,
        tp=tp,
        fp=fp,
        tn=n_neg - fp,
        fn=n_pos - tp,
        n_pos=n_pos,
        n_neg=n_neg,
    )


# --------------------------------------------------------------------------- chart data


def histograms(
    labels: Any, scores: Any, bins: int = 50, range: tuple[float, float] | None = (0.0, 1.0)
) -> dict[str, Any]:
    """Score histograms per class, pre-binned (charts never see raw rows).

    Parameters
    ----------
    labels, scores : array-like, shape (n,)
        As for :func:`sweep`.
    bins : int
        Number of equal-width bins (>= 1).
    range : (float, float) or None
        Bin range [score units]; ``None`` bins over the data's min..max. Bins are
        ``[e_i, e_{i+1})`` except the last, which is closed (numpy's rule).

    Returns
    -------
    dict
        ``edges`` (bins + 1,), ``normal_counts`` and ``attack_counts`` (bins,) as int64,
        ``n_normal``, ``n_attack``.

    Raises
    ------
    AVPDataError
        Bad labels/scores, or scores outside ``range`` (they would be silently dropped).
    """
    y, s = labels_scores(labels, scores)
    bins = positive_int(bins, "bins")
    if range is not None:
        lo, hi = (float(v) for v in range)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise AVPDataError(f"range must be two finite numbers lo < hi; got {range!r}")
        outside = (s < lo) | (s > hi)
        if outside.any():
            raise AVPDataError(
                f"{int(outside.sum())} scores lie outside range ({lo:g}, {hi:g}) "
                f"(min {s.min():g}, max {s.max():g}); pass range=None to bin over the data"
            )
        rng = (lo, hi)
    else:
        rng = (float(s.min()), float(s.max()))
        if rng[0] == rng[1]:  # numpy widens a zero-width range by 0.5 each side
            rng = (rng[0] - 0.5, rng[1] + 0.5)
    edges = np.histogram_bin_edges(s, bins=bins, range=rng)
    normal, _ = np.histogram(s[y == 0], bins=edges)
    attack, _ = np.histogram(s[y == 1], bins=edges)
    return {
        "edges": edges,
        "normal_counts": normal.astype(np.int64),
        "attack_counts": attack.astype(np.int64),
        "n_normal": int((y == 0).sum()),
        "n_attack": int((y == 1).sum()),
    }


def _downsample(x: np.ndarray, y: np.ndarray, max_points: int) -> np.ndarray:
    """Indices of at most ``max_points`` points evenly spaced in arc length, endpoints kept."""
    m = len(x)
    if m <= max_points:
        return np.arange(m)
    seg = np.hypot(np.diff(x), np.diff(y))
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] == 0:
        return np.array([0, m - 1])
    targets = np.linspace(0.0, arc[-1], max_points)
    idx = np.searchsorted(arc, targets, side="left")
    idx = np.clip(idx, 0, m - 1)
    idx[0], idx[-1] = 0, m - 1
    return np.unique(idx)


def _max_points(max_points: Any) -> int:
    return positive_int(max_points, "max_points", minimum=2)


def roc_points(sweep: Sweep, max_points: int = 500) -> dict[str, np.ndarray]:
    """ROC curve points (fpr, tpr, threshold), from flag-none (0, 0) to flag-all (1, 1).

    Collinear runs (only FP or only TP changing) are reduced to their ends first, then the
    curve is downsampled evenly in arc length to at most ``max_points`` (endpoints kept), so
    a chart stays far below Altair's 5,000-row limit.
    """
    _need_classes(sweep.n_pos, sweep.n_neg, "roc_points")
    max_points = _max_points(max_points)
    order = np.arange(len(sweep.thresholds))[::-1]  # threshold descending
    fp, tp = sweep.fp[order], sweep.tp[order]
    keep = np.ones(len(order), dtype=bool)
    if len(order) > 2:  # drop points strictly inside a straight segment
        keep[1:-1] = (np.diff(fp, 2) != 0) | (np.diff(tp, 2) != 0)
    order = order[keep]
    x, y = sweep.fpr[order], sweep.tpr[order]
    idx = _downsample(x, y, max_points)
    return {"fpr": x[idx], "tpr": y[idx], "threshold": sweep.thresholds[order][idx]}


def pr_points(sweep: Sweep, max_points: int = 500) -> dict[str, np.ndarray]:
    """Precision-recall points (recall, precision, threshold), recall ascending.

    The flag-none threshold has undefined precision (0/0) and is left out; no synthetic
    (recall 0, precision 1) point is added. Downsampled like :func:`roc_points`.
    """
    _need_classes(sweep.n_pos, sweep.n_neg, "pr_points", neg=False)
    max_points = _max_points(max_points)
    order = np.arange(len(sweep.thresholds))[::-1]
    order = order[~np.isnan(sweep.precision[order])]
    x, y = sweep.recall[order], sweep.precision[order]
    idx = _downsample(x, y, max_points)
    return {"recall": x[idx], "precision": y[idx], "threshold": sweep.thresholds[order][idx]}


# --------------------------------------------------------------------------- folds, margins


def _fold_ids(folds: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    f = as_1d(folds, "folds")
    check_len(n, folds=f)
    try:
        uniq, inv = np.unique(f, return_inverse=True)
    except TypeError:
        raise AVPDataError("folds must be sortable ids (all numbers or all strings)") from None
    return uniq, inv


def fold_bands(
    labels: Any,
    scores: Any,
    folds: Any,
    grid: Any = None,
    quantiles: Sequence[float] = (0.1, 0.5, 0.9),
) -> dict[str, Any]:
    """Across-fold spread of the rates at each threshold of a grid.

    One :func:`sweep` per fold; at each ``T`` of ``grid`` the requested quantiles over folds
    (default the median and the 10-90 % band, linear interpolation, NaN folds ignored) of
    fpr, fnr, precision, recall, f1 and queue_rate.

    Parameters
    ----------
    labels, scores : array-like, shape (n,)
        As for :func:`sweep` (typically out-of-fold scores).
    folds : array-like, shape (n,)
        Fold id of each sample.
    grid : array-like of float, optional
        Thresholds; default ``np.linspace(0, 1, 101)``.
    quantiles : sequence of float
        Non-decreasing, in [0, 1].

    Returns
    -------
    dict
        ``threshold`` (g,), ``quantiles`` (q,), ``folds`` (list of ids), for each metric an
        array (q, g) (row j = quantile j), and ``per_fold`` {metric: (n_folds, g)}.
    """
    y, s = labels_scores(labels, scores)
    uniq, inv = _fold_ids(folds, len(y))
    grid = np.linspace(0.0, 1.0, 101) if grid is None else as_finite(grid, "grid")
    q = np.asarray(quantiles, dtype=np.float64)
    if q.ndim != 1 or len(q) == 0 or np.isnan(q).any() or (q < 0).any() or (q > 1).any():
        raise AVPDataError(
            f"quantiles must be a non-empty sequence of values in [0, 1]; got {quantiles!r}"
        )
    if (np.diff(q) < 0).any():
        raise AVPDataError(f"quantiles must be non-decreasing; got {quantiles!r}")
    per_fold = {m: np.empty((len(uniq), len(grid))) for m in _BAND_METRICS}
    for j in np.arange(len(uniq)):
        rows = inv == j
        got = sweep(y[rows], s[rows]).at_many(grid)
        for m in _BAND_METRICS:
            per_fold[m][j] = got[m]
    out: dict[str, Any] = {"threshold": grid, "quantiles": q, "folds": [py_scalar(v) for v in uniq]}
    with warnings.catch_warnings():
        # An all-NaN column (e.g. precision where no fold flags anything) stays NaN, quietly.
        warnings.simplefilter("ignore", RuntimeWarning)
        for m in _BAND_METRICS:
            values = per_fold[m]
            # same numbers; nanquantile goes column by column in Python (0.1 s at start-up)
            quantile = np.nanquantile if np.isnan(values).any() else np.quantile
            out[m] = quantile(values, q, axis=0)
    out["per_fold"] = per_fold
    return out


def _check_margins(margins: Any) -> list[tuple[float, float]]:
    try:
        pairs = [(float(lo), float(hi)) for lo, hi in margins]
    except (TypeError, ValueError):
        raise AVPDataError(
            f"margins must be a sequence of (lo, hi) pairs; got {margins!r}"
        ) from None
    if not pairs:
        raise AVPDataError("margins is empty; give at least one (lo, hi) pair")
    for lo, hi in pairs:
        if not (0 <= lo <= hi <= 1):  # also False for NaN
            raise AVPDataError(f"margin ({lo:g}, {hi:g}) must satisfy 0 <= lo <= hi <= 1")
    return pairs


def _margin_rows(y: np.ndarray, s: np.ndarray, pairs, fold: Any) -> list[dict[str, Any]]:
    s0 = np.sort(s[y == 0])
    s1 = np.sort(s[y == 1])
    rows = []
    for lo, hi in pairs:
        fp = len(s0) - int(np.searchsorted(s0, lo, side="right"))  # normal score > lo
        fn = int(np.searchsorted(s1, hi, side="left"))  # attack score < hi
        rows.append(
            {
                "fold": fold,
                "margin": f"{lo:g} - {hi:g}",
                "lo": lo,
                "hi": hi,
                "normal_misclassified": fp,
                "attack_misclassified": fn,
                "n_normal": len(s0),
                "n_attack": len(s1),
                "fp_rate": div_scalar(fp, len(s0)),
                "fn_rate": div_scalar(fn, len(s1)),
            }
        )
    return rows


def margin_table(
    labels: Any, scores: Any, margins: Any = PAPER_MARGINS, folds: Any = None
) -> list[dict[str, Any]]:
    """The paper's Table IV: errors for detection margins [lo, hi].

    Paper semantics (decoded from its Table IV counts): the band is "unsure" and counts
    against both classes::

        normal_misclassified = #{normal : score > lo}      fp_rate = that / n_normal
        attack_misclassified = #{attack : score < hi}      fn_rate = that / n_attack

    These are the worst cases over every threshold ``T`` in ``[lo, hi)``: FP(T) is largest at
    ``T = lo`` and FN(T) = #{attack : score <= T} tends to the count above as ``T`` rises to
    ``hi``. At ``T = hi`` itself the sweep also misses attacks scoring exactly ``hi`` (common
    with random-forest votes such as 0.5), so ``sweep.at(hi).fn`` can exceed this count.

    Parameters
    ----------
    labels, scores : array-like, shape (n,)
        Scores must lie in [0, 1].
    margins : sequence of (lo, hi)
        Default :data:`PAPER_MARGINS`; each with ``0 <= lo <= hi <= 1``.
    folds : array-like, shape (n,), optional
        Fold ids: then one row per (fold, margin), in sorted fold order, then the pooled rows.

    Returns
    -------
    list of dict
        Keys ``fold`` (the fold id, or ``"all"`` for all samples pooled; present also when
        ``folds`` is None), ``margin`` (label "0.4 - 0.5"), ``lo``, ``hi``,
        ``normal_misclassified``, ``attack_misclassified``, ``n_normal``, ``n_attack``,
        ``fp_rate``, ``fn_rate``. A fold lacking a class has ``nan`` for that rate.

    Raises
    ------
    AVPDataError
        Bad labels/scores, scores outside [0, 1], a bad margin, or either class absent from
        the data as a whole.
    """
    y, s = labels_scores(labels, scores)
    _check_unit_interval(s)
    pairs = _check_margins(margins)
    _need_classes(int(y.sum()), int((y == 0).sum()), "margin_table")
    rows: list[dict[str, Any]] = []
    if folds is not None:
        uniq, inv = _fold_ids(folds, len(y))
        for j, fold in enumerate(uniq):
            mask = inv == j
            rows += _margin_rows(y[mask], s[mask], pairs, py_scalar(fold))
    rows += _margin_rows(y, s, pairs, "all")
    return rows


# --------------------------------------------------------------------------- choosing T


def threshold_min_cost(sweep: Sweep, cost_ratio: float) -> Rates:
    """Threshold minimising ``cost_ratio * FP + FN`` (the What-If Tool's cost ratio).

    Parameters
    ----------
    sweep : Sweep
    cost_ratio : float
        Cost of one false alarm relative to one missed attack sample (>= 0, finite).

    Returns
    -------
    Rates
        At the optimum's lowest threshold, ``sweep.thresholds[i]`` (``-inf`` = flag all).
        Ties (equal cost within 1e-12 relative) go to the lowest threshold, i.e. the fewest
        missed attacks among equally cheap choices.
    """
    c = threshold_value(cost_ratio, "cost_ratio")
    if not (math.isfinite(c) and c >= 0):
        raise AVPDataError(f"cost_ratio must be finite and >= 0; got {cost_ratio!r}")
    cost = c * sweep.fp.astype(np.float64) + sweep.fn
    best = cost.min()
    i = int(np.flatnonzero(cost <= best + 1e-12 * max(1.0, abs(best)))[0])
    return sweep._rates_at(i, float(sweep.thresholds[i]))


def threshold_for_fpr(sweep: Sweep, target_fpr: float) -> Rates:
    """Smallest threshold whose false-positive rate is at most ``target_fpr``.

    FPR is non-increasing in T, so this is the most sensitive detector that meets the
    false-alarm budget. Always exists (flag-none has FPR 0).

    Raises
    ------
    AVPDataError
        ``target_fpr`` outside [0, 1], or no normal samples.
    """
    target = threshold_value(target_fpr, "target_fpr")
    if not 0 <= target <= 1:
        raise AVPDataError(f"target_fpr must lie in [0, 1]; got {target_fpr!r}")
    _need_classes(sweep.n_pos, sweep.n_neg, "threshold_for_fpr", pos=False)
    # Integer comparison avoids rounding of fp / n_neg at the boundary.
    ok = sweep.fp <= math.floor(target * sweep.n_neg + 1e-9)
    i = int(np.flatnonzero(ok)[0])
    return sweep._rates_at(i, float(sweep.thresholds[i]))


def threshold_max_f1(sweep: Sweep) -> Rates:
    """Threshold maximising F1; ties go to the lowest threshold (most attacks caught).

    Raises
    ------
    AVPDataError
        No attack samples (F1 is then 0 or undefined everywhere).
    """
    _need_classes(sweep.n_pos, sweep.n_neg, "threshold_max_f1", neg=False)
    i = int(np.argmax(sweep.f1))  # first maximum; f1 has no NaN when n_pos > 0
    return sweep._rates_at(i, float(sweep.thresholds[i]))


# --------------------------------------------------------------------------- events

#: Names that live in :mod:`avpviz.events` and stay importable from here.
_EVENT_NAMES = ("episodes", "event_metrics", "k_of_n")


def __getattr__(name: str) -> Any:
    if name in _EVENT_NAMES:  # imported on use: avpviz.events needs this module's helpers
        from avpviz import events

        return getattr(events, name)
    raise AttributeError(f"module 'avpviz.threshold' has no attribute {name!r}")


# --------------------------------------------------------------------------- one model's view


def operating_xy(r: Rates) -> dict[str, tuple[float, float]]:
    """ROC and PR coordinates of an operating point; -1 marks undefined precision."""
    prec = r.precision if r.precision == r.precision else -1.0
    return {"roc": (float(r.fpr), float(r.tpr)), "pr": (float(r.recall), float(prec))}


class ThresholdView:
    """Everything the panel shows for one model, computed once (the fit step).

    Moving the threshold only indexes :attr:`sweep` and sets chart params.
    """

    def __init__(self, result, key: str, bins: int = 50):
        scores = result.scores[key]
        mask = np.isfinite(scores)
        self.key = key
        if mask.all():  # every row scored: the result's own arrays, not copies of them
            self.y, self.scores, self.folds = result.y, scores, result.fold
        else:
            self.y, self.scores, self.folds = result.y[mask], scores[mask], result.fold[mask]
        self.sweep = sweep(self.y, self.scores)
        self.hist = histograms(self.y, self.scores, bins=bins, range=(0.0, 1.0))
        self.roc = roc_points(self.sweep)
        self.pr = pr_points(self.sweep)
        self.bands = fold_bands(self.y, self.scores, self.folds)

    def margin_rows(self, lo: float, hi: float) -> list[dict]:
        margins = list(PAPER_MARGINS)
        if (lo, hi) not in margins:
            margins.insert(0, (lo, hi))
        return margin_table(self.y, self.scores, margins=margins)


@memo_on_identity(maxsize=4)
def threshold_view(result, key: str, bins: int = 50) -> ThresholdView:
    """The :class:`ThresholdView` of model ``key`` in ``result``, built once per result.

    The panel, Export and the lesson page show the same model's view; the server's fork
    parent builds the default page's, which its kernels then share. A view holds a few
    MB (the sweep over every score), so only the last four are kept.
    """
    return ThresholdView(result, key, bins=bins)
