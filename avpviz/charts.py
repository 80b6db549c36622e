"""Altair chart builders: arrays and dicts in, ``alt.Chart`` / ``alt.LayerChart`` out.

Every builder is a pure function: no display, no renderer or data-transformer setup, no
network. The UI wraps the result in ``alt.JupyterChart`` (after calling
``alt.JupyterChart.enable_offline()`` itself) and moves the live parts through chart **params**
without re-rendering:

- ``threshold``: the decision threshold T [-] (rules, operating points, live alarm ticks);
- ``margin_lo``, ``margin_hi``: a detection margin [lo, hi] on the score histogram;
- ``cursor``: the replay time cursor [s].

e.g. ``jc = alt.JupyterChart(score_histogram(h)); jc.params.threshold = 0.4``. Anything that
depends on T is computed in Vega from the param (``transform_calculate`` with the expression
string ``"threshold"``), never baked into the data.

Charts embed their data, so every dataset is checked against Altair's 5,000-row limit
(:func:`check_rows`); inputs are meant to be pre-binned or downsampled (see
:func:`downsample` and the ``*_points`` / ``histograms`` functions of ``avpviz.threshold``).
Colours are Okabe-Ito (colour-blind safe): normal blue, attack vermillion, true state green.
"""

from __future__ import annotations

import functools
import hashlib
import math
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import altair as alt
import numpy as np
import pandas as pd

from avpviz import _utils
from avpviz.errors import AVPDataError

__all__ = [
    "importance_bars",
    "importance_data",
    "HEIGHT",
    "MAX_ROWS",
    "sensed_free_run_chart",
    "OPERATING_POINT_FILTER",
    "PALETTE",
    "WIDTH",
    "bands_from_fold_bands",
    "check_rows",
    "downsample",
    "dynamics_chart",
    "metric_bars",
    "pr_chart",
    "rates_vs_threshold",
    "replay_chart",
    "roc_chart",
    "score_histogram",
    "memoized",
    "spec_of",
    "threshold_intervals",
    "to_png",
    "to_svg",
]

#: Altair's default embedded-data limit (``alt.data_transformers`` "default", max_rows).
MAX_ROWS: int = 5000

#: Default chart size [px] shared by all builders.
WIDTH: int = 420
HEIGHT: int = 240

#: Okabe-Ito colours by role.
PALETTE: dict[str, str] = {
    "normal": "#0072B2",  # blue
    "attack": "#D55E00",  # vermillion
    "true": "#009E73",  # bluish green: true (simulated) state, third series
    "grey": "#999999",
    "orange": "#E69F00",
    "sky": "#56B4E9",
    "purple": "#CC79A7",
    "yellow": "#F0E442",
    "black": "#000000",
}

#: Vega expression selecting the curve point whose threshold interval holds the param T.
#: Legends below the plot: inside the chart's own width, so never under a neighbour.
_BOTTOM_LEGEND = alt.Legend(orient="bottom", symbolOpacity=0.6)

OPERATING_POINT_FILTER: str = "datum.t_lo <= threshold && threshold < datum.t_hi"

SCORE_TITLE = "Attack probability [-]"
THRESHOLD_TITLE = "Threshold T on attack probability [-]"
TIME_TITLE = "Time [s]"
RATE_TITLE = "Rate [-]"

SIGNALS: dict[str, tuple[str, str]] = {
    "v_y": ("Lateral velocity", "m/s"),
    "r": ("Yaw rate", "rad/s"),
}

RATE_LABELS: dict[str, str] = {
    "fpr": "FP rate",
    "fnr": "FN rate",
    "tpr": "TP rate",
    "precision": "Precision",
    "recall": "Recall",
    "f1": "F1",
    "accuracy": "Accuracy",
    "queue_rate": "Queue rate",
}

METRIC_LABELS: dict[str, str] = {
    **RATE_LABELS,
    **_utils.METRIC_LABELS,
    "auc": "ROC AUC",
    "average_precision": "Average precision",
}

# Series colours for rates: FP (false alarms on normal data) blue, FN (missed attacks)
# vermillion, then the rest of Okabe-Ito.
_RATE_COLOURS: dict[str, str] = {"fpr": PALETTE["normal"], "fnr": PALETTE["attack"]}
_OTHER_COLOURS: tuple[str, ...] = (
    PALETTE["true"],
    PALETTE["orange"],
    PALETTE["sky"],
    PALETTE["purple"],
    PALETTE["grey"],
    PALETTE["black"],
)

# JSON has no infinity: interval ends at +-inf are stored as +-_BIG (any real T compares
# correctly against them in Vega).
_BIG = 1e300


# --------------------------------------------------------------------------- built once

#: How many built charts (and their Vega-Lite specs) :func:`memoized` keeps [count].
MEMO_SIZE = 64

# fingerprint of a builder call -> the chart it returned (LRU order, newest last).
_MEMO: OrderedDict[str, Any] = OrderedDict()


class _Unkeyed(Exception):
    """An argument :func:`_feed` cannot fingerprint: the call is not memoized."""


def _feed(h: Any, x: Any) -> None:
    """Update hash ``h`` with everything of ``x`` a chart built from it can depend on."""
    if x is None or isinstance(x, (bool, int, float, complex, str, bytes, np.generic)):
        h.update(f"{type(x).__name__}:{x!r};".encode())
    elif isinstance(x, np.ndarray):
        h.update(f"nd:{x.dtype.str}:{x.shape};".encode())
        if x.dtype.kind == "O":
            _feed(h, x.tolist())
        else:
            h.update(np.ascontiguousarray(x).view(np.uint8).reshape(-1).data)
    elif isinstance(x, pd.DataFrame):
        h.update(f"df:{len(x.columns)};".encode())
        _feed(h, x.index)
        for name in x.columns:
            _feed(h, name)
            _feed(h, x[name])
    elif isinstance(x, (pd.Series, pd.Index)):
        h.update(f"{type(x).__name__}:{x.dtype}:{x.name!r};".encode())
        if isinstance(x.dtype, pd.CategoricalDtype):
            _feed(h, list(x.dtype.categories))
            _feed(h, bool(x.dtype.ordered))
            _feed(h, np.asarray(x.cat.codes if isinstance(x, pd.Series) else x.codes))
        elif isinstance(x, pd.RangeIndex):
            _feed(h, (x.start, x.stop, x.step))
        else:
            _feed(h, x.to_numpy())
    elif isinstance(x, Mapping):
        h.update(f"map:{len(x)};".encode())
        for k, v in x.items():  # in order: a chart's legend or layer order may follow it
            _feed(h, k)
            _feed(h, v)
    elif isinstance(x, (list, tuple)):
        h.update(f"{type(x).__name__}:{len(x)};".encode())
        for v in x:
            _feed(h, v)
    else:
        raise _Unkeyed(type(x).__name__)


def _call_key(fn: Any, args: tuple, kwargs: dict) -> str | None:
    """A fingerprint of ``fn(*args, **kwargs)`` and Altair's global settings, or None."""
    h = hashlib.blake2b(digest_size=20)
    theme = getattr(getattr(alt, "theme", None), "active", None) or alt.themes.active
    try:
        _feed(h, (fn.__qualname__, alt.__version__, str(theme), alt.data_transformers.active))
        _feed(h, args)
        _feed(h, sorted(kwargs.items()))
    except _Unkeyed:
        return None
    return h.hexdigest()


def memoized(fn: Any) -> Any:
    """Build a chart once per distinct input: ``fn``'s result for equal arguments is the
    same chart object, whose spec :func:`spec_of` also builds once.

    Arguments are fingerprinted by value (arrays by their bytes, frames column by
    column, mappings in order), with Altair's version, theme and data transformer:
    any change of input builds anew. A call with an argument of another kind is not
    memoized. Kernels forked from the server's fork parent find the charts its warm-up
    built (:func:`avpviz.ui.warm_page`). ``fn.__wrapped__`` builds without the memo.
    """

    @functools.wraps(fn)
    def built(*args, **kwargs):
        key = _call_key(fn, args, kwargs) if MEMO_SIZE > 0 else None
        if key is None:
            return fn(*args, **kwargs)
        chart = _MEMO.get(key)
        if chart is None:
            chart = fn(*args, **kwargs)
            object.__setattr__(chart, "_avp_memo", key)
            _MEMO[key] = chart
            while len(_MEMO) > MEMO_SIZE:
                _MEMO.popitem(last=False)
        else:
            _MEMO.move_to_end(key)
        return chart

    return built


def spec_of(chart: Any) -> dict:
    """``chart.to_dict(validate=False)``: built once for a chart of :func:`memoized`.

    Callers must not change the returned dict (it is shared by every widget of the chart).
    """
    spec = chart.__dict__.get("_avp_spec")
    if spec is None:
        spec = type(chart).to_dict(chart, validate=False)
        if "_avp_memo" in chart.__dict__:
            object.__setattr__(chart, "_avp_spec", spec)
    return spec


# --------------------------------------------------------------------------- helpers


def check_rows(data: pd.DataFrame, what: str = "chart data", max_rows: int = MAX_ROWS) -> None:
    """Raise unless ``data`` fits Altair's embedded-data limit.

    Parameters
    ----------
    data : DataFrame
        The rows one chart layer embeds.
    what : str
        Name used in the message.
    max_rows : int
        Limit (Altair raises ``MaxRowsError`` above 5,000 rows).

    Raises
    ------
    AVPDataError
        (a ``ValueError``) when ``len(data) > max_rows``.
    """
    if len(data) > max_rows:
        raise AVPDataError(
            f"{what} has {len(data):,} rows, above the {max_rows:,}-row limit of embedded "
            "chart data; pre-bin or downsample it first"
        )


def _chart(data: pd.DataFrame, what: str) -> alt.Chart:
    check_rows(data, what)
    return alt.Chart(data)


def _number(x: Any, name: str) -> float:
    try:
        value = float(x)
    except (TypeError, ValueError):
        raise AVPDataError(f"{name} must be a number; got {x!r}") from None
    if not math.isfinite(value):
        raise AVPDataError(f"{name} must be finite; got {value}")
    return value


def _size(width: Any, height: Any) -> dict[str, int]:
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 10:
            raise AVPDataError(f"{name} must be an integer >= 10 [px]; got {v!r}")
    return {"width": int(width), "height": int(height)}


def _array(x: Any, name: str, n: int | None = None) -> np.ndarray:
    arr = _utils.as_1d(x, name)
    try:
        arr = arr.astype(np.float64)
    except (TypeError, ValueError):
        raise AVPDataError(f"{name} must be numeric") from None
    if n is not None and len(arr) != n:
        raise AVPDataError(f"{name} has {len(arr)} values, expected {n}")
    return arr


def _points(points: Mapping[str, Any], keys: Sequence[str], what: str) -> dict[str, np.ndarray]:
    missing = [k for k in keys if k not in points]
    if missing:
        raise AVPDataError(f"{what} needs keys {list(keys)}; missing {missing}")
    n = len(np.asarray(points[keys[0]]))
    if n == 0:
        raise AVPDataError(f"{what} is empty")
    return {k: _array(points[k], f"{what}[{k!r}]", n) for k in keys}


def _param(name: str, value: float) -> alt.Parameter:
    return alt.param(name=name, value=value)


def _titled(chart: Any, title: str | None) -> Any:
    return chart.properties(title=title) if title else chart


def _threshold_rule(
    threshold: float, orient: str = "vertical", label: bool = True, label_x: int | None = None
) -> Any:
    """Rule (+ "T = ..." label) at the ``threshold`` param; the param is declared here."""
    T = _param("threshold", threshold)
    base = alt.Chart(pd.DataFrame({"a": [0]})).transform_calculate(th="threshold")
    channel = "x" if orient == "vertical" else "y"
    rule = (
        base.mark_rule(color=PALETTE["black"], strokeWidth=2, strokeDash=[6, 3])
        .encode(**{channel: alt.X("th:Q") if channel == "x" else alt.Y("th:Q")})
        .add_params(T)
    )
    if not label:
        return rule
    text = base.transform_calculate(label="'T = ' + format(threshold, '.3f')")
    if orient == "vertical":
        # Right of the rule, or left of it near the right edge, so it never leaves the plot.
        text = text.mark_text(
            align=alt.expr("threshold > 0.75 ? 'right' : 'left'"),
            dx=alt.expr("threshold > 0.75 ? -4 : 4"),
            baseline="top",
            dy=2,
            fontSize=11,
        ).encode(x="th:Q", y=alt.value(0), text="label:N")
    else:
        # At the right end when a width is given: the left end is where a time cursor starts.
        at_right = label_x is not None
        text = text.mark_text(
            align="right" if at_right else "left",
            baseline="bottom",
            dx=-2 if at_right else 2,
            dy=-2,
            fontSize=11,
        ).encode(y="th:Q", x=alt.value(label_x if at_right else 0), text="label:N")
    return alt.layer(rule, text)


def threshold_intervals(thresholds: Any) -> tuple[np.ndarray, np.ndarray]:
    """Half-open threshold interval ``[t_lo, t_hi)`` owned by each curve point.

    A point computed at threshold ``t_i`` (flagged = score > T) holds for every T from
    ``t_i`` up to the next larger point threshold, so sorting ascending gives
    ``t_lo = t_(k)``, ``t_hi = t_(k+1)`` (``+inf`` for the largest). The intervals partition
    ``[min t, inf)``: for any T at or above the smallest threshold exactly one point satisfies
    ``t_lo <= T < t_hi`` (duplicate thresholds get an empty interval but one). This is the
    filter :data:`OPERATING_POINT_FILTER` evaluates in Vega.

    Parameters
    ----------
    thresholds : array-like of float, shape (m,)
        Point thresholds in any order; ``-inf`` allowed (flag-all point), NaN not.

    Returns
    -------
    t_lo, t_hi : ndarray of float, shape (m,)
        In the order of ``thresholds``; infinities replaced by +-1e300 (JSON-safe).
    """
    t = _array(thresholds, "thresholds")
    if np.isnan(t).any():
        raise AVPDataError("thresholds must not contain NaN")
    order = np.argsort(t, kind="stable")
    ts = t[order]
    t_lo = np.empty_like(t)
    t_hi = np.empty_like(t)
    t_lo[order] = ts
    t_hi[order] = np.append(ts[1:], np.inf)
    return np.clip(t_lo, -_BIG, _BIG), np.clip(t_hi, -_BIG, _BIG)


def _display_threshold(t: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(t), t, np.nan)  # NaN -> null in the JSON


def downsample(
    t: Any, *arrays: Any, max_points: int = 2000, keep: str = "max"
) -> tuple[np.ndarray, ...]:
    """Reduce a long series to at most ``max_points`` points, keeping spikes and endpoints.

    The first and last samples are kept as they are; the samples between them are split
    into equal-count buckets (by index, so the result is deterministic).

    - ``keep="max"``: one point per bucket, at the time of the first array's maximum; every
      array takes its bucket maximum (NaN ignored), so a score spike stays visible and a 0/1
      alarm array becomes "any alarm in the bucket".
    - ``keep="minmax"``: two points per bucket, the first array's minimum and maximum in time
      order; the other arrays are taken at the same samples (for signal traces).

    Parameters
    ----------
    t : array-like, shape (n,)
        Time [s] (or sample index), non-decreasing.
    *arrays : array-like, shape (n,)
        Series to reduce; the first one chooses the kept samples. At least one.
    max_points : int
        Upper bound on the output length (>= 3 for "max", >= 4 for "minmax").
    keep : {"max", "minmax"}

    Returns
    -------
    tuple of ndarray
        ``(t, *arrays)`` reduced; unchanged copies when ``n <= max_points``.
    """
    if keep not in ("max", "minmax"):
        raise AVPDataError(f"keep must be 'max' or 'minmax'; got {keep!r}")
    minimum = 3 if keep == "max" else 4
    if isinstance(max_points, bool) or not isinstance(max_points, int | np.integer):
        raise AVPDataError(f"max_points must be an integer; got {max_points!r}")
    if max_points < minimum:
        raise AVPDataError(f"max_points must be >= {minimum} for keep={keep!r}; got {max_points}")
    if not arrays:
        raise AVPDataError("downsample needs at least one array besides t")
    tt = _array(t, "t")
    n = len(tt)
    ys = [_array(a, f"arrays[{i}]", n) for i, a in enumerate(arrays)]
    if n <= max_points:
        return (tt.copy(), *(y.copy() for y in ys))
    inner = n - 2
    n_buckets = (max_points - 2) if keep == "max" else (max_points - 2) // 2
    # Bucket b covers inner samples [starts[b], starts[b+1]); all buckets non-empty.
    starts = 1 + np.linspace(0, inner, n_buckets + 1).astype(np.int64)[:-1]
    sizes = np.diff(np.append(starts, n - 1))
    bucket = np.repeat(np.arange(n_buckets), sizes)
    lead = ys[0][1:-1]

    def _arg(reduce: np.ufunc) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            extreme = reduce.reduceat(ys[0][1:-1], starts - 1)
        hit = np.flatnonzero(lead == np.repeat(extreme, sizes))
        first = np.full(n_buckets, -1, dtype=np.int64)
        b, pos = np.unique(bucket[hit], return_index=True)
        first[b] = hit[pos]
        # All-NaN bucket: fall back to its first sample.
        first[first < 0] = starts[first < 0] - 1
        return first + 1  # back to indices of the full series

    if keep == "max":
        idx = np.concatenate([[0], _arg(np.fmax), [n - 1]])
        out_t = tt[idx]
        reduced = []
        for y in ys:
            with np.errstate(invalid="ignore"):
                mx = np.fmax.reduceat(y[1:-1], starts - 1)
            reduced.append(np.concatenate([[y[0]], mx, [y[-1]]]))
        return (out_t, *reduced)
    lo, hi = _arg(np.fmin), _arg(np.fmax)
    idx = np.unique(np.concatenate([[0], lo, hi, [n - 1]]))  # sorted = time order
    return (tt[idx], *(y[idx] for y in ys))


# --------------------------------------------------------------------------- histogram


def count_decades(top: float) -> list[int]:
    """Axis ticks 0, 1, 10, 100, ... up to the first power of ten at or above ``top`` [count]."""
    ticks, v = [0, 1], 1
    while v < top:
        v *= 10
        ticks.append(v)
    return ticks


@memoized
def score_histogram(
    hist: Mapping[str, Any],
    threshold: float = 0.5,
    margin: tuple[float, float] | None = None,
    log_y: bool = False,
    density: bool = False,
    title: str | None = None,
    width: int = WIDTH,
    height: int = HEIGHT,
    score_title: str = SCORE_TITLE,
) -> alt.LayerChart:
    """Per-class score histograms (overlaid) with the threshold rule and an optional margin.

    Parameters
    ----------
    hist : dict
        ``edges`` (bins + 1,), ``normal_counts`` and ``attack_counts`` (bins,), as returned by
        ``avpviz.threshold.histograms``.
    threshold : float
        Initial value of the ``threshold`` param [-].
    margin : (float, float), optional
        Initial detection margin [lo, hi] [-]; adds the params ``margin_lo`` / ``margin_hi``
        and a shaded band between them.
    log_y : bool
        Symmetric-log count axis (zero counts stay drawable), for rare attack bins.
    density : bool
        Plot each class's density ``count / (n_class * bin width)`` [-] instead of counts,
        so classes of different size compare by shape.
    title : str, optional
    width, height : int
        Plot size [px].
    score_title : str
        x-axis title (change it for detectors whose score is not a probability).

    Returns
    -------
    alt.LayerChart
    """
    data, edges = _histogram_frame(hist, density)
    threshold = _number(threshold, "threshold")
    layers: list[Any] = []
    if margin is not None:
        layers.append(_margin_band(margin))
    layers += [
        _histogram_bars(data, edges, log_y, density, score_title),
        _threshold_rule(threshold),
    ]
    chart = alt.layer(*layers).properties(**_size(width, height))
    return _titled(chart, title)


def _histogram_frame(hist: Mapping[str, Any], density: bool) -> tuple[pd.DataFrame, np.ndarray]:
    """One row per (class, bin): ``class``, ``lo``, ``hi``, ``count``, ``value``; the edges."""
    h = _points(hist, ("normal_counts", "attack_counts"), "hist")
    if "edges" not in hist:
        raise AVPDataError("hist needs key 'edges'")
    edges = _array(hist["edges"], "hist['edges']", len(h["normal_counts"]) + 1)
    if not np.all(np.isfinite(edges)) or np.any(np.diff(edges) <= 0):
        raise AVPDataError("hist['edges'] must be finite and strictly increasing")
    widths = np.diff(edges)
    frames = []
    for cls in ("normal", "attack"):
        counts = h[f"{cls}_counts"]
        if np.any(counts < 0) or not np.all(np.isfinite(counts)):
            raise AVPDataError(f"hist['{cls}_counts'] must be finite and >= 0")
        total = counts.sum()
        if density:
            value = counts / (total * widths) if total > 0 else np.zeros_like(counts)
        else:
            value = counts
        frames.append(
            pd.DataFrame(
                {
                    "class": cls,
                    "lo": edges[:-1],
                    "hi": edges[1:],
                    "count": counts.astype(np.int64),
                    "value": value,
                }
            )
        )
    return pd.concat(frames, ignore_index=True), edges


def _histogram_bars(
    data: pd.DataFrame, edges: np.ndarray, log_y: bool, density: bool, score_title: str
) -> alt.Chart:
    """The two classes' bars, light fills with a solid outline each."""
    y_title = "Density [-]" if density else "Count [samples]"
    y_scale = alt.Scale(type="symlog") if log_y else alt.Undefined
    y_axis: Any = alt.Undefined
    if log_y and not density:
        # Symlog's own ticks read 0, 5,000, 10,000, 20,000 with nothing between:
        # label every decade instead, so a student reads the axis as a log one.
        y_title = "Count [samples, log scale]"
        y_axis = alt.Axis(values=count_decades(float(data["value"].max())), format=",d")
    classes = alt.Scale(domain=["normal", "attack"], range=[PALETTE["normal"], PALETTE["attack"]])
    # Where the classes overlap both outlines stay visible (opaque bars blended into an
    # unnamed brown).
    return (
        _chart(data, "score_histogram")
        .mark_bar(fillOpacity=0.18, strokeOpacity=1, strokeWidth=1.5, binSpacing=0)
        .encode(
            x=alt.X("lo:Q", title=score_title, scale=alt.Scale(domain=[edges[0], edges[-1]])),
            x2="hi:Q",
            y=alt.Y("value:Q", stack=None, title=y_title, scale=y_scale, axis=y_axis),
            y2=alt.datum(0),
            color=alt.Color("class:N", title="Class", scale=classes, legend=_BOTTOM_LEGEND),
            stroke=alt.Color("class:N", scale=classes, legend=None),
            tooltip=[
                alt.Tooltip("class:N", title="Class"),
                alt.Tooltip("lo:Q", title="From", format=".3f"),
                alt.Tooltip("hi:Q", title="To", format=".3f"),
                alt.Tooltip("count:Q", title="Count"),
            ],
        )
    )


def _margin_band(margin: Any) -> alt.Chart:
    """The shaded detection margin between the params ``margin_lo`` and ``margin_hi``."""
    try:
        lo, hi = (_number(v, "margin") for v in margin)
    except (TypeError, ValueError):
        raise AVPDataError(f"margin must be two numbers (lo, hi); got {margin!r}") from None
    if not lo <= hi:
        raise AVPDataError(f"margin must have lo <= hi; got {margin!r}")
    return (
        alt.Chart(pd.DataFrame({"a": [0]}))
        .transform_calculate(mlo="margin_lo", mhi="margin_hi")
        .mark_rect(color=PALETTE["grey"], opacity=0.25)
        .encode(x="mlo:Q", x2="mhi:Q")
        .add_params(_param("margin_lo", lo), _param("margin_hi", hi))
    )


# --------------------------------------------------------------------------- curves


def _curve_chart(
    pts: dict[str, np.ndarray],
    x: str,
    y: str,
    x_title: str,
    y_title: str,
    threshold: float,
    width: int,
    height: int,
    extra: list[Any],
    x_scale: Any = alt.Undefined,
    y_scale: Any = alt.Undefined,
    x_axis: Any = alt.Undefined,
    y_axis: Any = alt.Undefined,
    label: str = "''",
    corner: str = "bottom-right",
) -> alt.LayerChart:
    t_lo, t_hi = threshold_intervals(pts["threshold"])
    data = pd.DataFrame(
        {
            "i": np.arange(len(t_lo)),
            x: pts[x],
            y: pts[y],
            "threshold": _display_threshold(pts["threshold"]),
            "t_lo": t_lo,
            "t_hi": t_hi,
        }
    )
    for k, v in pts.items():  # keep e.g. fpr/fnr next to their probit coordinates
        if k not in data:
            data[k] = v
    enc_x = alt.X(f"{x}:Q", title=x_title, scale=x_scale, axis=x_axis)
    enc_y = alt.Y(f"{y}:Q", title=y_title, scale=y_scale, axis=y_axis)
    tooltip = [
        alt.Tooltip("threshold:Q", title="Threshold", format=".3f"),
        alt.Tooltip(f"{x}:Q", format=".3f"),
        alt.Tooltip(f"{y}:Q", format=".3f"),
    ]
    base = _chart(data, "curve points")
    curve = base.mark_line(color=PALETTE["normal"], strokeWidth=2).encode(
        x=enc_x, y=enc_y, order="i:Q", tooltip=tooltip
    )
    op = base.transform_filter(OPERATING_POINT_FILTER)
    marker = op.mark_point(
        filled=True, size=120, color=PALETTE["attack"], stroke=PALETTE["black"], strokeWidth=1
    ).encode(x=enc_x, y=enc_y, tooltip=tooltip)
    # The readout sits in a corner the curve leaves empty, so it never runs off the plot.
    vert, horiz = corner.split("-")
    text = (
        op.transform_calculate(label=f"'T = ' + format(threshold, '.3f') + ': ' + {label}")
        .mark_text(align=horiz, baseline=vert, fontSize=11)  # type: ignore[arg-type]  # from corner
        .encode(
            x=alt.value(4 if horiz == "left" else width - 4),
            y=alt.value(4 if vert == "top" else height - 4),
            text="label:N",
        )
    )
    T = _param("threshold", threshold)
    chart = alt.layer(*extra, curve, marker.add_params(T), text)
    return chart.properties(**_size(width, height))  # type: ignore[return-value]  # a LayerChart


def roc_chart(
    points: Mapping[str, Any],
    threshold: float = 0.5,
    title: str | None = None,
    width: int = HEIGHT + 60,
    height: int = HEIGHT + 60,
) -> alt.LayerChart:
    """ROC curve (TPR against FPR) with the chance diagonal and the live operating point.

    The operating point is the curve point whose threshold interval ``[t_lo, t_hi)`` (see
    :func:`threshold_intervals`) holds the ``threshold`` param, selected in Vega with
    :data:`OPERATING_POINT_FILTER`. It is exact at every kept point's threshold; between
    two kept points (``roc_points`` drops points inside straight segments and downsamples)
    it stays on the kept point at or below T.

    Parameters
    ----------
    points : dict
        ``fpr``, ``tpr``, ``threshold`` arrays (``avpviz.threshold.roc_points``).
    threshold : float
        Initial value of the ``threshold`` param [-].
    title : str, optional
    width, height : int
        Plot size [px] (square by default).

    Returns
    -------
    alt.LayerChart
    """
    pts = _points(points, ("fpr", "tpr", "threshold"), "points")
    threshold = _number(threshold, "threshold")
    diagonal = (
        alt.Chart(pd.DataFrame({"fpr": [0.0, 1.0], "tpr": [0.0, 1.0]}))
        .mark_line(color=PALETTE["grey"], strokeDash=[4, 4])
        .encode(x="fpr:Q", y="tpr:Q")
    )
    unit = alt.Scale(domain=[0, 1])
    chart = _curve_chart(
        pts,
        "fpr",
        "tpr",
        "False-positive rate [-]",
        "True-positive rate [-]",
        threshold,
        width,
        height,
        [diagonal],
        x_scale=unit,
        y_scale=unit,
        label="'FPR ' + format(datum.fpr, '.3f') + ', TPR ' + format(datum.tpr, '.3f')",
        corner="bottom-right",
    )
    return _titled(chart, title)


def pr_chart(
    points: Mapping[str, Any],
    threshold: float = 0.5,
    prevalence: float | None = None,
    title: str | None = None,
    width: int = HEIGHT + 60,
    height: int = HEIGHT + 60,
) -> alt.LayerChart:
    """Precision-recall curve with the live operating point (as :func:`roc_chart`).

    Parameters
    ----------
    points : dict
        ``recall``, ``precision``, ``threshold`` arrays (``avpviz.threshold.pr_points``).
    threshold : float
        Initial value of the ``threshold`` param [-].
    prevalence : float, optional
        Attack share n_attack / n [-]: the precision of a random detector, drawn as a
        dashed reference line.
    title : str, optional
    width, height : int
        Plot size [px].

    Returns
    -------
    alt.LayerChart

    Notes
    -----
    ``pr_points`` leaves out the flag-none threshold (precision 0/0), so for T at or above
    the highest score the marker stays on the last point.
    """
    pts = _points(points, ("recall", "precision", "threshold"), "points")
    threshold = _number(threshold, "threshold")
    extra = []
    if prevalence is not None:
        p = _number(prevalence, "prevalence")
        extra.append(
            alt.Chart(pd.DataFrame({"precision": [p]}))
            .mark_rule(color=PALETTE["grey"], strokeDash=[4, 4])
            .encode(y="precision:Q")
        )
    unit = alt.Scale(domain=[0, 1])
    chart = _curve_chart(
        pts,
        "recall",
        "precision",
        "Recall [-]",
        "Precision [-]",
        threshold,
        width,
        height,
        extra,
        x_scale=unit,
        y_scale=unit,
        label="'recall ' + format(datum.recall, '.3f') + ', precision ' + "
        "format(datum.precision, '.3f')",
        corner="bottom-left",
    )
    return _titled(chart, title)


_CURVE_KINDS = {
    # kind: (x key, y key, x title, y title, x name, y name)
    "roc": ("fpr", "tpr", "False-positive rate [-]", "True-positive rate [-]", "FPR", "TPR"),
    "pr": ("recall", "precision", "Recall [-]", "Precision [-]", "recall", "precision"),
}


@memoized
def operating_curves(
    kind: str,
    curves: Mapping[str, Mapping[str, Any]],
    operating_points: Sequence[tuple[float, float]],
    threshold: float = 0.5,
    title: str | None = None,
    width: int = HEIGHT + 60,
    height: int = HEIGHT + 60,
) -> alt.LayerChart:
    """ROC or PR curves of one or more models, each with its operating point at T.

    The marker of model ``i`` sits at the params ``op{i}_x`` and ``op{i}_y``, which
    the caller sets from the exact confusion counts at T (the same numbers as the
    text readout), so the marker agrees with the readout at every T, including
    T = 0, T = 1 and between downsampled curve points. A negative ``op{i}_y``
    means undefined (precision when nothing is flagged): the marker is hidden
    and the label says so.

    Parameters
    ----------
    kind : {"roc", "pr"}
    curves : dict
        Model name -> points (``avpviz.threshold.roc_points`` or ``pr_points``).
    operating_points : sequence of (float, float)
        Initial (x, y) of each model's operating point [-], in the order of ``curves``.
    threshold : float
        Initial value of the ``threshold`` param [-].
    title : str, optional
    width, height : int
        Plot size [px].

    Returns
    -------
    alt.LayerChart
    """
    if kind not in _CURVE_KINDS:
        raise AVPDataError(f"kind must be one of {sorted(_CURVE_KINDS)}; got {kind!r}")
    if not curves:
        raise AVPDataError("operating_curves needs at least one curve")
    if len(operating_points) != len(curves):
        raise AVPDataError(
            f"operating_points has {len(operating_points)} entries for {len(curves)} curves"
        )
    x, y, x_title, y_title, x_name, y_name = _CURVE_KINDS[kind]
    threshold = _number(threshold, "threshold")
    names = list(curves)
    frames = []
    for name, points in curves.items():
        pts = _points(points, (x, y), f"curves[{name!r}]")
        frames.append(
            pd.DataFrame({"model": name, "i": np.arange(len(pts[x])), x: pts[x], y: pts[y]})
        )
    data = pd.concat(frames, ignore_index=True)
    colours = [PALETTE["normal"], PALETTE["attack"], *_OTHER_COLOURS][: len(names)]
    colour = alt.Color(
        "model:N",
        title="Model",
        scale=alt.Scale(domain=names, range=colours),
        sort=names,
        legend=alt.Legend(orient="bottom", symbolType="stroke", symbolStrokeWidth=3),
    )
    unit = alt.Scale(domain=[0, 1])
    enc_x = alt.X(f"{x}:Q", title=x_title, scale=unit)
    enc_y = alt.Y(f"{y}:Q", title=y_title, scale=unit)
    layers: list[Any] = []
    if kind == "roc":
        layers.append(
            alt.Chart(pd.DataFrame({x: [0.0, 1.0], y: [0.0, 1.0]}))
            .mark_line(color=PALETTE["grey"], strokeDash=[4, 4])
            .encode(x=enc_x, y=enc_y)
        )
    layers.append(
        _chart(data, "curve points")
        .mark_line(strokeWidth=2)
        .encode(x=enc_x, y=enc_y, color=colour, order="i:Q", detail="model:N")
    )
    params = [_param("threshold", threshold)]
    one = pd.DataFrame({"a": [0]})
    labels = []
    for i, (name, (ox, oy)) in enumerate(zip(names, operating_points, strict=True)):
        px, py = f"op{i}_x", f"op{i}_y"
        params += [_param(px, _number(ox, px)), _param(py, _number(oy, py))]
        point = (
            alt.Chart(one)
            .transform_calculate(**{x: px, y: py, "model": repr(str(name))})
            .transform_filter(f"datum.{y} >= 0")
            .mark_point(filled=True, size=120, stroke=PALETTE["black"], strokeWidth=1, opacity=1)
            .encode(x=enc_x, y=enc_y, color=colour)
        )
        layers.append(point)
        labels.append(
            f"{py} >= 0 ? '{x_name} ' + format({px}, '.3f') + ', {y_name} ' + "
            f"format({py}, '.3f') : '{x_name} ' + format({px}, '.3f') + ', {y_name} undefined "
            f"(nothing flagged)'"
        )
    # One line per model in the corner the curves leave empty (ROC: bottom right).
    corner_y = (lambda j: height - 4 - 14 * (len(names) - 1 - j)) if kind == "roc" else None
    for j, (name, label) in enumerate(zip(names, labels, strict=True)):
        short = str(name) if len(names) > 1 else ""
        text = (
            alt.Chart(one)
            .transform_calculate(
                label=("'" + short.replace("'", "") + ": ' + " if short else "")
                + ("'T = ' + format(threshold, '.3f') + ': ' + " if j == 0 else "")
                + f"({label})"
            )
            .mark_text(align="right" if kind == "roc" else "left", baseline="bottom", fontSize=11)
            .encode(
                x=alt.value(width - 4 if kind == "roc" else 4),
                y=alt.value(corner_y(j) if corner_y else height - 4 - 14 * (len(names) - 1 - j)),
                text="label:N",
            )
        )
        layers.append(text)
    layers[-1] = layers[-1].add_params(*params)
    chart = alt.layer(*layers).properties(**_size(width, height))
    return _titled(chart, title)


def bands_from_fold_bands(
    fb: Mapping[str, Any], metrics: Sequence[str] = ("fpr", "fnr")
) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Arguments of :func:`rates_vs_threshold` from ``avpviz.threshold.fold_bands`` output.

    The median is the row of the quantile nearest 0.5, the band the first and last rows
    (10 % and 90 % by default).

    Returns
    -------
    grid, rates, bands
    """
    for key in ("threshold", "quantiles", *metrics):
        if key not in fb:
            raise AVPDataError(f"fold bands need key {key!r}")
    q = np.asarray(fb["quantiles"], dtype=np.float64)
    mid = int(np.argmin(np.abs(q - 0.5)))
    grid = np.asarray(fb["threshold"], dtype=np.float64)
    rates = {m: np.asarray(fb[m])[mid] for m in metrics}
    bands = {m: (np.asarray(fb[m])[0], np.asarray(fb[m])[-1]) for m in metrics}
    return grid, rates, bands


@memoized
def rates_vs_threshold(
    grid: Any,
    rates: Mapping[str, Any],
    bands: Mapping[str, tuple[Any, Any]] | None = None,
    threshold: float = 0.5,
    title: str | None = None,
    width: int = WIDTH,
    height: int = HEIGHT,
    x_title: str = THRESHOLD_TITLE,
    line_label: str = "Median",
) -> alt.LayerChart:
    """Rates against the threshold as lines, with shaded bands and the threshold rule.

    Parameters
    ----------
    grid : array-like, shape (g,)
        Thresholds T [-].
    rates : dict
        Rate name -> array (g,) drawn as lines (e.g. ``"fpr"``, ``"fnr"``; names of
        ``avpviz.threshold.RATE_NAMES`` get readable labels, FP rate blue, FN rate vermillion).
    bands : dict, optional
        Rate name -> (lower, upper) arrays (g,), drawn as shaded bands (e.g. the 10-90 %
        spread across folds).
    threshold : float
        Initial value of the ``threshold`` param [-].
    line_label : str
        What the lines are, for the tooltip (the median across folds of
        :func:`bands_from_fold_bands`, or e.g. "All folds pooled").

    Returns
    -------
    alt.LayerChart
    """
    g = _array(grid, "grid")
    if len(g) == 0 or not rates:
        raise AVPDataError("rates_vs_threshold needs a non-empty grid and at least one rate")
    threshold = _number(threshold, "threshold")
    bands = bands or {}
    unknown = [k for k in bands if k not in rates]
    if unknown:
        raise AVPDataError(f"bands given for {unknown} which are not in rates {list(rates)}")
    names, frames = [], []
    for name, values in rates.items():
        label = RATE_LABELS.get(name, str(name))
        names.append(label)
        frame = {"rate": label, "T": g, "value": _array(values, f"rates[{name!r}]", len(g))}
        if name in bands:
            try:
                lo, hi = bands[name]
            except (TypeError, ValueError):
                raise AVPDataError(f"bands[{name!r}] must be a pair (lower, upper)") from None
            frame["lo"] = _array(lo, f"bands[{name!r}][0]", len(g))
            frame["hi"] = _array(hi, f"bands[{name!r}][1]", len(g))
        else:
            frame["lo"] = frame["hi"] = np.full(len(g), np.nan)
        frames.append(pd.DataFrame(frame))
    data = pd.concat(frames, ignore_index=True)
    others = iter(_OTHER_COLOURS * 2)
    colours = [_RATE_COLOURS.get(k) or next(others) for k in rates]
    colour = alt.Color(
        "rate:N",
        title="Rate",
        scale=alt.Scale(domain=names, range=colours),
        sort=names,
        legend=alt.Legend(
            symbolType="stroke", symbolStrokeWidth=3, symbolOpacity=1, orient="bottom"
        ),
    )
    # A fixed domain (the grid, and T's initial value): left to Vega, the domain would
    # take in the rule's T, so every move of T would re-scale and redraw every line.
    x_domain = [min(float(g.min()), threshold), max(float(g.max()), threshold)]
    x = alt.X("T:Q", title=x_title, scale=alt.Scale(domain=x_domain, clamp=True))
    base = _chart(data, "rates_vs_threshold")
    layers: list[Any] = []
    if bands:
        layers.append(
            base.transform_filter("isValid(datum.lo) && isValid(datum.hi)")
            .mark_area(opacity=0.2)
            .encode(x=x, y="lo:Q", y2="hi:Q", color=colour)
        )
    layers.append(
        base.mark_line(strokeWidth=2).encode(
            x=x,
            y=alt.Y("value:Q", title=RATE_TITLE, scale=alt.Scale(domain=[0, 1])),
            color=colour,
            tooltip=[
                alt.Tooltip("rate:N"),
                alt.Tooltip("T:Q", format=".3f"),
                alt.Tooltip("value:Q", title=line_label, format=".3f"),
                alt.Tooltip("lo:Q", title="10 %", format=".3f"),
                alt.Tooltip("hi:Q", title="90 %", format=".3f"),
            ],
        )
    )
    layers.append(_threshold_rule(threshold))
    chart = alt.layer(*layers).properties(**_size(width, height))
    return _titled(chart, title)


# --------------------------------------------------------------------------- dynamics


@memoized
def dynamics_chart(
    frame: pd.DataFrame,
    signal: str = "v_y",
    residual: bool = True,
    title: str | None = None,
    width: int = WIDTH,
    height: int = HEIGHT,
    max_points: int = 1500,
) -> alt.LayerChart | alt.VConcatChart:
    """Measured vs model-estimated (vs true, dashed) lateral velocity or yaw rate.

    Parameters
    ----------
    frame : DataFrame
        Column ``t`` [s] or ``index`` (sample number) for the x axis, and ``measured``,
        ``estimated`` and optionally ``true`` (simulated data) in the signal's unit.
    signal : {"v_y", "r"}
        Lateral velocity [m/s] or yaw rate [rad/s] (axis titles).
    residual : bool
        Add a panel below with the residual ``estimated - measured``.
    title : str, optional
    width, height : int
        Size of the main plot [px]; the residual panel is ``height // 2`` high.
    max_points : int
        Longer ranges are reduced with :func:`downsample` (``keep="minmax"`` on the
        measured signal), so the envelope and spikes of the measurement stay visible.

    Returns
    -------
    alt.LayerChart, or alt.VConcatChart with the residual panel.
    """
    if signal not in SIGNALS:
        raise AVPDataError(f"signal must be one of {sorted(SIGNALS)}; got {signal!r}")
    if not isinstance(frame, pd.DataFrame):
        raise AVPDataError(f"frame must be a pandas DataFrame; got {type(frame).__name__}")
    if "t" in frame.columns:
        xcol, x_title = "t", TIME_TITLE
    elif "index" in frame.columns:
        xcol, x_title = "index", "Sample number [-]"
    else:
        raise AVPDataError("frame needs a 't' [s] or 'index' column for the x axis")
    missing = [c for c in ("measured", "estimated") if c not in frame.columns]
    if missing:
        raise AVPDataError(f"frame needs columns 'measured' and 'estimated'; missing {missing}")
    if len(frame) == 0:
        raise AVPDataError("frame is empty")
    cols = ["measured", "estimated"] + (["true"] if "true" in frame.columns else [])
    arrays = downsample(
        frame[xcol].to_numpy(),
        *(frame[c].to_numpy() for c in cols),
        max_points=max(int(max_points), 4),
        keep="minmax",
    )
    name, unit = SIGNALS[signal]
    labels = {"measured": "Measured", "estimated": "Estimated (model)", "true": "True (simulated)"}
    wide = pd.DataFrame({"x": arrays[0], **dict(zip(cols, arrays[1:], strict=True))})
    long = pd.concat(
        [pd.DataFrame({"x": wide["x"], "series": labels[c], "value": wide[c]}) for c in cols],
        ignore_index=True,
    )
    domain = [labels[c] for c in cols]
    colours = {
        "measured": PALETTE["normal"],
        "estimated": PALETTE["orange"],
        "true": PALETTE["true"],
    }
    dashes = {"measured": [1, 0], "estimated": [1, 0], "true": [5, 3]}
    x = alt.X("x:Q", title=x_title, scale=alt.Scale(nice=False, zero=False))
    main = (
        _chart(long, "dynamics_chart")
        .mark_line(strokeWidth=1.8)
        .encode(
            x=x,
            y=alt.Y("value:Q", title=f"{name} [{unit}]", scale=alt.Scale(zero=False)),
            color=alt.Color(
                "series:N",
                title=name,
                sort=domain,
                scale=alt.Scale(domain=domain, range=[colours[c] for c in cols]),
            ),
            strokeDash=alt.StrokeDash(
                "series:N",
                sort=domain,
                title=name,  # same field and title as colour: one merged legend
                scale=alt.Scale(domain=domain, range=[dashes[c] for c in cols]),
            ),
        )
        .properties(**_size(width, height))
    )
    if not residual:
        return _titled(main, title)
    res = pd.DataFrame({"x": wide["x"], "residual": wide["estimated"] - wide["measured"]})
    zero = alt.Chart(pd.DataFrame({"y": [0.0]})).mark_rule(color=PALETTE["grey"]).encode(y="y:Q")
    lower = alt.layer(
        zero,
        _chart(res, "dynamics residual")
        .mark_line(color=PALETTE["black"], strokeWidth=1)
        .encode(x=x, y=alt.Y("residual:Q", title=f"Est. − meas. [{unit}]")),
    ).properties(**_size(width, max(height // 2, 10)))
    chart = alt.vconcat(main, lower, spacing=8).resolve_scale(x="shared")
    return _titled(chart, title)


# --------------------------------------------------------------------------- replay


@memoized
def replay_chart(  # long: one layered spec (score, threshold, alarms, laser bands, cursor) read top to bottom
    t: Any,
    score: Any,
    alarms: Any = None,
    laser_intervals: Sequence[tuple[float, float]] | None = None,
    threshold: float = 0.5,
    cursor: float | None = None,
    title: str | None = None,
    width: int = WIDTH + 180,
    height: int = HEIGHT,
    max_points: int = 2000,
    score_title: str = SCORE_TITLE,
) -> alt.LayerChart:
    """One run's score over time with threshold, alarms, laser-on intervals and a cursor.

    Parameters
    ----------
    t : array-like, shape (n,)
        Time [s], non-decreasing.
    score : array-like, shape (n,)
        Detector score [-].
    alarms : array-like of 0/1, shape (n,), optional
        Fixed alarm flags (e.g. after a k-of-n rule), drawn as ticks. When ``None`` the ticks
        are ``score > threshold`` computed in Vega, so they follow the ``threshold`` param.
    laser_intervals : sequence of (start, end) [s], optional
        Laser-on episodes (simulated ground truth), shaded.
    threshold : float
        Initial value of the ``threshold`` param [-].
    cursor : float, optional
        Initial value of the ``cursor`` param [s] (default ``t[0]``), a vertical rule the
        UI's ``Play`` widget moves.
    max_points : int
        Long runs are reduced with :func:`downsample` (``keep="max"``): bucket maxima of the
        score and of the alarms, so spikes and alarms stay visible.

    Returns
    -------
    alt.LayerChart
    """
    tt = _array(t, "t")
    n = len(tt)
    if n == 0:
        raise AVPDataError("t is empty")
    s = _array(score, "score", n)
    threshold = _number(threshold, "threshold")
    cursor = float(tt[0]) if cursor is None else _number(cursor, "cursor")
    if alarms is not None:
        a = _array(alarms, "alarms", n)
        if not np.all((a == 0) | (a == 1)):
            raise AVPDataError("alarms must be 0 or 1")
        td, sd, ad = downsample(tt, s, a, max_points=max_points)
    else:
        td, sd = downsample(tt, s, max_points=max_points)
        ad = None
    data = pd.DataFrame({"t": td, "score": sd})
    # One explicit time scale for every layer: a rect layer alone would pull in zero.
    xs = alt.Scale(domain=[float(tt[0]), float(tt[-1])], zero=False, nice=False)
    x = alt.X("t:Q", title=TIME_TITLE, scale=xs)
    in_unit = bool(np.nanmin(s) >= 0 and np.nanmax(s) <= 1)
    y = alt.Y(
        "score:Q", title=score_title, scale=alt.Scale(domain=[0, 1]) if in_unit else alt.Undefined
    )
    legend_domain = ["Score", "Alarm", "Laser on"]
    legend_range = [PALETTE["normal"], PALETTE["attack"], PALETTE["grey"]]
    colour = alt.Color(
        "what:N",
        title="",
        scale=alt.Scale(domain=legend_domain, range=legend_range),
        legend=alt.Legend(symbolType="square", symbolOpacity=1, orient="bottom"),
    )
    layers: list[Any] = []
    if laser_intervals is not None and len(laser_intervals):
        try:
            iv = np.asarray(laser_intervals, dtype=np.float64).reshape(-1, 2)
        except (TypeError, ValueError):
            raise AVPDataError("laser_intervals must be (start, end) pairs [s]") from None
        if np.any(iv[:, 1] < iv[:, 0]):
            raise AVPDataError("laser_intervals need start <= end")
        laser = pd.DataFrame({"t0": iv[:, 0], "t1": iv[:, 1], "what": "Laser on"})
        layers.append(
            _chart(laser, "laser intervals")
            .mark_rect(opacity=0.3)
            .encode(x=alt.X("t0:Q", scale=xs, title=TIME_TITLE), x2="t1:Q", color=colour)
        )
    base = _chart(data, "replay_chart")
    layers.append(
        base.transform_calculate(what="'Score'")
        .mark_line(strokeWidth=1.2)
        .encode(
            x=x,
            y=y,
            color=colour,
            tooltip=[alt.Tooltip("t:Q", format=".2f"), alt.Tooltip("score:Q", format=".3f")],
        )
    )
    tick: dict[str, Any] = dict(thickness=1.5, size=10, orient="vertical")
    if ad is None:
        ticks = base.transform_filter("datum.score > threshold")
    else:
        ticks = _chart(pd.DataFrame({"t": td[ad > 0]}), "alarm ticks")
    layers.append(
        ticks.transform_calculate(what="'Alarm'")
        .mark_tick(**tick)
        .encode(x=alt.X("t:Q", scale=xs), y=alt.value(height - 5), color=colour)
    )
    layers.append(_threshold_rule(threshold, orient="horizontal", label_x=width))
    cur = alt.Chart(pd.DataFrame({"a": [0]})).transform_calculate(
        tc="cursor", label="'t = ' + format(cursor, '.2f') + ' s'"
    )
    layers.append(
        cur.mark_rule(color=PALETTE["true"], strokeWidth=2)
        .encode(x=alt.X("tc:Q", scale=xs))
        .add_params(_param("cursor", cursor))
    )
    layers.append(
        cur.mark_text(align="left", baseline="top", dx=4, dy=2, color=PALETTE["true"]).encode(
            x=alt.X("tc:Q", scale=xs), y=alt.value(0), text="label:N"
        )
    )
    chart = alt.layer(*layers).properties(**_size(width, height))
    return _titled(chart, title)


# --------------------------------------------------------------------------- train panel


@memoized
def metric_bars(
    summary: Mapping[str, Mapping[str, Mapping[str, float]]],
    metric: str = "f1",
    title: str | None = None,
    width: int = WIDTH,
    height: int | None = None,
) -> alt.LayerChart:
    """Mean of one metric per model as horizontal bars with +-1 std error bars.

    Parameters
    ----------
    summary : dict
        model -> metric -> {"mean": float, "std": float} (cross-validation summary); models
        keep the given order (e.g. the paper's Table III order).
    metric : str
        Which metric to show.
    height : int, optional
        Default 28 px per model.

    Returns
    -------
    alt.LayerChart
    """
    if not summary:
        raise AVPDataError("summary is empty; train at least one model")
    rows = []
    for model, metrics in summary.items():
        if metric not in metrics:
            raise AVPDataError(f"summary for model {model!r} has no metric {metric!r}")
        m = metrics[metric]
        if "mean" not in m:
            raise AVPDataError(f"summary[{model!r}][{metric!r}] needs a 'mean'")
        mean = float(m["mean"])
        std = float(m.get("std", math.nan))
        rows.append(
            {"model": str(model), "mean": mean, "std": std, "lo": mean - std, "hi": mean + std}
        )
    data = pd.DataFrame(rows)
    data["label"] = [
        f"{r.mean:.3f}" + ("" if math.isnan(r.std) else f" ± {r.std:.3f}")
        for r in data.itertuples()
    ]
    models = list(data["model"])
    label = METRIC_LABELS.get(metric, metric)
    unit_range = bool(np.nanmin(data["mean"]) >= 0 and np.nanmax(data["mean"]) <= 1)
    x = alt.X(
        "mean:Q",
        title=f"{label} [-]",
        scale=alt.Scale(domain=[0, 1]) if unit_range else alt.Undefined,
    )
    y = alt.Y("model:N", title="Model", sort=models)
    base = _chart(data, "metric_bars")
    bars = base.mark_bar(color=PALETTE["normal"], opacity=0.85).encode(
        x=x, y=y, tooltip=["model:N", alt.Tooltip("label:N", title=label)]
    )
    err = (
        base.transform_filter("isValid(datum.std) && isFinite(datum.std)")
        .mark_rule(color=PALETTE["black"], strokeWidth=1.5)
        .encode(x="lo:Q", x2="hi:Q", y=y)
    )
    text = (
        base.mark_text(align="left", dx=4, fontSize=10)
        .encode(x=alt.X("hi:Q"), y=y, text="label:N")
        .transform_calculate(hi="isValid(datum.std) && isFinite(datum.std) ? datum.hi : datum.mean")
    )
    h = height if height is not None else 28 * len(models)
    chart = alt.layer(bars, err, text).properties(**_size(width, max(h, 10)))
    return _titled(chart, title)


# --------------------------------------------------------------------------- export


def _vl_version() -> str | None:
    import vl_convert as vlc

    v = ".".join(alt.SCHEMA_VERSION.lstrip("v").split(".")[:2])
    return v if v in vlc.get_vegalite_versions() else None


def to_png(chart: Any, path: str | Path | None = None, scale: float = 2) -> bytes:
    """Render a chart to PNG with vl-convert (offline; no URL is fetched).

    Parameters
    ----------
    chart : alt.TopLevelMixin
    path : str or Path, optional
        Also write the bytes there.
    scale : float
        Pixel ratio (2 = sharp on high-DPI screens and in slides).

    Returns
    -------
    bytes
        The PNG file (starts with ``b"\\x89PNG"``).
    """
    import vl_convert as vlc

    scale = _number(scale, "scale")
    if scale <= 0:
        raise AVPDataError(f"scale must be > 0; got {scale}")
    png = vlc.vegalite_to_png(
        _export_spec(chart), vl_version=_vl_version(), scale=scale, allowed_base_urls=[]
    )
    if path is not None:
        Path(path).write_bytes(png)
    return png


def to_svg(chart: Any, path: str | Path | None = None) -> str:
    """Render a chart to SVG text with vl-convert (offline); optionally write it to ``path``.

    A chart of :func:`memoized` is rendered once (the export's SVG and the report's are the
    same chart); its SVG is kept with it.
    """
    import vl_convert as vlc

    svg = chart.__dict__.get("_avp_svg")
    if svg is None:
        svg = vlc.vegalite_to_svg(
            _export_spec(chart), vl_version=_vl_version(), allowed_base_urls=[]
        )
        if "_avp_memo" in chart.__dict__:
            object.__setattr__(chart, "_avp_svg", svg)
    if path is not None:
        Path(path).write_text(svg, encoding="utf-8")
    return svg


def _export_spec(chart: Any) -> dict:
    """``chart.to_dict()``, validated as an export's must be; built once for a chart of
    :func:`memoized` (an export renders each chart as SVG and as PNG).

    Callers must not change the returned dict (vl-convert reads it).
    """
    spec = chart.__dict__.get("_avp_export_spec")
    if spec is None:
        spec = chart.to_dict()
        if "_avp_memo" in chart.__dict__:
            object.__setattr__(chart, "_avp_export_spec", spec)
    return spec


# --------------------------------------------------------------------------- free run


@memoized
def free_run_chart(
    frame: pd.DataFrame,
    signal: str = "v_y",
    limit: float | None = None,
    title: str | None = None,
    width: int = WIDTH,
    height: int = HEIGHT,
    max_points: int = 1500,
) -> alt.LayerChart:
    """Measured signal beside the models integrated on their own (free runs).

    Parameters
    ----------
    frame : DataFrame
        ``t`` [s], ``measured`` and one column per free run (e.g. ``"paper"``,
        ``"textbook"``), in the signal's unit.
    signal : {"v_y", "r"}
    limit : float, optional
        Values are clipped to ``[-limit, limit]`` for display (a diverging run
        would flatten everything else); the caller says so in its text.
    title : str, optional
    width, height, max_points : int

    Returns
    -------
    alt.LayerChart
    """
    if signal not in SIGNALS:
        raise AVPDataError(f"signal must be one of {sorted(SIGNALS)}; got {signal!r}")
    if not isinstance(frame, pd.DataFrame) or "t" not in frame or "measured" not in frame:
        raise AVPDataError("frame needs columns 't' [s] and 'measured'")
    runs = [c for c in frame.columns if c not in ("t", "measured")]
    if not runs or len(frame) == 0:
        raise AVPDataError("frame needs at least one free-run column and one row")
    cols = ["measured", *runs]
    arrays = downsample(
        frame["t"].to_numpy(),
        *(frame[c].to_numpy(dtype=float) for c in cols),
        max_points=max(int(max_points), 4),
        keep="minmax",
    )
    name, unit = SIGNALS[signal]
    labels = {"measured": "Measured", **{c: f"Free run, {c}" for c in runs}}
    parts = []
    for c, v in zip(cols, arrays[1:], strict=True):
        v = np.clip(v, -limit, limit) if limit is not None else v
        parts.append(pd.DataFrame({"x": arrays[0], "series": labels[c], "value": v}))
    long = pd.concat(parts, ignore_index=True)
    domain = [labels[c] for c in cols]
    colours = [PALETTE["normal"], PALETTE["attack"], PALETTE["true"], PALETTE["orange"]]
    chart = (
        _chart(long, "free_run_chart")
        .mark_line(strokeWidth=1.6)
        .encode(
            x=alt.X("x:Q", title=TIME_TITLE, scale=alt.Scale(nice=False, zero=False)),
            y=alt.Y("value:Q", title=f"{name} [{unit}]"),
            color=alt.Color(
                "series:N",
                title=name,
                sort=domain,
                scale=alt.Scale(domain=domain, range=colours[: len(domain)]),
                legend=alt.Legend(labelLimit=0, titleLimit=0),
            ),
        )
        .properties(**_size(width, height))
    )
    return _titled(chart, title)


@memoized
def sensed_free_run_chart(
    runs: pd.DataFrame,
    models: Sequence[str] | None = None,
    seconds: float = 40.0,
    limit: float | None = None,
    title: str | None = None,
    width: int = 2 * WIDTH,
    height: int = HEIGHT,
    max_rows: int = 4000,
) -> alt.Chart:
    """Free runs of the models over a sensed log's measured yaw rate (held-out windows).

    Parameters
    ----------
    runs : DataFrame
        :attr:`avpviz.fit.FitResult.free_runs`: ``t`` [s], ``r`` (measured
        yaw rate [rad/s]), ``window`` (each free run restarts from the measured
        state at its window's start) and one column per model.
    models : sequence of str, optional
        Model columns drawn (default: every column but ``t``, ``r``, ``window``).
    seconds : float
        Span drawn from the start of the held-out part [s].
    limit : float, optional
        Clip to ``[-limit, limit]`` [rad/s] (default 3 x the largest measured
        ``|r|``), so a diverging model does not flatten the others.
    width, height : int
    max_rows : int
        Most rows embedded (every ``k``-th sample is kept; below :data:`MAX_ROWS`).

    Returns
    -------
    alt.Chart
        Lines in long form (``t``, ``value``, ``series``, ``window``), one line
        per series and window.
    """
    need = {"t", "r", "window"}
    if not isinstance(runs, pd.DataFrame) or not need <= set(runs.columns) or len(runs) == 0:
        raise AVPDataError("runs need columns t [s], r [rad/s], window and at least one row")
    models = [c for c in runs.columns if c not in need] if models is None else list(models)
    missing = [m for m in models if m not in runs]
    if missing or not models:
        raise AVPDataError(f"runs have no model column {missing or '(none given)'}")
    part = runs[runs["t"] <= runs["t"].iloc[0] + _number(seconds, "seconds")]
    series = ["measured", *models]
    per_series = max(int(max_rows) // len(series), 2)
    step = max(1, int(np.ceil(len(part) / per_series)))
    part = part.iloc[::step]
    measured = part["r"].to_numpy(float)
    if limit is None:
        peak = float(np.nanmax(np.abs(measured))) if np.isfinite(measured).any() else 1.0
        limit = 3.0 * max(peak, 1e-3)
    frames = []
    for name in series:
        v = part["r" if name == "measured" else name].to_numpy(float)
        frames.append(
            pd.DataFrame(
                {
                    "t": part["t"].to_numpy(float),
                    "value": np.clip(v, -limit, limit),
                    "series": name,
                    "window": part["window"].to_numpy(),
                }
            )
        )
    long = pd.concat(frames, ignore_index=True)
    check_rows(long, "sensed_free_run_chart", max_rows=MAX_ROWS)
    colours = [PALETTE["black"], PALETTE["normal"], PALETTE["attack"], PALETTE["true"],
               PALETTE["orange"], PALETTE["grey"]]  # fmt: skip
    chart = (
        _chart(long, "sensed_free_run_chart")
        .mark_line(strokeWidth=1.4)
        .encode(
            x=alt.X("t:Q", title=TIME_TITLE, scale=alt.Scale(nice=False, zero=False)),
            y=alt.Y("value:Q", title="Yaw rate [rad/s]"),
            color=alt.Color(
                "series:N",
                title="Yaw rate",
                sort=series,
                scale=alt.Scale(domain=series, range=colours[: len(series)]),
                legend=alt.Legend(labelLimit=0, titleLimit=0),
            ),
            detail="window:N",
        )
        .properties(**_size(width, height))
    )
    return _titled(chart, title)


def threshold_charts(
    views: Sequence[Any], names: Sequence[str], threshold: float, margin: tuple[float, float]
) -> list[Any]:
    """The Threshold panel's four charts: histogram, rates, ROC and PR, drawn at ``threshold``.

    Parameters
    ----------
    views : sequence of avpviz.threshold.ThresholdView
        The shown model first (its histogram and rates), then a compared one.
    names : sequence of str
        The models' names in the ROC and PR legends.
    threshold : float
        Initial T [score units] (the ``threshold`` param of every chart).
    margin : (float, float)
        Initial detection margin [lo, hi] of the histogram [score units].
    """
    from avpviz.threshold import operating_xy

    v = views[0]
    # Lines: all out-of-fold samples pooled, as in the readout; bands: 10-90 % across
    # folds. (The fold median can sit far from the pooled rate: under blocked CV a
    # model may flag every sample of some folds and few of others.)
    grid = v.bands["threshold"]
    pooled = v.sweep.at_many(grid)
    bands = {name: (v.bands[name][0], v.bands[name][2]) for name in ("fpr", "fnr")}
    lines = {name: pooled[name] for name in ("fpr", "fnr")}
    ops = [operating_xy(w.sweep.at(threshold)) for w in views]
    curves = [
        operating_curves(
            kind,
            {n: getattr(w, kind) for n, w in zip(names, views, strict=True)},
            [o[kind] for o in ops],
            threshold=threshold,
        )
        for kind in ("roc", "pr")
    ]
    return [
        score_histogram(v.hist, threshold=threshold, margin=margin, log_y=True),
        rates_vs_threshold(grid, lines, bands, threshold=threshold, line_label="All folds pooled"),
        *curves,
    ]


def importance_data(importance: Mapping[str, Mapping[str, float] | None]) -> pd.DataFrame:
    """Rows ``model, feature, drop`` of the permutation importances that exist, largest first.

    Parameters
    ----------
    importance : dict
        model -> feature -> mean drop in ROC AUC [-] (:func:`avpviz.evaluate.mean_importance`;
        None for a model computed without it, left out).
    """
    rows = [
        {"model": str(m), "feature": str(f), "drop": float(v)}
        for m, per in importance.items()
        if per
        for f, v in per.items()
    ]
    if not rows:
        raise AVPDataError("no permutation importance in these results; train the models again")
    data = pd.DataFrame(rows)
    order = data.groupby("feature")["drop"].apply(lambda v: v.abs().max()).sort_values()
    data["rank"] = data["feature"].map({f: i for i, f in enumerate(order.index[::-1])})
    return data.sort_values(["rank", "model"]).reset_index(drop=True)


@memoized
def importance_bars(
    importance: Mapping[str, Mapping[str, float] | None], width: int = WIDTH
) -> alt.Chart:
    """What each model looks at: permutation importance per feature, one bar per model.

    The drop in ROC AUC when a column is shuffled on the held-out folds; a bar
    below 0 means the model does better without that column's order (it learnt
    something that does not carry over to the held-out recordings).
    """
    data = importance_data(importance)
    features = list(dict.fromkeys(data["feature"]))
    return (
        alt.Chart(data)
        .mark_bar()
        .encode(
            y=alt.Y("feature:N", sort=features, title=None),
            x=alt.X("drop:Q", title="drop in ROC AUC when the column is shuffled (held-out folds)"),
            color=alt.Color("model:N", title="model"),
            yOffset=alt.YOffset("model:N"),
            tooltip=["model", "feature", alt.Tooltip("drop:Q", format=".3f")],
        )
        .properties(width=width, height=max(120, 14 * len(features) * data["model"].nunique()))
    )
