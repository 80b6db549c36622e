"""How much a simulated AVP log looks like a real one, measured.

:func:`compare` computes the same statistics on a simulated and a real log and
checks each difference against a stated tolerance. Marginal quantiles alone
cannot tell a log from the same log reversed in time or with its distance
readings shuffled, so the suite also measures structure:

- the **clock**: median step and the mix of 1.0 / 1.6 / 1.7 / 2.0 ms steps;
- **runs**: how many per 10,000 rows, their durations and the gaps between them;
- **held signals**: update periods, the share of rows that repeat the previous
  row exactly and the share that are exactly 0, per column;
- **distance dropouts**: 0 and empty shares, median durations of 0/empty and
  of valid stretches, and the autocorrelation of "valid reading" at 0.5 s;
- **autocorrelation** of speed, throttle and steering at 0.1 s and 1 s;
- **cross-signal behaviour**: the speed change and the mean throttle in the
  0.5 s after a dropout of a moving car, and "speed command 0 iff distance 0";
- **marginals**: quantiles of speed, throttle, steering and valid distance;
- a **classifier two-sample test** (:func:`two_sample_auc`): a random forest
  on the paper's Table I columns, with folds that are contiguous fifths of
  each log, tries to tell simulated rows from real ones; its out-of-fold ROC
  AUC (0.5: indistinguishable) must be at most that of the same test on the
  real log's first half against its second half (:func:`halves_auc`): a
  simulated log may be no easier to tell from the real one than the real
  one is from itself over time.

Each tolerance has its reason next to it in :data:`METRICS`. They were set
from what the quantity can vary by on the same testbed (the first half of a
real file against its second half, see ``tests/test_realism.py``) and from
the quantity's resolution, not from one simulated seed.

A real file is a handful of runs, so how closely any log can match it is
limited by how much those runs differ. :func:`run_spread` measures that
limit: it resamples the real log's own runs (a run-level bootstrap,
:func:`resample_runs`) and reports, per metric, how far files made only of
real runs move from the real one. ``compare(..., spread=True)`` adds it to
each row, so a miss can be read as a model defect (outside the real runs'
spread) or as no larger than the real runs' own variation.

:func:`verdict` judges a simulated log realistic when every metric is within
its tolerance or, where the spread was measured, within the tolerance or the
real runs' spread, and its two-sample AUC is at most the real halves': a
simulator is asked to be no further from the real file than the real file's
own runs and halves are from it, since a fixed tolerance can be stricter than
the real car is with itself (files made of the real moving file's own runs
pass every tolerance on 27 of 200 resamples, ``data/DATA.md``). A real log of
one continuous run has no runs to resample: its metrics are judged on the
fixed tolerances, and the verdict says so.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from avpviz.errors import AVPDataError

__all__ = [
    "CONTINUOUS_NOTE",
    "METRICS",
    "REAL_FILE_OF",
    "Metric",
    "compare",
    "compare_files",
    "format_comparison",
    "halves",
    "halves_auc",
    "measure",
    "n_runs",
    "passed",
    "published",
    "realism_pairs",
    "resample_runs",
    "run_bootstrap",
    "run_spread",
    "two_sample_auc",
    "verdict",
    "verdict_lines",
    "verdict_sentence",
]

_NEEDED = ("t", "v_x", "d_obs", "delta", "v_cmd", "throttle")

#: Rows per 0.1 s and per 1 s at the logs' ~600 Hz (median step 1.7 ms).
_LAG_01S, _LAG_1S, _LAG_05S = 60, 600, 300

_STEPS_MS = (1.0, 1.6, 1.7, 2.0)


class _Log:
    """Arrays of one log, computed once and shared by every metric."""

    def __init__(self, frame: pd.DataFrame) -> None:
        self.frame = frame
        self.t = frame["t"].to_numpy(float)
        if "run" in frame:
            self.run = frame["run"].to_numpy()
        else:
            from avpviz.dataset import segment_runs

            self.run = segment_runs(self.t)
        self.same = np.diff(self.run) == 0  # step k -> k+1 inside one run
        self.steps = np.diff(self.t)[self.same]
        self.d = frame["d_obs"].to_numpy(float)
        self.no_d = ~(self.d > 0)  # 0 or empty
        self.v = frame["v_x"].to_numpy(float)
        self._cols: dict[str, np.ndarray] = {}
        self._orders: dict[str, np.ndarray] = {}
        self._parts: dict[str, Any] = {}

    def col(self, name: str) -> np.ndarray:
        """The column as floats (read once; the metrics do not write to it)."""
        if name not in self._cols:
            self._cols[name] = self.frame[name].to_numpy(float)
        return self._cols[name]

    def order(self, name: str) -> np.ndarray:
        """``np.argsort`` of :meth:`col` (sorted once for the autocorrelations at every lag)."""
        if name not in self._orders:
            self._orders[name] = np.argsort(self.col(name))
        return self._orders[name]

    def finite(self, name: str) -> np.ndarray:
        """The finite values of :meth:`col`, sorted once for all its quantiles
        (``"valid d_obs"``: the distances above 0)."""
        key = "finite " + name
        if key not in self._cols:
            x = self.d[self.d > 0] if name == "valid d_obs" else self.col(name)
            self._cols[key] = np.sort(x[np.isfinite(x)])
        return self._cols[key]

    @property
    def runs(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Each run's rows (a mask) and times, in the order of its label."""
        if "runs" not in self._parts:
            self._parts["runs"] = [
                (sel, self.t[sel]) for sel in (self.run == k for k in self.labels)
            ]
        return self._parts["runs"]

    @property
    def labels(self) -> np.ndarray:
        """The run labels, sorted (``np.unique``)."""
        if "labels" not in self._parts:
            self._parts["labels"] = np.unique(self.run)
        return self._parts["labels"]


def _q(x: np.ndarray, q: float) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.quantile(x, q)) if x.size else float("nan")


def _qc(g: _Log, name: str, q: float) -> float:
    """:func:`_q` of a column, from its values sorted once (the same quantile: the order
    statistics it interpolates do not depend on the order of the input)."""
    x = g.finite(name)
    return float(np.quantile(x, q)) if x.size else float("nan")


def _median(x: np.ndarray | list[float]) -> float:
    return float(np.median(x)) if len(x) else float("nan")


def _step_share(g: _Log, ms: float) -> float:
    return float(np.mean(np.abs(1e3 * g.steps - ms) < 0.05)) if g.steps.size else float("nan")


def _update_period(g: _Log, column: str) -> float:
    """Median time between changes of a held signal [s], within runs."""
    x = g.col(column)
    x = np.where(np.isnan(x), -1e9, x)  # an empty reading counts as a value
    change = np.flatnonzero((np.diff(x) != 0) & g.same) + 1
    if change.size < 2:
        return float("nan")
    periods = np.diff(g.t[change])[np.diff(g.run[change]) == 0]
    return _median(periods)


def _repeat_share(g: _Log, column: str) -> float:
    """Share of in-run rows that repeat the previous row exactly (NaN = NaN)."""
    x = g.col(column)
    eq = (x[1:] == x[:-1]) | (np.isnan(x[1:]) & np.isnan(x[:-1]))
    return float(np.mean(eq[g.same])) if g.same.any() else float("nan")


def _zero_share(g: _Log, column: str) -> float:
    return float(np.mean(g.col(column) == 0))


def _stretches(g: _Log, mask: np.ndarray) -> np.ndarray:
    """Durations [s] of the in-run stretches where ``mask`` holds."""
    out = []
    for sel, t in g.runs:
        m = mask[sel]
        if not m.any():
            continue
        edge = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(edge == 1), np.flatnonzero(edge == -1) - 1
        out.append(t[ends] - t[starts] + (np.median(np.diff(t)) if t.size > 1 else 0.0))
    return np.concatenate(out) if out else np.empty(0)


def _acf(x: np.ndarray, run: np.ndarray, lag: int, order: np.ndarray | None = None) -> float:
    """Rank autocorrelation at ``lag`` rows over pairs inside one run; NaN for a constant signal.

    Ranks, so that a few spikes (the servo's -0.5 rad at start-up) do not
    decide it. ``order``: ``np.argsort(x)``, if already computed.
    """
    if x.size <= lag:
        return float("nan")
    ok = (run[:-lag] == run[lag:]) & np.isfinite(x[:-lag]) & np.isfinite(x[lag:])
    if ok.any():
        rank = _pair_ranks(x, ok, lag, np.argsort(x) if order is None else order)
        a, b = rank[:-lag][ok], rank[lag:][ok]
    else:
        a = b = x[:0]
    if a.size < 10 or np.std(a) < 1e-9 or np.std(b) < 1e-9:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def _pair_ranks(x: np.ndarray, ok: np.ndarray, lag: int, order: np.ndarray) -> np.ndarray:
    """Each row's rank among the pairs' values ``x[:-lag][ok]`` and ``x[lag:][ok]`` together.

    The ranks of pandas' ``Series.rank()`` of the two concatenated (ties get
    their mean rank, the same floats: a half-integer is exact), from one sort
    of ``x`` instead of a sort of twice as many values: a row counts once for
    each side of a pair it is on. Rows on no pair get a rank that is not read.
    """
    weight = np.zeros(x.size)
    weight[:-lag] += ok
    weight[lag:] += ok
    xs = x[order]
    group = np.cumsum(np.concatenate([[True], xs[1:] != xs[:-1]])) - 1  # ties: one group
    count = np.bincount(group, weights=weight[order])
    before = np.cumsum(count) - count  # pair values below the group
    rank = np.empty(x.size)
    rank[order] = (before + (count + 1) / 2)[group]
    return rank


def _dropout_onsets(g: _Log) -> np.ndarray:
    """Rows where a valid reading turns 0/empty while the car moves (> 0.3 m/s)."""
    k = np.flatnonzero(g.no_d[1:] & ~g.no_d[:-1] & g.same) + 1
    return k[g.v[k] > 0.3]


def _after_dropout(g: _Log, values: np.ndarray, change: bool) -> float:
    """Mean over moving-car dropouts of ``values`` 0.5 s later (minus at onset if ``change``)."""
    k = _dropout_onsets(g)
    k = k[k + _LAG_05S < g.t.size]
    k = k[g.run[k + _LAG_05S] == g.run[k]]
    if k.size < 3:
        return float("nan")
    if change:
        return float(np.mean(values[k + _LAG_05S] - values[k]))
    return float(np.mean([values[i : i + _LAG_05S].mean() for i in k]))


def _leads(g: _Log, x: np.ndarray, lag: int) -> float:
    """Correlation of ``x[k]`` with the speed change from row ``k`` to ``k + lag`` (in one run)."""
    if g.t.size <= lag:
        return float("nan")
    ok = g.run[lag:] == g.run[:-lag]
    dv = (g.v[lag:] - g.v[:-lag])[ok]
    a = x[:-lag][ok]
    if dv.size < 10 or np.std(dv) < 1e-9 or np.std(a) < 1e-9:
        return float("nan")
    return float(np.corrcoef(a, dv)[0, 1])


def _gate_share(g: _Log) -> float:
    """Share of armed rows where ``SystemCmdSpeed`` is 0 exactly when the distance is 0 or empty."""
    armed = g.col("armed") > 0 if "armed" in g.frame else np.ones(g.t.size, bool)
    if not armed.any():
        return float("nan")  # disarmed: no speed command at all
    return float(np.mean(((g.col("v_cmd") == 0) == g.no_d)[armed]))


def _convention_share(g: _Log) -> float:
    """Share of rows with ``LateralSpeed = |v_x tan(Steering)|`` (1e-4 m/s)."""
    if "v_y" not in g.frame:
        return float("nan")
    expected = np.abs(g.v * np.tan(g.col("delta")))
    return float(np.mean(np.abs(g.col("v_y") - expected) <= 1e-4 + 1e-3 * expected))


def _steer_step(g: _Log) -> float:
    """Median size of a steering update [rad] (non-zero in-run changes)."""
    dx = np.abs(np.diff(g.col("delta")))[g.same]
    dx = dx[dx > 0]
    return _median(dx)


@dataclass(frozen=True)
class Metric:
    """One statistic of a log and how far a simulated log may be from the real one.

    Parameters
    ----------
    name, unit : str
        What is measured, and in which unit.
    func : callable
        The statistic of a prepared log.
    tolerance : float
        Largest allowed ``|sim - real|`` (``kind="abs"``) or largest allowed
        ratio ``max(sim, real) / min(sim, real)`` (``kind="factor"``, for
        durations that spread over orders of magnitude).
    why : str
        The reason for the tolerance.
    kind : {"abs", "factor"}
    testbed : bool
        True for a property of the car, controller and logger, which the
        first and second half of one real file share; False for one that
        depends on what was driven or how hard the laser hit in that stretch
        (the real files change from run to run: e.g. the moving file's first
        half has no 1.0 or 2.0 ms steps, its second half 64 %).
    """

    name: str
    unit: str
    func: Callable[..., float]  # (log) -> value; lambdas bind loop values as defaults
    tolerance: float
    why: str
    kind: str = "abs"
    testbed: bool = True

    def ok(self, sim: float, real: float) -> bool:
        a, b = float(sim), float(real)
        if np.isnan(a) and np.isnan(b):
            return True  # not applicable to either log (e.g. speed of a parked car)
        if not (np.isfinite(a) and np.isfinite(b)):
            return False
        if self.kind == "factor":
            if a <= 0 or b <= 0:
                return a == b
            return max(a, b) / min(a, b) <= self.tolerance + 1e-12
        return abs(a - b) <= self.tolerance + 1e-12


_SHARE = "a share of rows: sampling error < 0.01, so 0.05 separates another behaviour"
_RUNS = "what the car did in that stretch: differs between runs of one real file"

#: The suite. Tolerances: see each ``why``; ``testbed=False`` marks the
#: quantities that differ between the halves of one real file.
METRICS: tuple[Metric, ...] = (
    # --- clock
    Metric("median time step", "ms", lambda g: 1e3 * _median(g.steps), 0.1,
           "the log's resolution is 0.1 ms; a wrong sampling rate moves it by more"),
    Metric("time step 95th percentile", "ms", lambda g: 1e3 * _q(g.steps, 0.95), 0.35,
           "1.7 or 2.0 ms in the real files; a wrong rate moves it by more than 0.35"),
    Metric("time steps off the 1.0/1.6/1.7/2.0 ms grid", "share",
           lambda g: float(np.mean(~np.isin(np.round(1e3 * g.steps, 1), _STEPS_MS))), 0.02,
           "the logger only writes these steps (0 real rows off the grid)"),
    *(
        Metric(f"time steps of {ms:.1f} ms", "share", lambda g, ms=ms: _step_share(g, ms), 0.1,
               "the mix of the whole file; it changes from run to run (a real half has "
               "no 1.0 ms step, the other 21 %), so 0.1", testbed=False)
        for ms in _STEPS_MS
    ),
    # --- runs
    Metric("runs per 10,000 rows", "-",
           lambda g: 1e4 * g.labels.size / g.t.size, 2.0,
           "a file of 16k rows with 5 runs reads 3.1; +/-2 allows a few runs more or fewer "
           "but not a continuous log (0.4) against one cut into many runs (3.1)"),
    Metric("run duration (median)", "s",
           lambda g: _median([t[-1] - t[0] for _, t in g.runs]),
           2.5, "real runs last 1.3-12 s; the median of about 5 runs spreads by ~2 s",
           testbed=False),
    Metric("gap between runs (median)", "s",
           lambda g: _median(np.diff(g.t)[~g.same]), 6.0,
           "real gaps are 9-21 s; the median of 2-4 gaps spreads by ~5 s", testbed=False),
    # --- held signals
    Metric("steering update period (median)", "ms", lambda g: 1e3 * _update_period(g, "delta"),
           1.0, "8.4 ms on the real logs; 1 ms is 60 % of one log step"),
    Metric("distance update period (median)", "ms", lambda g: 1e3 * _update_period(g, "d_obs"),
           2.0, "10 ms (the depth camera); 2 ms is about one log step either side"),
    *(
        Metric(f"{c} repeats the previous row", "share", lambda g, c=c: _repeat_share(g, c), 0.08,
               "a held signal repeats between sensor updates; " + _SHARE, testbed=t)
        for c, t in (("delta", True), ("d_obs", True))
    ),
    *(
        Metric(f"{c} repeats the previous row", "share", lambda g, c=c: _repeat_share(g, c), 0.1,
               "repeats only at rest (the encoder decays to a floor): " + _RUNS, testbed=False)
        for c in ("v_x", "throttle")
    ),
    *(
        Metric(f"{c} exactly 0", "share", lambda g, c=c: _zero_share(g, c), 0.02,
               "exact zeros are a property of the controller and the logger "
               "(none in the real moving file); 0.02 rejects a stop held at 0")
        for c in ("v_x", "throttle", "delta")
    ),
    # --- distance
    Metric("distance 0", "share", lambda g: float(np.mean(g.d == 0)), 0.1,
           "the attack's main effect on the whole file; how hard the laser hits changes "
           "over a file (real halves: 0.23 and 0.51 parked)", testbed=False),
    Metric("distance empty", "share", lambda g: float(np.mean(np.isnan(g.d))), 0.04,
           "0.04 % and 11 % in the two real files; the halves differ by 0.03"),
    Metric("0/empty stretch (median)", "s", lambda g: _median(_stretches(g, g.no_d)), 1.5,
           "dropout timing; durations spread over decades, so a factor; 1.5 rejects "
           "18 ms against 110 ms", kind="factor"),
    Metric("valid stretch (median)", "s", lambda g: _median(_stretches(g, ~g.no_d)), 2.0,
           "as for 0/empty stretches; real halves differ by a factor 1.6", kind="factor"),
    Metric("valid reading, autocorrelation at 0.5 s", "-",
           lambda g: _acf((~g.no_d).astype(float), g.run, _LAG_05S), 0.15,
           "dropouts come in bursts, shuffled blocks break them; halves differ by 0.1"),
    Metric("valid distance min", "m", lambda g: _qc(g, "valid d_obs", 0.0), 0.10,
           "the camera's minimum range, ~0.96 m"),
    *(
        Metric(f"valid distance {p}th percentile", "m",
               lambda g, p=p: _qc(g, "valid d_obs", p / 100), 0.2,
               "the scene; 0.2 m is a seventh of the camera's 1.5 m window", testbed=False)
        for p in (5, 25, 50, 75, 95)
    ),
    Metric("valid distance max", "m", lambda g: _qc(g, "valid d_obs", 1.0), 0.15,
           "the camera's maximum range, ~2.44 m", testbed=False),
    # --- speed and throttle
    Metric("moving (|v_x| > 0.05 m/s)", "share", lambda g: float(np.mean(np.abs(g.v) > 0.05)),
           0.12, "how much the car drives; the halves of the real file differ by ~0.1"),
    *(
        Metric(f"speed {name}", "m/s", lambda g, q=q: _qc(g, "v_x", q), tol, why, testbed=tb)
        for name, q, tol, why, tb in (
            ("1st percentile", 0.01, 0.1, "rolling back after hard stops (real: -0.03)", True),
            ("90th percentile", 0.9, 0.3, "cruise share; the halves differ by 0.01", True),
            ("max", 1.0, 0.25, "the set speed (real 1.75 m/s) plus overshoot", True),
        )
    ),
    *(
        Metric(f"throttle {name}", "-", lambda g, q=q: _qc(g, "throttle", q), tol, why)
        for name, q, tol, why in (
            ("min", 0.0, 0.25, "hardest braking; an extreme, so loose"),
            ("5th percentile", 0.05, 0.1, "braking; the halves differ by 0.04"),
            ("median", 0.5, 0.05, "the throttle held by a stopped car (real: -0.014)"),
            ("95th percentile", 0.95, 0.15, "accelerating; the halves differ by 0.005"),
            ("max", 1.0, 0.15, "the throttle clip (real 0.77)"),
        )
    ),
    *(
        Metric(f"{c} autocorrelation at {lag_name}", "-",
               lambda g, c=c, lag=lag: _acf(g.col(c), g.run, lag, g.order(c)), tol,
               "how smooth the signal is; noise in place of a signal drops it to ~0" + why,
               testbed=tb)
        for c, lag_name, lag, tol, why, tb in (
            ("v_x", "0.1 s", _LAG_01S, 0.15, "; halves differ by 0.04", True),
            ("v_x", "1 s", _LAG_1S, 0.25, "; " + _RUNS, False),
            ("throttle", "0.1 s", _LAG_01S, 0.15, "; halves differ by 0.13", True),
            ("throttle", "1 s", _LAG_1S, 0.3, "; halves differ by 0.25: " + _RUNS, False),
            ("delta", "0.1 s", _LAG_01S, 0.2, "; " + _RUNS, False),
            ("delta", "1 s", _LAG_1S, 0.2, "; " + _RUNS, False),
        )
    ),
    Metric("speed change 0.5 s after a dropout", "m/s",
           lambda g: _after_dropout(g, g.v, change=True), 0.2,
           "the perception gate brakes the car (real: -0.3); a log reversed in time "
           "or with shuffled distances shows ~0 or a rise; halves differ by 0.14"),
    Metric("throttle in the 0.5 s after a dropout", "-",
           lambda g: _after_dropout(g, g.col("throttle"), change=False), 0.1,
           "the controller's answer to a dropout; halves differ by 0.09"),
    Metric("throttle vs speed change in the next 0.1 s", "corr.",
           lambda g: _leads(g, g.col("throttle"), _LAG_01S), 0.25,
           "the motor drives the speed (real: 0.47); time-reversed, the sign flips"),
    Metric("command - speed vs speed change in the next 0.05 s", "corr.",
           lambda g: _leads(g, g.col("v_cmd") - g.v, _LAG_01S // 2), 0.25,
           "the speed follows its command (real: 0.64); a command re-gated on "
           "shuffled distances does not lead the speed (~0)"),
    Metric("speed command 0 iff distance 0 (armed rows)", "share", _gate_share, 0.01,
           "holds on 99.96 % of real armed rows: the perception gate"),
    # --- steering
    *(
        Metric(f"steering {name}", "rad", lambda g, q=q: _qc(g, "delta", q), tol, why,
               testbed=False)
        for name, q, tol, why in (
            ("1st percentile", 0.01, 0.1, "the track's sharpest opposite curve"),
            ("5th percentile", 0.05, 0.1, "the track"),
            ("median", 0.5, 0.05, "the track's mean curvature (parked: the servo's offset)"),
            ("95th percentile", 0.95, 0.1, "the track"),
        )
    ),
    Metric("steering interquartile range", "rad",
           lambda g: _qc(g, "delta", 0.75) - _qc(g, "delta", 0.25), 2.0,
           "the spread of steering on its own scale (real: 0.13 rad moving, 2.8 mrad "
           "parked), where a 0.1 rad tolerance on quantiles says nothing", kind="factor",
           testbed=False),
    Metric("steering update size (median)", "rad", _steer_step, 2.0,
           "line-follower jitter (real: 7 mrad moving, 2 mrad parked); " + _RUNS,
           kind="factor", testbed=False),
    Metric("steering max |delta|", "rad", lambda g: float(np.nanmax(np.abs(g.col("delta")))),
           0.001, "the servo clip is exactly 0.5 rad; both real files reach it", testbed=False),
    Metric("steering at the clip", "share",
           lambda g: float(np.mean(np.abs(g.col("delta")) >= 0.4999)), 0.01,
           "0.5 % and 0.14 % of real rows", testbed=False),
    Metric("LateralSpeed = |v_x tan(delta)|", "share", _convention_share, 0.01,
           "the released files' convention, 99.99 % of real rows"),
)  # fmt: skip


def _check(frame: Any, what: str) -> pd.DataFrame:
    if not isinstance(frame, pd.DataFrame):
        raise AVPDataError(f"{what} log must be a pandas DataFrame, got {type(frame).__name__}")
    missing = [c for c in _NEEDED if c not in frame]
    if missing:
        raise AVPDataError(f"{what} log lacks column(s) {', '.join(missing)}")
    if len(frame) < 2:
        raise AVPDataError(f"{what} log has fewer than 2 rows")
    t = frame["t"].to_numpy(float)
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise AVPDataError(f"{what} log's timestamps must be finite and non-decreasing")
    return frame


def measure(frame: pd.DataFrame) -> dict[str, float]:
    """All :data:`METRICS` of one log (canonical columns), by metric name."""
    g = _Log(_check(frame, "the"))
    with np.errstate(invalid="ignore", divide="ignore"):
        return {m.name: float(m.func(g)) for m in METRICS}


def two_sample_auc(
    sim: pd.DataFrame,
    real: pd.DataFrame,
    seed: int = 0,
    n_folds: int = 5,
    max_rows: int = 6000,
    n_estimators: int = 60,
) -> dict:
    """Classifier two-sample test: can a random forest tell simulated rows from real ones?

    Each log is cut into ``n_folds`` contiguous parts in time; fold ``i``
    tests on part ``i`` of both logs and trains on the rest, so held values
    shared by neighbouring rows cannot leak across folds. Features: the
    paper's Table I columns (empty distance read as 0).

    Parameters
    ----------
    sim, real : pandas.DataFrame
        Logs in canonical columns.
    seed : int
        Seed of the subsampling and of the forest.
    n_folds : int
        Contiguous folds per log (at least 2).
    max_rows : int
        Rows kept per log, evenly spaced (the test's cost) [-].
    n_estimators : int
        Trees.

    Returns
    -------
    dict
        ``auc`` (out-of-fold ROC AUC, 0.5 = indistinguishable), ``fold_auc``
        (per fold) and ``importances`` (mean impurity importance by column).

    Raises
    ------
    AVPDataError
        A log without a Table I column, or too short for the folds.
    """
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.metrics import roc_auc_score

    from avpviz.features import PAPER_COLUMNS

    if isinstance(n_folds, bool) or not isinstance(n_folds, int) or n_folds < 2:
        raise AVPDataError(f"n_folds must be an integer of at least 2, got {n_folds!r}")
    parts = []
    for label, (frame, what) in enumerate(((real, "real"), (sim, "simulated"))):
        missing = [c for c in PAPER_COLUMNS if c not in frame]
        if missing:
            raise AVPDataError(f"{what} log lacks Table I column(s) {', '.join(missing)}")
        if len(frame) < 10 * n_folds:
            raise AVPDataError(f"{what} log has fewer than {10 * n_folds} rows for the test")
        keep = np.unique(np.linspace(0, len(frame) - 1, min(max_rows, len(frame))).astype(int))
        x = np.nan_to_num(frame[list(PAPER_COLUMNS)].to_numpy(float)[keep], nan=0.0)
        fold = (np.arange(keep.size) * n_folds) // keep.size
        parts.append((x, np.full(keep.size, label), fold))
    x = np.concatenate([p[0] for p in parts])
    y = np.concatenate([p[1] for p in parts])
    fold = np.concatenate([p[2] for p in parts])
    score = np.empty(y.size)
    fold_auc, importances = [], np.zeros(x.shape[1])
    for i in range(n_folds):
        test = fold == i
        model = RandomForestClassifier(
            n_estimators=n_estimators, min_samples_leaf=5, random_state=seed + i, n_jobs=1
        )
        model.fit(x[~test], y[~test])
        score[test] = model.predict_proba(x[test])[:, 1]
        fold_auc.append(float(roc_auc_score(y[test], score[test])))
        importances += model.feature_importances_ / n_folds
    return {
        "auc": float(roc_auc_score(y, score)),
        "fold_auc": fold_auc,
        "importances": dict(zip(PAPER_COLUMNS, importances.round(4).tolist(), strict=True)),
    }


def resample_runs(frame: pd.DataFrame, rng: np.random.Generator) -> pd.DataFrame:
    """A log of as many runs as ``frame``, each drawn from its runs with replacement.

    Slot ``j`` of the new log holds a randomly chosen run of ``frame``,
    shifted in time so that the gaps between runs are those of ``frame``, in
    order; a ``run`` column numbers the slots.

    Parameters
    ----------
    frame : pandas.DataFrame
        A log in canonical columns, of at least 2 runs.
    rng : numpy.random.Generator
        Source of the draws.

    Returns
    -------
    pandas.DataFrame

    Raises
    ------
    AVPDataError
        A log of fewer than 2 runs (a continuous log has no run-level resample).
    """
    runs = _Runs(frame)
    return runs.resample(rng.integers(0, len(runs.rows), len(runs.rows)))


class _Runs:
    """A log's runs in time order and the gaps between them, for :func:`resample_runs`."""

    def __init__(self, frame: pd.DataFrame) -> None:
        g = _Log(_check(frame, "the"))
        labels, first = np.unique(g.run, return_index=True)
        order = np.argsort(first)  # runs in time order
        self.rows = [np.flatnonzero(g.run == labels[i]) for i in order]
        if len(self.rows) < 2:
            raise AVPDataError(
                f"resampling runs needs a log of at least 2 runs, got {len(self.rows)} "
                "(a continuous log has no run-to-run spread)"
            )
        self.frame, self.t = frame, g.t
        pairs = zip(self.rows[:-1], self.rows[1:], strict=True)
        self.gaps = [g.t[b[0]] - g.t[a[-1]] for a, b in pairs]

    def resample(self, pick: np.ndarray) -> pd.DataFrame:
        """The log whose slot ``j`` holds run ``pick[j]`` (the whole resample: nothing else
        is drawn)."""
        t, rows, gaps = self.t, self.rows, self.gaps
        index, times, slot, start = [], [], [], t[rows[0][0]]
        for j, i in enumerate(pick.tolist()):
            r = rows[i]
            tr = t[r] - t[r[0]] + start
            index.append(r)
            times.append(tr)
            slot.append(np.full(r.size, j))
            if j < len(gaps):
                start = tr[-1] + gaps[j]
        out = self.frame.iloc[np.concatenate(index)].reset_index(drop=True)
        out["t"] = np.concatenate(times)
        out["run"] = np.concatenate(slot)
        return out


def run_bootstrap(real: pd.DataFrame, n_resamples: int = 200, seed: int = 0) -> list[dict]:
    """:func:`measure` of ``n_resamples`` logs from :func:`resample_runs` of ``real``.

    About 0.01-0.02 s a resample for the real moving-attack file (16k rows). A resample
    that draws the same runs in the same slots as an earlier one is the same log: it is
    measured once (a log of 2 runs has 4 resamples, one of 5 runs 3,125).
    """
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, int) or n_resamples < 1:
        raise AVPDataError(f"n_resamples must be a positive integer, got {n_resamples!r}")
    rng = np.random.default_rng(seed)
    runs = _Runs(real)
    measured: dict[tuple[int, ...], dict] = {}
    out = []
    for _ in range(n_resamples):
        pick = rng.integers(0, len(runs.rows), len(runs.rows))  # the draw of resample_runs
        key = tuple(pick.tolist())
        if key not in measured:
            measured[key] = measure(runs.resample(pick))
        out.append(dict(measured[key]))
    return out


def _deviation(m: Metric, a: float, b: float) -> float:
    """How far ``a`` is from ``b`` in the metric's terms (difference or ratio); NaN if n/a."""
    if np.isnan(a) and np.isnan(b):
        return float("nan")
    if not (np.isfinite(a) and np.isfinite(b)):
        return math.inf
    if m.kind == "factor":
        if a <= 0 or b <= 0:
            return 1.0 if a == b else math.inf
        return max(a, b) / min(a, b)
    return abs(a - b)


def run_spread(
    real: pd.DataFrame,
    n_resamples: int = 200,
    quantile: float = 0.95,
    seed: int = 0,
    resamples: list[dict] | None = None,
) -> dict[str, float]:
    """How far each metric moves when the real log's own runs are resampled.

    For each of :data:`METRICS`, the ``quantile`` of ``|resampled - real|``
    (for ``kind="factor"``, of ``max / min``) over :func:`run_bootstrap`.
    A simulated log whose difference from ``real`` is within it is no
    further from the real file than files made of the real car's own runs
    are. With few runs (the real moving file has 5) the bootstrap knows only
    those runs, so it understates the spread of a new recording.

    Parameters
    ----------
    real : pandas.DataFrame
        A log of at least 2 runs.
    n_resamples : int
        Resampled logs.
    quantile : float
        In (0, 1]: 1 gives the largest deviation seen.
    seed : int
        Seed of the resampling.
    resamples : list of dict, optional
        :func:`run_bootstrap` of ``real``, if already computed (then
        ``n_resamples`` and ``seed`` are not used).

    Returns
    -------
    dict
        Spread by metric name, in the metric's unit (NaN where the metric
        applies to no resample).
    """
    if not 0 < quantile <= 1:
        raise AVPDataError(f"quantile must lie in (0, 1], got {quantile!r}")
    base = measure(_check(real, "real"))
    boot = run_bootstrap(real, n_resamples, seed) if resamples is None else resamples
    out = {}
    for m in METRICS:
        # resamples the metric does not apply to (e.g. no dropout of a moving car) say nothing
        d = np.array(
            [_deviation(m, b[m.name], base[m.name]) for b in boot if np.isfinite(b[m.name])]
        )
        d = d[~np.isnan(d)]
        # "higher": a quantile is a deviation some resample reached, not an interpolation
        ok = d.size and np.isfinite(base[m.name])
        out[m.name] = float(np.quantile(d, quantile, method="higher")) if ok else math.nan
    return out


def halves(frame: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The first and the second half of a log's rows (``run`` dropped: each half derives its own).

    Raises
    ------
    AVPDataError
        A log that is not a DataFrame, lacks a needed column or is too short.
    """
    frame = _check(frame, "the")
    n = len(frame) // 2
    keep = frame.drop(columns=[c for c in ("run",) if c in frame])
    return keep.iloc[:n].reset_index(drop=True), keep.iloc[n:].reset_index(drop=True)


def halves_auc(real: pd.DataFrame, seed: int = 0) -> dict:
    """:func:`two_sample_auc` of a log's second half against its first half.

    How easily the same test tells the real file from itself over time: the
    bar a simulated log must not exceed (:func:`compare`). About 3.4 s of
    CPU for either real attack file.

    Returns
    -------
    dict
        As :func:`two_sample_auc` (``auc``, ``fold_auc``, ``importances``).
    """
    first, second = halves(real)
    return two_sample_auc(second, first, seed=seed)


def n_runs(frame: pd.DataFrame) -> int:
    """Runs of a log (its ``run`` column, else derived from the timestamps)."""
    return int(np.unique(_Log(_check(frame, "the")).run).size)


#: Why a continuous real log is judged on the fixed tolerances when the spread is asked for.
CONTINUOUS_NOTE = (
    "the real log is one continuous run: no runs to resample, so its metrics are judged "
    "on the fixed tolerances"
)

_AUC_NAME = "two-sample AUC (random forest, contiguous folds)"


def compare(
    sim: pd.DataFrame,
    real: pd.DataFrame,
    two_sample: bool = True,
    seed: int = 0,
    spread: bool | dict = False,
    halves_test: dict | None = None,
) -> list[dict]:
    """Compare a simulated log with a real one, metric by metric.

    Parameters
    ----------
    sim, real : pandas.DataFrame
        Logs in canonical columns (as :func:`avpviz.dataset.read_log` returns;
        ``run`` is derived from the timestamps when absent).
    two_sample : bool
        Also run :func:`two_sample_auc` of ``sim`` against ``real`` and
        :func:`halves_auc` of ``real`` (about 9 s of CPU for the moving
        file), as the last row.
    seed : int
        Seed of the two-sample tests and of the resampling.
    spread : bool or dict
        Also give each metric the real runs' spread (:func:`run_spread`, 200
        resamples: about 7 s for the moving file). A real log of one run has
        none: its rows then carry ``spread`` NaN, ``within_spread`` equal to
        ``ok`` and ``spread_note`` (:data:`CONTINUOUS_NOTE`). A dict from
        :func:`run_spread` of ``real`` is used as is (to compare many logs
        with one real file).
    halves_test : dict, optional
        :func:`halves_auc` of ``real`` with the same ``seed``, if already
        computed (used as is).

    Returns
    -------
    list of dict
        One row per metric: ``metric``, ``unit``, ``sim``, ``real``,
        ``tolerance``, ``kind`` ("abs": ``|sim - real| <= tolerance``;
        "factor": the ratio of the two at most ``tolerance``; "max": ``sim``
        at most ``tolerance``), ``why`` and ``ok``. A metric that applies to
        neither log (NaN on both) is ok; one that applies to one only is not.
        The two-sample row has ``sim`` the AUC of ``sim`` against ``real``,
        ``real`` and ``tolerance`` the AUC of ``real``'s halves, ``ok`` when
        the first is at most the second, and the forest's ``importances``.
        With ``spread``, each metric row also has ``spread`` (the real runs'
        spread, same terms as the tolerance) and ``within_spread`` (within the
        tolerance or no larger than that spread: False marks a difference
        that neither the resolution nor the real runs' own variation
        explains). ``ok`` is always the fixed tolerance's; :func:`verdict`
        says which of the two judges the log.

    Raises
    ------
    AVPDataError
        A log that is not a DataFrame, lacks a needed column or is too short.
    """
    s = measure(_check(sim, "simulated"))
    r = measure(_check(real, "real"))
    continuous = spread is True and n_runs(real) < 2
    if isinstance(spread, dict):
        sp: dict | None = spread
    elif spread and not continuous:
        sp = run_spread(real, seed=seed)
    else:
        sp = None
    rows = []
    for m in METRICS:
        a, b = s[m.name], r[m.name]
        rows.append(
            {
                "metric": m.name, "unit": m.unit, "sim": a, "real": b, "tolerance": m.tolerance,
                "kind": m.kind, "why": m.why, "testbed": m.testbed, "ok": m.ok(a, b),
            }
        )  # fmt: skip
        if sp is not None:
            # within the tolerance, or no further off than the real runs' own spread
            dev = _deviation(m, a, b)
            rows[-1]["spread"] = sp[m.name]
            rows[-1]["within_spread"] = bool(rows[-1]["ok"] or dev <= sp[m.name] + 1e-12)
        elif continuous:
            rows[-1].update(spread=math.nan, within_spread=rows[-1]["ok"])
            rows[-1]["spread_note"] = CONTINUOUS_NOTE
    if two_sample:
        rows.append(_two_sample_row(sim, real, seed, halves_test))
    return rows


def _two_sample_row(sim: pd.DataFrame, real: pd.DataFrame, seed: int, halves: dict | None) -> dict:
    test = two_sample_auc(sim, real, seed=seed)
    bar = halves_auc(real, seed=seed) if halves is None else halves
    return {
        "metric": _AUC_NAME, "unit": "-", "sim": test["auc"], "real": bar["auc"],
        "tolerance": bar["auc"], "kind": "max",
        "why": "the real column is the same test on the real log's first half against its "
        "second half: a simulated log must be no easier to tell from the real one than the "
        "real one is from itself (0.5: indistinguishable)",
        "testbed": False, "ok": bool(test["auc"] <= bar["auc"] + 1e-12),
        "importances": test["importances"],
    }  # fmt: skip


def verdict(rows: list[dict]) -> dict:
    """Whether :func:`compare` rows say the simulated log is realistic, and on which rule.

    Realistic: every metric within the tolerance, or within the tolerance
    or the real runs' spread where the spread was measured (``within_spread``),
    and the two-sample AUC against the real log at most the real log's halves'
    (no easier to tell from the real log than the real log is from itself).

    Returns
    -------
    dict
        ``passed``; ``rule`` (one sentence: what was required); ``metrics_ok``
        and ``n_metrics`` (metrics meeting that rule); ``within_tolerance``
        (metrics within the fixed tolerance); ``auc`` and ``halves_auc``
        (None without the two-sample test); ``notes`` (sentences the verdict
        depends on: a continuous real log, a skipped test).
    """
    metrics = [r for r in rows if r["kind"] != "max"]
    test = next((r for r in rows if r["kind"] == "max"), None)
    with_spread = [r for r in metrics if "within_spread" in r]
    measured = [r for r in with_spread if "spread_note" not in r]
    notes = sorted({r["spread_note"] for r in with_spread if "spread_note" in r})
    ok = [r.get("within_spread", r["ok"]) for r in metrics]
    if measured:
        rule = "every metric within the tolerance or the real runs' 95 % spread"
    else:
        rule = "every metric within the tolerance"
    if test is None:
        notes.append("the two-sample test was not run: the verdict covers the metrics only")
    else:
        rule += ", and the two-sample AUC at most that of the real log's halves"
    return {
        "passed": bool(all(ok) and (test is None or test["ok"])),
        "rule": rule,
        "metrics_ok": int(sum(ok)),
        "n_metrics": len(metrics),
        "within_tolerance": int(sum(r["ok"] for r in metrics)),
        "auc": None if test is None else float(test["sim"]),
        "halves_auc": None if test is None else float(test["real"]),
        "notes": notes,
    }


def passed(rows: list[dict]) -> bool:
    """Whether :func:`compare` rows pass (:func:`verdict`)."""
    return bool(verdict(rows)["passed"])


def compare_files(
    sim_path: Any, real_path: Any, two_sample: bool = True, spread: bool = False
) -> list[dict]:
    """:func:`compare` on two files read with :func:`avpviz.dataset.read_log`."""
    from avpviz.dataset import read_log

    return compare(read_log(sim_path), read_log(real_path), two_sample=two_sample, spread=spread)


def verdict_lines(rows: list[dict]) -> list[str]:
    """The sentences under :func:`format_comparison`'s table: counts, AUCs, the verdict."""
    v = verdict(rows)
    metrics = [r for r in rows if r["kind"] != "max"]
    out = [f"{v['within_tolerance']} of {v['n_metrics']} metrics within tolerance"]
    if any("within_spread" in r and "spread_note" not in r for r in metrics):
        out.append(
            f"{v['metrics_ok']} of {v['n_metrics']} within the tolerance or the 95 % spread of "
            "files resampled from the real log's own runs"
        )
    out += [f"{note[0].upper()}{note[1:]}." for note in v["notes"]]
    if v["auc"] is not None:
        easier = "no easier" if v["auc"] <= v["halves_auc"] + 1e-12 else "easier"
        out.append(
            f"Two-sample AUC: simulated vs real {v['auc']:.3f}; the real log's first half vs "
            f"its second half {v['halves_auc']:.3f} (the same test): {easier} to tell apart"
        )
    out.append(f"Verdict: {'realistic' if v['passed'] else 'NOT realistic'} (rule: {v['rule']})")
    return out


def _cells(r: dict, sign: dict[str, str]) -> tuple[str, ...]:
    return (
        r["metric"],
        r["unit"],
        f"{r['sim']:.4g}",
        f"{r['real']:.4g}",
        f"{sign[r.get('kind', 'abs')]}{r['tolerance']:.4g}",
        "yes" if r["ok"] else "NO",
    )


def format_comparison(rows: list[dict]) -> str:
    """A fixed-width text table of :func:`compare` rows (also valid Markdown), then the verdict."""
    header: tuple[str, ...] = ("metric", "unit", "simulated", "real", "tolerance", "ok")
    sign = {"abs": "±", "factor": "×", "max": "≤"}
    body: list[tuple] = [_cells(r, sign) for r in rows]
    if any("spread" in r and "spread_note" not in r for r in rows):
        header += ("real runs' spread", "within either")
        body = [
            (
                *cells,
                *(
                    (f"{sign[r['kind']]}{r['spread']:.3g}", "yes" if r["within_spread"] else "NO")
                    if "spread" in r
                    else ("-", "-")
                ),
            )
            for cells, r in zip(body, rows, strict=True)
        ]
    widths = [max(len(str(x)) for x in col) for col in zip(header, *body, strict=True)]

    def line(cells: tuple) -> str:
        return "| " + " | ".join(str(c).ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), sep, *map(line, body), "", *verdict_lines(rows)])


# --------------------------------------------------------------------------- pairs in a dataset

#: The real file each simulated attack subset imitates, by simulator kind.
REAL_FILE_OF: dict[str, str] = {
    "attack1": "AVP-Abnormal-Dataset-1.csv",
    "attack2": "AVP-Abnormal-Dataset-2.csv",
}


def _sim_kind(subset: Any) -> str | None:
    """The simulator kind of a simulated attack subset named as ``avpviz simulate`` names it."""
    from avpviz.simulate import FILE_NAMES

    if not subset.simulated:
        return None
    for kind in REAL_FILE_OF:
        file = FILE_NAMES[kind]  # sim-attack-N.csv.gz
        stem = file.removesuffix(".csv.gz")
        if subset.name in (file, stem, stem + ".csv"):
            return kind
    return None


def published(subset: Any) -> str | None:
    """The published real file a subset is, by its SHA-256 (None: not byte for byte one)."""
    from avpviz.fetch import REAL_FILES

    sha = subset.provenance.get("sha256")
    for name in REAL_FILE_OF.values():
        if sha and sha == REAL_FILES[name]["sha256"]:
            return name
    return None


def realism_pairs(dataset: Any) -> list[tuple[str, str]]:
    """(simulated subset, real subset) name pairs of a dataset that :func:`compare` can judge.

    A simulated attack subset named as ``avpviz simulate`` and the bundled data
    name it (``sim-attack-1``, ``sim-attack-1.csv.gz``, ...) pairs with every
    loaded real subset (no simulator columns) that is the real file it
    imitates (:data:`REAL_FILE_OF`): byte for byte (:func:`published`) or by
    that file name.
    """
    out = []
    for sim in dataset:
        kind = _sim_kind(sim)
        if kind is None:
            continue
        for real in dataset:
            if not real.simulated and REAL_FILE_OF[kind] in (published(real), real.name):
                out.append((sim.name, real.name))
    return out


def verdict_sentence(v: dict, sim_name: str, real_name: str) -> str:
    """One plain sentence of a :func:`verdict`: what was judged against what, and the figures."""
    head = f"{sim_name} against {real_name}: {'realistic' if v['passed'] else 'not realistic'}"
    parts = [
        f"{v['metrics_ok']} of {v['n_metrics']} metrics "
        + (
            "within the tolerance or the real runs' 95 % spread"
            if "spread" in v["rule"]
            else "within the tolerance"
        )
        + f" ({v['within_tolerance']} within the tolerance alone)"
    ]
    if v["auc"] is not None:
        parts.append(
            f"two-sample AUC {v['auc']:.3f} against the real file, {v['halves_auc']:.3f} for "
            "the real file's first half against its second half"
        )
    notes = "".join(f" ({n})" for n in v["notes"])
    return f"{head}: " + "; ".join(parts) + notes + "."
