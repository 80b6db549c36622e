"""Event-level metrics: alarms over time, laser episodes, detection delays, false alarms.

They look at the time series as an operator does: how long after the laser goes on does
the first alarm come, and how many alarms start per minute of normal driving
(:func:`k_of_n`, :func:`episodes`, :func:`event_metrics`). Moved out of
:mod:`avpviz.threshold`, which still exposes the same names.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from avpviz._utils import (
    as_1d,
    as_binary,
    as_finite,
    check_len,
    div_scalar,
    labels_scores,
    positive_int,
    run_starts,
    threshold_value,
)
from avpviz.errors import AVPDataError

__all__ = ["episodes", "event_metrics", "k_of_n"]


# --------------------------------------------------------------------------- events


def _run_starts(run: Any, n: int) -> np.ndarray:
    """For each sample, the index of the first sample of its run (contiguous equal ids)."""
    start = np.zeros(n, dtype=np.int64)
    if run is None or n == 0:
        return start
    r = as_1d(run, "run")
    if len(r) != n:
        raise AVPDataError(f"run has {len(r)} values but the data has {n}; lengths must match")
    return run_starts(r).astype(np.int64, copy=False)


def k_of_n(alarms: Any, k: int, n: int, run: Any = None) -> np.ndarray:
    """Causal k-of-n alarm filter.

    ``out[i]`` is True when at least ``k`` of the samples ``i-n+1 .. i`` are alarms, counting
    only samples of the same run as ``i`` (the window is cut at the run's start, so the first
    samples of a run can fire once ``k`` alarms are seen). Uses no future sample.

    Parameters
    ----------
    alarms : array-like of bool or 0/1, shape (m,)
        Raw per-sample alarms (e.g. ``scores > T``).
    k, n : int
        ``1 <= k <= n``. ``k = n = 1`` returns the alarms unchanged.
    run : array-like, shape (m,), optional
        Run id per sample; a run boundary is wherever the id changes.

    Returns
    -------
    ndarray of bool, shape (m,)
    """
    a = as_binary(alarms, "alarms").astype(bool)
    k = positive_int(k, "k")
    n = positive_int(n, "n")
    if k > n:
        raise AVPDataError(f"k must be <= n; got k={k}, n={n}")
    start = _run_starts(run, len(a))
    csum = np.concatenate([[0], np.cumsum(a, dtype=np.int64)])
    i = np.arange(len(a))
    lo = np.maximum(i - n + 1, start)
    return (csum[i + 1] - csum[lo]) >= k


def _check_time(t: np.ndarray, start: np.ndarray) -> None:
    if len(t) < 2:
        return
    same_run = start[1:] == start[:-1]
    back = (np.diff(t) < 0) & same_run
    if back.any():
        i = int(np.flatnonzero(back)[0]) + 1
        raise AVPDataError(
            f"t must not decrease within a run; t[{i}] = {t[i]:g} s < t[{i - 1}] = {t[i - 1]:g} s"
        )


def episodes(laser: Any, t: Any, run: Any = None) -> list[tuple[int, int]]:
    """Contiguous laser-on intervals, split at run boundaries.

    Parameters
    ----------
    laser : array-like of 0/1, shape (m,)
        Per-row laser ground truth.
    t : array-like of float, shape (m,)
        Time [s]; must not decrease within a run.
    run : array-like, shape (m,), optional
        Run id per sample; an episode never spans two runs.

    Returns
    -------
    list of (start_idx, end_idx)
        Row indices, **both inclusive**: ``t[start]`` is the laser onset, ``t[end]`` the last
        laser-on sample. Slice with ``[start : end + 1]``.
    """
    on = as_binary(laser, "laser").astype(bool)
    tt = as_finite(t, "t")
    if len(tt) != len(on):
        raise AVPDataError(f"t has {len(tt)} values but laser has {len(on)}; lengths must match")
    start = _run_starts(run, len(on))
    _check_time(tt, start)
    return _episodes(on, start)


def _episodes(on: np.ndarray, start: np.ndarray) -> list[tuple[int, int]]:
    m = len(on)
    if m == 0:
        return []
    i = np.arange(m)
    first_of_run = start == i
    last_of_run = np.ones(m, dtype=bool)
    last_of_run[:-1] = start[1:] != start[:-1]
    prev_on = np.concatenate([[False], on[:-1]]) & ~first_of_run
    next_on = np.concatenate([on[1:], [False]]) & ~last_of_run
    begins = np.flatnonzero(on & ~prev_on)
    ends = np.flatnonzero(on & ~next_on)
    return [(int(b), int(e)) for b, e in zip(begins, ends, strict=True)]


def event_metrics(  # long: a 43-line numpydoc docstring (the episode rules); the code is 88 lines
    t: Any,
    labels: Any,
    scores: Any,
    T: float,
    laser: Any = None,
    run: Any = None,
    k: int = 1,
    n: int = 1,
) -> dict[str, Any]:
    """Event-level detection metrics for threshold ``T`` and a k-of-n alarm filter.

    Alarms: ``a = k_of_n(scores > T, k, n, run)``.

    Per attack episode (a laser-on interval of :func:`episodes`, needs ``laser``): the
    episode is *detected* when an alarm occurs at a row inside the episode
    (``start <= i <= end``); the detection delay is ``t[i_first] - t[start]`` [s]. Alarms
    after the laser goes off do not count (they are late, not detections); an alarm already
    on at the onset counts with delay 0.

    False alarms: an alarm *onset* is a row with ``a[i]`` True and ``a[i-1]`` False (or ``i``
    first of its run). Onsets on *normal rows* (``label == 0`` and, when given, ``laser ==
    0``) are counted and divided by the normal driving time, where each normal row contributes
    the time to the next sample of the same run, ``sum(t[i+1] - t[i])`` [s] (gaps between
    runs and each run's last row contribute nothing), expressed in minutes.

    Parameters
    ----------
    t : array-like of float, shape (m,)
        Time [s], non-decreasing within a run.
    labels, scores : array-like, shape (m,)
        As for :func:`sweep`.
    T : float
        Threshold; flagged = score > T.
    laser : array-like of 0/1, optional
        Laser ground truth. Without it episode metrics are not computed (``episodes`` is
        None, rates and delays ``nan``) and normal rows are the label-0 rows.
    run : array-like, optional
        Run id per sample (pass the loader's ``run`` so gaps are excluded).
    k, n : int
        Alarm filter, see :func:`k_of_n`.

    Returns
    -------
    dict
        ``threshold``, ``k``, ``n``, ``episodes`` (count or None), ``detected``, ``missed``,
        ``detection_rate``, ``delay_median_s``, ``delay_mean_s``, ``delay_max_s`` (over
        detected episodes; ``nan`` if none), ``per_episode`` (list of dicts: ``start_idx``,
        ``end_idx``, ``t_on``, ``t_off``, ``detected``, ``first_alarm_idx``, ``delay_s``),
        ``normal_rows``, ``normal_duration_min``, ``false_alarm_onsets``,
        ``false_alarms_per_min`` (``nan`` without normal driving time), ``alarm_share_normal``
        (share of normal rows in alarm).
    """
    y, s = labels_scores(labels, scores)
    tt = as_finite(t, "t")
    check_len(len(y), t=tt)
    T = threshold_value(T)
    start = _run_starts(run, len(y))
    _check_time(tt, start)
    on = None
    if laser is not None:
        on = as_binary(laser, "laser").astype(bool)
        check_len(len(y), laser=on)
    a = k_of_n(s > T, k, n, run)

    m = len(y)
    i = np.arange(m)
    first_of_run = start == i
    prev = np.concatenate([[False], a[:-1]])
    onset = a & (~prev | first_of_run)

    normal = y == 0
    if on is not None:
        normal &= ~on
    dt_next = np.zeros(m)
    same_next = start[1:] == start[:-1]
    dt_next[:-1] = np.where(same_next, np.diff(tt), 0.0)
    normal_min = float(dt_next[normal].sum()) / 60.0
    fa = int((onset & normal).sum())

    out: dict[str, Any] = {"threshold": T, "k": int(k), "n": int(n)}
    per: list[dict[str, Any]] = []
    if on is not None:
        eps = _episodes(on, start)
        alarm_idx = np.flatnonzero(a)
        for b, e in eps:
            j = int(np.searchsorted(alarm_idx, b))
            hit = j < len(alarm_idx) and alarm_idx[j] <= e
            first = int(alarm_idx[j]) if hit else None
            per.append(
                {
                    "start_idx": b,
                    "end_idx": e,
                    "t_on": float(tt[b]),
                    "t_off": float(tt[e]),
                    "detected": bool(hit),
                    "first_alarm_idx": first,
                    "delay_s": float(tt[first] - tt[b]) if hit else math.nan,
                }
            )
        delays = np.array([p["delay_s"] for p in per if p["detected"]])
        n_det = len(delays)
        out.update(
            episodes=len(per),
            detected=n_det,
            missed=len(per) - n_det,
            detection_rate=div_scalar(n_det, len(per)),
            delay_median_s=float(np.median(delays)) if n_det else math.nan,
            delay_mean_s=float(delays.mean()) if n_det else math.nan,
            delay_max_s=float(delays.max()) if n_det else math.nan,
        )
    else:
        out.update(
            episodes=None,
            detected=None,
            missed=None,
            detection_rate=math.nan,
            delay_median_s=math.nan,
            delay_mean_s=math.nan,
            delay_max_s=math.nan,
        )
    n_normal = int(normal.sum())
    out.update(
        per_episode=per,
        normal_rows=n_normal,
        normal_duration_min=normal_min,
        false_alarm_onsets=fa,
        false_alarms_per_min=div_scalar(fa, normal_min),
        alarm_share_normal=div_scalar(int((a & normal).sum()), n_normal),
    )
    return out
