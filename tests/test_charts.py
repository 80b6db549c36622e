"""Chart builders: the computed Vega-Lite spec, checked without a browser (Yellowbrick style).

Only the export tests render (vl-convert, offline).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

import altair as alt
import numpy as np
import pandas as pd
import pytest

from avpviz import charts as C
from avpviz import threshold as TH
from avpviz.errors import AVPDataError

# --------------------------------------------------------------------------- fixtures/helpers


@pytest.fixture(scope="module")
def scored():
    """Fabricated labels and scores (attack scores higher), with fold ids."""
    rng = np.random.default_rng(42)
    n = 4000
    y = (rng.random(n) < 0.3).astype(int)
    s = np.where(y == 1, rng.beta(5, 2, n), rng.beta(2, 5, n))
    folds = rng.integers(0, 5, n)
    return y, s, folds


@pytest.fixture(scope="module")
def sw(scored):
    y, s, _ = scored
    return TH.sweep(y, s)


def _run(seed: int = 0, n: int = 60_000):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.002
    score = np.clip(0.2 + 0.05 * rng.standard_normal(n), 0, 1)
    on = (t > 40) & (t < 60)
    score[on] = np.clip(score[on] + 0.5, 0, 1)
    return t, score


def _dyn_frame(seed: int = 0, with_true: bool = True, n: int = 201) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    i = np.arange(5000, 5000 + n)
    true = 0.1 * np.sin(i / 20)
    frame = pd.DataFrame(
        {"index": i, "measured": true + 0.01 * rng.standard_normal(n), "estimated": 0.9 * true}
    )
    if with_true:
        frame["true"] = true
    return frame


def _summary(seed: int = 0):
    rng = np.random.default_rng(seed)
    names = ["Logistic regression", "Naive Bayes", "Decision tree", "KNN"]
    return {m: {"f1": {"mean": float(rng.random()), "std": 0.05}} for m in names}


def _threshold_charts(scored, sw, T):
    """Every builder that has the threshold param, built at T."""
    y, s, folds = scored
    grid, rates, bands = C.bands_from_fold_bands(TH.fold_bands(y, s, folds))
    t, score = _run(n=20_000)
    return {
        "histogram": C.score_histogram(TH.histograms(y, s), T, margin=(0.4, 0.6)),
        "roc": C.roc_chart(TH.roc_points(sw), T),
        "pr": C.pr_chart(TH.pr_points(sw), T, prevalence=y.mean()),
        "rates": C.rates_vs_threshold(grid, rates, bands, T),
        "replay": C.replay_chart(t, score, None, [(40, 60)], T, cursor=50.0),
    }


@pytest.fixture(scope="module")
def all_charts(scored, sw):
    """One chart of every kind (built once: building validates against the schema)."""
    charts = _threshold_charts(scored, sw, 0.5)
    charts["dynamics"] = C.dynamics_chart(_dyn_frame(), "v_y")
    charts["metric_bars"] = C.metric_bars(_summary())
    return charts


def _units(spec: dict, data: dict | None = None):
    """All unit specs (those with a mark) of a nested spec, with inherited ``data`` filled in."""
    data = spec.get("data", data)
    if "mark" in spec:
        yield {**spec, "data": data}
    for key in ("layer", "vconcat", "hconcat", "concat"):
        for sub in spec.get(key, []):
            yield from _units(sub, data)


def _params(spec: dict) -> dict:
    return {p["name"]: p.get("value") for p in spec.get("params", [])}


def _mark_type(unit: dict) -> str:
    m = unit["mark"]
    return m["type"] if isinstance(m, dict) else m


def _calculates(unit: dict) -> dict:
    return {t["as"]: t["calculate"] for t in unit.get("transform", []) if "calculate" in t}


def _filters(unit: dict) -> list:
    return [t["filter"] for t in unit.get("transform", []) if "filter" in t]


def _rows(spec: dict, unit: dict) -> list[dict]:
    return spec["datasets"][unit["data"]["name"]]


def _titles(spec: dict, channel: str, quantitative: bool = False) -> set[str]:
    out = set()
    for unit in _units(spec):
        enc = unit.get("encoding", {}).get(channel, {})
        if quantitative and enc.get("type") != "quantitative":
            continue
        if isinstance(enc, dict) and isinstance(enc.get("title"), str):
            out.add(enc["title"])
    return out


def _eval_filter(expr: str, columns: dict, threshold: float) -> np.ndarray:
    """Evaluate a conjunction of datum comparisons (Vega syntax) on numpy columns."""
    mask = np.ones(len(next(iter(columns.values()))), dtype=bool)
    for part in expr.split("&&"):
        py = re.sub(r"datum\.(\w+)", r"cols['\1']", part.strip())
        mask &= eval(py, {}, {"cols": columns, "threshold": threshold})
    return mask


def _strict_json(chart) -> dict:
    def bad(name):
        raise ValueError(f"non-JSON constant {name}")

    return json.loads(chart.to_json(), parse_constant=bad)


# --------------------------------------------------------------------------- params


@pytest.mark.parametrize("T", [0.25, 0.5, 0.8])
@pytest.mark.slow
def test_threshold_is_a_param_with_the_given_value_and_drives_a_rule(scored, sw, T):
    for name, chart in _threshold_charts(scored, sw, T).items():
        spec = chart.to_dict()
        assert _params(spec)["threshold"] == T, name
        rules = [
            u
            for u in _units(spec)
            if _mark_type(u) == "rule" and _calculates(u).get("th") == "threshold"
        ]
        if name in ("roc", "pr", "det"):  # no rule: the operating point moves instead
            assert any(C.OPERATING_POINT_FILTER in _filters(u) for u in _units(spec)), name
            continue
        assert rules, f"{name}: no rule computed from the threshold param"
        enc = rules[0]["encoding"]
        assert any(enc[c]["field"] == "th" for c in ("x", "y") if c in enc), name


def test_params_are_settable_through_jupyterchart(all_charts):
    charts = all_charts
    jc = alt.JupyterChart(charts["histogram"])
    assert (jc.params.threshold, jc.params.margin_lo, jc.params.margin_hi) == (0.5, 0.4, 0.6)
    jc.params.threshold = 0.4
    assert jc.params.threshold == 0.4
    jr = alt.JupyterChart(charts["replay"])
    assert jr.params.cursor == 50.0
    jr.params.cursor = 55.0
    assert jr.params.cursor == 55.0


def test_margin_band_reads_its_two_params(scored):
    y, s, _ = scored
    spec = C.score_histogram(TH.histograms(y, s), 0.5, margin=(0.3, 0.6)).to_dict()
    assert _params(spec) == {"threshold": 0.5, "margin_lo": 0.3, "margin_hi": 0.6}
    band = [u for u in _units(spec) if _mark_type(u) == "rect"]
    assert len(band) == 1
    assert _calculates(band[0]) == {"mlo": "margin_lo", "mhi": "margin_hi"}
    assert "margin_lo" not in _params(C.score_histogram(TH.histograms(y, s)).to_dict())


def test_replay_cursor_defaults_to_run_start_and_drives_a_rule():
    t, score = _run(n=5000)
    spec = C.replay_chart(t + 3.0, score).to_dict()
    assert _params(spec)["cursor"] == pytest.approx(3.0)
    assert any(
        _mark_type(u) == "rule" and _calculates(u).get("tc") == "cursor" for u in _units(spec)
    )


#: The params a slider move sets (avpviz.ui.threshold), one compared model included.
LIVE_PARAMS = ("threshold", "margin_lo", "margin_hi", "op0_x", "op0_y", "op1_x", "op1_y")


def _panel_charts(scored, sw, T):
    """The four charts of the threshold panel, built as the panel builds them, at T."""
    y, s, folds = scored
    fb = TH.fold_bands(y, s, folds)
    pooled = sw.at_many(fb["threshold"])
    r = sw.at(T)
    precision = r.precision if r.precision == r.precision else -1.0
    return {
        "histogram": C.score_histogram(TH.histograms(y, s), T, margin=(0.4, 0.6), log_y=True),
        "rates": C.rates_vs_threshold(
            fb["threshold"],
            {k: pooled[k] for k in ("fpr", "fnr")},
            {k: (fb[k][0], fb[k][2]) for k in ("fpr", "fnr")},
            threshold=T,
        ),
        "roc": C.operating_curves("roc", {"m": TH.roc_points(sw)}, [(r.fpr, r.tpr)], T),
        "pr": C.operating_curves("pr", {"m": TH.pr_points(sw)}, [(r.recall, precision)], T),
    }


def _live_datasets(vega: dict) -> set[str]:
    """Names of the compiled Vega datasets computed from a live param (or from one that is)."""
    data = {d["name"]: d for d in vega.get("data", [])}
    live: set[str] = set()

    def depends(name: str) -> bool:
        d = data.get(name, {})
        text = json.dumps(d.get("transform", []))
        if name in live or any(re.search(rf"\b{p}\b", text) for p in LIVE_PARAMS):
            return True
        return "source" in d and depends(d["source"])

    live.update(n for n in data if depends(n))
    return live


@pytest.mark.parametrize("name", ["histogram", "rates", "roc", "pr"])
@pytest.mark.slow
def test_no_scale_of_the_panel_charts_follows_the_threshold(scored, sw, name):
    """A move of T redraws the rule, its label and the markers, never a scale or a curve.

    A scale whose domain took in a param-driven dataset (the rates chart's x did: its rule
    at T was part of the data extent) is re-evaluated on every move, and with it every
    mark drawn on that scale.
    """
    import vl_convert as vlc

    vega = vlc.vegalite_to_vega(_panel_charts(scored, sw, 0.3)[name].to_dict())
    live = _live_datasets(vega)
    assert live, "the chart has no threshold-driven layer"
    for scale in vega["scales"]:
        refs = json.dumps(scale.get("domain"))
        assert not [n for n in live if f'"data": "{n}"' in refs], (name, scale["name"])


@pytest.mark.parametrize("name", ["histogram", "rates", "roc", "pr"])
@pytest.mark.slow
def test_moving_the_threshold_changes_only_the_threshold_marks(scored, sw, name):
    """Rendered at two T (vl-convert, no browser): only T's own marks differ."""
    import xml.etree.ElementTree as ET

    def leaf_marks(T):
        svg = C.to_svg(_panel_charts(scored, sw, T)[name])
        root = ET.fromstring(svg)
        return [
            (g.get("class"), ET.tostring(g))
            for g in root.iter("{http://www.w3.org/2000/svg}g")
            if "role-" in (g.get("class") or "") and not g.findall("{*}g")
        ]

    a, b = leaf_marks(0.3), leaf_marks(0.6)
    assert [c for c, _ in a] == [c for c, _ in b]
    changed = {ca for (ca, xa), (_, xb) in zip(a, b, strict=True) if xa != xb}
    # the rule and its label (text), the operating point (symbol) and its label
    assert changed, name
    assert all(
        "role-mark" in c and c.split()[0] in {"mark-rule", "mark-text", "mark-symbol"}
        for c in changed
    ), (name, changed)


def test_composed_charts_share_one_threshold_param(all_charts):
    charts = all_charts
    spec = alt.hconcat(charts["histogram"], charts["roc"]).to_dict()
    assert [p["name"] for p in spec["params"]].count("threshold") == 1


# --------------------------------------------------------------------------- data size


def test_check_rows_raises_value_error_above_the_limit():
    C.check_rows(pd.DataFrame({"a": np.arange(C.MAX_ROWS)}))
    with pytest.raises(AVPDataError, match="5,001 rows, above the 5,000-row limit") as err:
        C.check_rows(pd.DataFrame({"a": np.arange(C.MAX_ROWS + 1)}), "x")
    assert isinstance(err.value, ValueError)


def test_too_fine_histogram_is_refused(scored):
    y, s, _ = scored
    with pytest.raises(AVPDataError, match="score_histogram has 6,000 rows"):
        C.score_histogram(TH.histograms(y, s, bins=3000))


@pytest.mark.slow
def test_every_embedded_dataset_is_under_the_limit_and_strict_json(all_charts):
    big = C.replay_chart(*_run(n=200_000), max_points=2000)
    for name, chart in {**all_charts, "long replay": big}.items():
        spec = _strict_json(chart)  # NaN / inf would make invalid JSON
        sizes = [len(rows) for rows in spec["datasets"].values()]
        assert max(sizes) <= C.MAX_ROWS, name
    score_rows = [len(r) for r in big.to_dict()["datasets"].values()]
    assert max(score_rows) <= 2000


def test_long_dynamics_range_is_reduced():
    spec = C.dynamics_chart(_dyn_frame(n=20_000), "r", max_points=1000).to_dict()
    assert max(len(r) for r in spec["datasets"].values()) <= 3 * 1000


# --------------------------------------------------------------------------- palette, titles


def test_histogram_classes_use_okabe_ito_blue_and_vermillion(scored):
    y, s, _ = scored
    spec = C.score_histogram(TH.histograms(y, s)).to_dict()
    (bars,) = [u for u in _units(spec) if _mark_type(u) == "bar"]
    scale = bars["encoding"]["color"]["scale"]
    assert dict(zip(scale["domain"], scale["range"], strict=True)) == {
        "normal": "#0072B2",
        "attack": "#D55E00",
    }


def test_rate_colours_fp_blue_fn_vermillion_others_okabe_ito():
    grid = np.linspace(0, 1, 11)
    rates = {"fpr": 1 - grid, "fnr": grid, "f1": 0.5 + 0 * grid}
    spec = C.rates_vs_threshold(grid, rates).to_dict()
    (line,) = [u for u in _units(spec) if _mark_type(u) == "line"]
    scale = line["encoding"]["color"]["scale"]
    colours = dict(zip(scale["domain"], scale["range"], strict=True))
    assert colours["FP rate"] == "#0072B2" and colours["FN rate"] == "#D55E00"
    assert colours["F1"] in C.PALETTE.values()


def test_dynamics_true_state_is_green_and_dashed():
    spec = C.dynamics_chart(_dyn_frame(), "v_y", residual=False).to_dict()
    (line,) = [u for u in _units(spec) if _mark_type(u) == "line"]
    enc = line["encoding"]
    colour = dict(zip(enc["color"]["scale"]["domain"], enc["color"]["scale"]["range"], strict=True))
    dash = dict(
        zip(enc["strokeDash"]["scale"]["domain"], enc["strokeDash"]["scale"]["range"], strict=True)
    )
    assert colour["True (simulated)"] == "#009E73"
    assert dash["True (simulated)"] != [1, 0] and dash["Measured"] == [1, 0]
    spec = C.dynamics_chart(_dyn_frame(with_true=False), "v_y", residual=False).to_dict()
    (line,) = [u for u in _units(spec) if _mark_type(u) == "line"]
    assert "True (simulated)" not in line["encoding"]["color"]["scale"]["domain"]


def test_every_quantitative_axis_title_carries_a_unit(all_charts):
    for name, chart in all_charts.items():
        spec = chart.to_dict()
        for channel in ("x", "y"):
            titles = _titles(spec, channel, quantitative=True)
            if name == "metric_bars" and channel == "y":  # model names: categorical
                assert _titles(spec, "y") == {"Model"}
                continue
            assert titles, f"{name}: no {channel} title"
            assert all(re.search(r"\[[^\]]+\]$", t) for t in titles), (name, titles)


@pytest.mark.parametrize(
    ("build", "channel", "title"),
    [
        (lambda: C.score_histogram({"edges": [0, 0.5, 1], "normal_counts": [2, 1],
                                    "attack_counts": [0, 3]}), "x", "Attack probability [-]"),
        (lambda: C.dynamics_chart(_dyn_frame(), "r"), "y", "Yaw rate [rad/s]"),
        (lambda: C.dynamics_chart(_dyn_frame(), "v_y"), "y", "Lateral velocity [m/s]"),
        (lambda: C.dynamics_chart(_dyn_frame().rename(columns={"index": "t"})), "x", "Time [s]"),
        (lambda: C.replay_chart(*_run(n=1000)), "x", "Time [s]"),
        (lambda: C.replay_chart(*_run(n=1000)), "y", "Attack probability [-]"),
    ],
)  # fmt: skip
def test_named_axis_titles(build, channel, title):
    assert title in _titles(build().to_dict(), channel)


# --------------------------------------------------------------------------- operating point


def _op_layer(spec):
    (marker,) = [
        u for u in _units(spec) if _mark_type(u) == "point" and C.OPERATING_POINT_FILTER in
        _filters(u)
    ]  # fmt: skip
    return marker


@pytest.mark.parametrize(
    ("builder", "pointer", "x", "y"),
    [
        (C.roc_chart, TH.roc_points, "fpr", "tpr"),
        (C.pr_chart, TH.pr_points, "recall", "precision"),
    ],
)
@pytest.mark.parametrize("max_points", [50, 100_000])
def test_operating_point_filter_selects_exactly_one_point(sw, builder, pointer, x, y, max_points):
    spec = builder(pointer(sw, max_points=max_points), 0.5).to_dict()
    marker = _op_layer(spec)
    assert (marker["encoding"]["x"]["field"], marker["encoding"]["y"]["field"]) == (x, y)
    rows = pd.DataFrame(_rows(spec, marker))
    cols = {c: rows[c].to_numpy(dtype=float) for c in ("t_lo", "t_hi")}
    finite = sw.thresholds[np.isfinite(sw.thresholds)]
    for T in [-0.5, 0.0, 0.1, 0.5, 0.77, float(finite[len(finite) // 2]), 1.0, 2.0]:
        picked = _eval_filter(C.OPERATING_POINT_FILTER, cols, T)
        assert picked.sum() == 1, (T, picked.sum())


def test_roc_operating_point_matches_the_sweep_when_not_downsampled(sw):
    spec = C.roc_chart(TH.roc_points(sw, max_points=100_000)).to_dict()
    rows = pd.DataFrame(_rows(spec, _op_layer(spec)))
    cols = {c: rows[c].to_numpy(dtype=float) for c in ("t_lo", "t_hi")}
    # At every kept point's own threshold the marker is that point, with the sweep's rates.
    # (roc_points drops points inside straight segments; between kept thresholds the
    # marker stays on the kept point at or below T.)
    kept = rows["threshold"].dropna().to_numpy()
    for T in np.random.default_rng(3).choice(kept, 25, replace=False):
        (i,) = np.flatnonzero(_eval_filter(C.OPERATING_POINT_FILTER, cols, T))
        want = sw.at(T)
        assert (rows.fpr[i], rows.tpr[i]) == pytest.approx((want.fpr, want.tpr))


def test_threshold_intervals_partition_the_line_with_duplicates_and_minus_inf():
    rng = np.random.default_rng(7)
    t = np.concatenate([[-np.inf], rng.choice(np.round(rng.random(30), 1), 40)])
    rng.shuffle(t)
    lo, hi = C.threshold_intervals(t)
    assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
    for T in np.concatenate([rng.uniform(-2, 2, 50), np.unique(t[np.isfinite(t)])]):
        assert ((lo <= T) & (T < hi)).sum() == 1
    with pytest.raises(AVPDataError, match="thresholds must not contain NaN"):
        C.threshold_intervals([0.1, np.nan])


# --------------------------------------------------------------------------- downsample


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("keep", ["max", "minmax"])
def test_downsample_keeps_spikes_endpoints_and_bounds(seed, keep):
    rng = np.random.default_rng(seed)
    n = 100_003
    t = np.cumsum(rng.uniform(0.001, 0.003, n))
    s = 0.2 + 0.01 * rng.standard_normal(n)
    spike = int(rng.integers(1, n - 1))
    s[spike] = 5.0
    dip = int(rng.integers(1, n - 1))
    s[dip] = -5.0 if dip != spike else s[dip]
    td, sd = C.downsample(t, s, max_points=999, keep=keep)
    assert len(td) <= 999
    assert (td[0], td[-1], sd[0], sd[-1]) == (t[0], t[-1], s[0], s[-1])
    assert np.all(np.diff(td) >= 0)
    assert 5.0 in sd and t[spike] in td
    if keep == "minmax" and dip != spike:
        assert -5.0 in sd
    again = C.downsample(t, s, max_points=999, keep=keep)
    assert all(np.array_equal(a, b) for a, b in zip((td, sd), again, strict=True))


def test_downsample_max_keeps_an_isolated_alarm_and_short_input_unchanged():
    n = 50_000
    t = np.arange(n, dtype=float)
    alarms = np.zeros(n)
    alarms[12_345] = 1
    _, _, ad = C.downsample(t, np.zeros(n), alarms, max_points=500)
    assert ad.sum() == 1
    short = C.downsample(t[:10], alarms[:10], max_points=500)
    assert np.array_equal(short[0], t[:10])


def test_downsample_handles_nan_buckets():
    s = np.full(10_000, np.nan)
    s[5000] = 1.0
    td, sd = C.downsample(np.arange(10_000.0), s, max_points=100)
    assert len(td) <= 100 and np.nanmax(sd) == 1.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"keep": "mean"}, "keep must be 'max' or 'minmax'"),
        ({"max_points": 2}, "max_points must be >= 3"),
        ({"max_points": 3, "keep": "minmax"}, "max_points must be >= 4"),
        ({"max_points": 10.5}, "max_points must be an integer"),
    ],
)
def test_downsample_errors(kwargs, match):
    with pytest.raises(AVPDataError, match=match):
        C.downsample(np.arange(10.0), np.arange(10.0), **kwargs)


def test_downsample_needs_an_array_and_equal_lengths():
    with pytest.raises(AVPDataError, match="at least one array"):
        C.downsample(np.arange(10.0))
    with pytest.raises(AVPDataError, match=r"arrays\[0\] has 9 values, expected 10"):
        C.downsample(np.arange(10.0), np.arange(9.0))


# --------------------------------------------------------------------------- content


@pytest.mark.parametrize("density", [False, True])
def test_histogram_values_are_counts_or_unit_area_densities(scored, density):
    y, s, _ = scored
    h = TH.histograms(y, s, bins=40)
    spec = C.score_histogram(h, density=density, log_y=True).to_dict()
    (bars,) = [u for u in _units(spec) if _mark_type(u) == "bar"]
    assert bars["encoding"]["y"]["scale"]["type"] == "symlog"
    rows = pd.DataFrame(_rows(spec, bars))
    for cls in ("normal", "attack"):
        part = rows[rows["class"] == cls]
        assert part["count"].tolist() == h[f"{cls}_counts"].tolist()
        if density:
            area = (part["value"] * (part["hi"] - part["lo"])).sum()
            assert area == pytest.approx(1.0)
        else:
            assert part["value"].tolist() == part["count"].tolist()


@pytest.mark.slow
def test_replay_alarm_ticks_follow_the_param_or_the_given_alarms():
    t, score = _run(n=40_000)  # 80 s, laser on from 40 to 60 s
    spec = C.replay_chart(t, score).to_dict()
    (ticks,) = [u for u in _units(spec) if _mark_type(u) == "tick"]
    assert "datum.score > threshold" in _filters(ticks)
    alarms = (score > 0.6).astype(int)
    spec = C.replay_chart(t, score, alarms, max_points=500).to_dict()
    (ticks,) = [u for u in _units(spec) if _mark_type(u) == "tick"]
    tick_t = np.array([r["t"] for r in _rows(spec, ticks)])
    assert not _filters(ticks) and len(tick_t) > 0
    assert tick_t.min() >= t[alarms == 1].min() and tick_t.max() <= t[alarms == 1].max()


def test_replay_laser_intervals_are_shaded():
    t, score = _run(n=5000)
    spec = C.replay_chart(t, score, laser_intervals=[(1.0, 2.0), (5.0, 6.5)]).to_dict()
    (rect,) = [u for u in _units(spec) if _mark_type(u) == "rect"]
    assert [(r["t0"], r["t1"]) for r in _rows(spec, rect)] == [(1.0, 2.0), (5.0, 6.5)]


def test_dynamics_residual_is_estimated_minus_measured():
    frame = _dyn_frame(with_true=False)
    chart = C.dynamics_chart(frame, "v_y", residual=True)
    spec = chart.to_dict()
    assert len(spec["vconcat"]) == 2
    (res,) = [u for u in _units(spec) if u["encoding"].get("y", {}).get("field") == "residual"]
    got = np.array([r["residual"] for r in _rows(spec, res)])
    assert got == pytest.approx((frame.estimated - frame.measured).to_numpy())


def test_metric_bars_keep_model_order_and_error_bar_extent():
    summary = _summary()
    spec = C.metric_bars(summary, "f1").to_dict()
    units = list(_units(spec))
    (bars,) = [u for u in units if _mark_type(u) == "bar"]
    assert bars["encoding"]["y"]["sort"] == list(summary)
    rows = pd.DataFrame(_rows(spec, bars))
    means = np.array([summary[m]["f1"]["mean"] for m in rows.model])
    assert rows["lo"].to_numpy() == pytest.approx(means - 0.05)
    assert rows["hi"].to_numpy() == pytest.approx(means + 0.05)
    assert "F1 score [-]" in _titles(spec, "x")


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: C.roc_chart({"fpr": [0, 1], "tpr": [0, 1]}), r"missing \['threshold'\]"),
        (lambda: C.roc_chart({"fpr": [], "tpr": [], "threshold": []}), "points is empty"),
        (lambda: C.roc_chart({"fpr": [0, 1], "tpr": [0, 1], "threshold": [1, 0]}, np.nan),
         "threshold must be finite"),
        (lambda: C.pr_chart({"recall": [0, 1], "precision": [1], "threshold": [1, 0]}),
         r"points\['precision'\] has 1 values, expected 2"),
        (lambda: C.score_histogram({"edges": [0, 1], "normal_counts": [1],
                                    "attack_counts": [1]}, margin=(0.6, 0.4)),
         "margin must have lo <= hi"),
        (lambda: C.score_histogram({"edges": [0, 1, 1], "normal_counts": [1, 1],
                                    "attack_counts": [1, 1]}), "strictly increasing"),
        (lambda: C.score_histogram({"edges": [0, 1], "normal_counts": [1]}),
         r"missing \['attack_counts'\]"),
        (lambda: C.rates_vs_threshold([0, 1], {"fpr": [1, 0]}, {"fnr": ([0, 0], [1, 1])}),
         r"bands given for \['fnr'\]"),
        (lambda: C.rates_vs_threshold([0, 1], {}), "at least one rate"),
        (lambda: C.dynamics_chart(_dyn_frame(), "psi"), "signal must be one of"),
        (lambda: C.dynamics_chart(_dyn_frame().drop(columns="estimated")),
         r"missing \['estimated'\]"),
        (lambda: C.dynamics_chart(_dyn_frame().drop(columns="index")), "'t' \\[s\\] or 'index'"),
        (lambda: C.replay_chart([0, 1, 2], [0.1, 0.2]), "score has 2 values, expected 3"),
        (lambda: C.replay_chart([0, 1], [0.1, 0.2], alarms=[0, 2]), "alarms must be 0 or 1"),
        (lambda: C.replay_chart([0, 1], [0.1, 0.2], laser_intervals=[(2, 1)]),
         "laser_intervals need start <= end"),
        (lambda: C.metric_bars({"KNN": {"f1": {"mean": 0.9}}}, "accuracy"),
         "model 'KNN' has no metric 'accuracy'"),
        (lambda: C.metric_bars({}), "summary is empty"),
        (lambda: C.roc_chart({"fpr": [0, 1], "tpr": [0, 1], "threshold": [1, 0]}, width=0),
         "width must be an integer >= 10"),
    ],
)  # fmt: skip
def test_bad_input_raises_one_clear_error(build, match):
    with pytest.raises(AVPDataError, match=match):
        build()


# --------------------------------------------------------------------------- export, purity


@pytest.mark.parametrize(
    "name", ["histogram", "roc", "pr", "rates", "replay", "dynamics", "metric_bars"]
)
@pytest.mark.slow
def test_to_png_renders_each_chart_type(all_charts, tmp_path, name):
    chart = all_charts[name]
    path = tmp_path / f"{name}.png"
    png = C.to_png(chart, path, scale=1)
    assert png.startswith(b"\x89PNG") and path.read_bytes() == png


def test_to_svg_returns_svg_text(tmp_path):
    chart = C.metric_bars(_summary())
    svg = C.to_svg(chart, tmp_path / "bars.svg")
    assert svg.lstrip().startswith("<svg") and "F1 score [-]" in svg
    assert (tmp_path / "bars.svg").read_text(encoding="utf-8") == svg
    with pytest.raises(AVPDataError, match="scale must be > 0"):
        C.to_png(chart, scale=0)


@pytest.mark.slow
def test_a_memoized_chart_is_rendered_once_as_a_fresh_render_would(sw):
    """The export renders each chart as SVG and PNG and the report as SVG again: a chart of
    the memo keeps its validated spec and its SVG, the render of the spec as built anew;
    a chart built without the memo (``__wrapped__``) keeps nothing and renders the same."""
    import vl_convert as vlc

    args = ("roc", {"m": TH.roc_points(sw)}, [(0.1, 0.5)], 0.4)
    chart = C.operating_curves(*args)
    assert "_avp_memo" in chart.__dict__
    svg = C.to_svg(chart)
    assert C.to_svg(chart) is svg  # rendered once
    version = C._vl_version()
    assert svg == vlc.vegalite_to_svg(chart.to_dict(), vl_version=version, allowed_base_urls=[])
    png = vlc.vegalite_to_png(chart.to_dict(), vl_version=version, scale=1, allowed_base_urls=[])
    assert C.to_png(chart, scale=1) == png
    fresh = C.operating_curves.__wrapped__(*args)
    assert C.to_svg(fresh) == svg and not {"_avp_svg", "_avp_export_spec"} & set(fresh.__dict__)


@pytest.mark.slow  # a fresh interpreter importing altair: several seconds here
def test_import_has_no_side_effects():
    # altair itself may pull in ipywidgets (JupyterChart); charts must add nothing UI-side.
    # First what avpviz's own import does before altair's (avpviz._imports, as in the app):
    # jsonschema without rfc3987_syntax, 2-4 s of this interpreter's start otherwise.
    code = (
        "import sys; sys.modules['rfc3987_syntax'] = None;"
        "import altair as alt; r = alt.renderers.active; d = alt.data_transformers.active;"
        "w = 'ipywidgets' in sys.modules; import avpviz.charts;"
        "print(('ipywidgets' in sys.modules) == w, 'avpviz.ui' in sys.modules,"
        " alt.renderers.active == r, alt.data_transformers.active == d)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "False", "True", "True"]


@pytest.mark.parametrize("T", [0.2, 0.5, 0.9])
@pytest.mark.slow
def test_vega_moves_the_operating_point_when_the_param_changes(sw, T):
    """Render with the param set as JupyterChart would set it: the readout follows T."""
    import vl_convert as vlc

    pts = TH.roc_points(sw, max_points=100_000)
    kept = pts["threshold"][np.isfinite(pts["threshold"])]
    T = float(kept[np.argmin(np.abs(kept - T))])  # a kept threshold: the marker is exact
    spec = C.roc_chart(pts, threshold=0.5).to_dict()
    spec["params"] = [{"name": "threshold", "value": T}]
    svg = vlc.vegalite_to_svg(spec)
    want = sw.at(T)
    assert f"T = {T:.3f}: FPR {want.fpr:.3f}, TPR {want.tpr:.3f}" in svg


def test_operating_curves_markers_from_params_and_bad_input():
    import numpy as np

    from avpviz import charts
    from avpviz.errors import AVPDataError

    pts = {"recall": np.linspace(0, 1, 5), "precision": np.linspace(1, 0.5, 5)}
    chart = charts.operating_curves("pr", {"A": pts, "B": pts}, [(0.5, 0.7), (0.0, -1.0)], 1.0)
    spec = chart.to_dict()
    params = {p["name"]: p["value"] for p in spec["params"]}
    assert params == {"threshold": 1.0, "op0_x": 0.5, "op0_y": 0.7, "op1_x": 0.0, "op1_y": -1.0}
    assert "undefined (nothing flagged)" in str(spec)  # the label of an undefined precision
    with pytest.raises(AVPDataError, match="kind must be one of"):
        charts.operating_curves("det", {"A": pts}, [(0, 0)])
    with pytest.raises(AVPDataError, match="operating_points has 1 entries for 2 curves"):
        charts.operating_curves("pr", {"A": pts, "B": pts}, [(0, 0)])
    with pytest.raises(AVPDataError, match="needs at least one curve"):
        charts.operating_curves("roc", {}, [])


def test_legends_sit_below_the_plot_inside_the_chart_width():
    import numpy as np

    from avpviz import charts
    from avpviz import threshold as th

    rng = np.random.default_rng(0)
    y = rng.integers(0, 2, 500)
    hist = th.histograms(y, rng.random(500), bins=20, range=(0, 1))
    spec = charts.score_histogram(hist, threshold=1.0).to_dict()
    assert '"orient": "bottom"' in json.dumps(spec)
    # T label flips to the left of the rule near the right edge
    assert "threshold > 0.75 ? 'right' : 'left'" in json.dumps(spec)


def test_sensed_free_run_chart_rows_and_clip():
    import numpy as np
    import pandas as pd

    from avpviz.charts import sensed_free_run_chart

    n = 4000
    t = np.arange(n) / 100.0
    runs = pd.DataFrame(
        {
            "t": t,
            "r": np.sin(t),
            "window": np.repeat(np.arange(10), 400),
            "good": np.sin(t) + 0.01,
            "diverging": np.exp(t),
        }
    )
    chart = sensed_free_run_chart(runs, seconds=40.0)
    data = chart.data
    assert len(data) <= 4000  # under the embedded-row limit, every series kept
    assert set(data["series"]) == {"measured", "good", "diverging"}
    assert data["value"].max() <= 3.0 * 1.0 + 1e-9  # clipped at 3 x the measured peak
    assert data["t"].max() <= 40.0
    with pytest.raises(AVPDataError, match="no model column"):
        sensed_free_run_chart(runs, models=["missing"])
    with pytest.raises(AVPDataError, match="runs need columns"):
        sensed_free_run_chart(runs.drop(columns="window"))


def test_log_count_axis_labels_every_decade():
    import numpy as np

    from avpviz import charts
    from avpviz import threshold as th

    y = np.r_[np.zeros(3000, int), np.ones(40, int)]
    s = np.r_[np.linspace(0, 0.4, 3000), np.linspace(0.6, 1, 40)]
    spec = charts.score_histogram(th.histograms(y, s), log_y=True).to_dict()
    axes = [
        layer["encoding"]["y"]
        for layer in spec.get("layer", [spec])
        if "y" in layer.get("encoding", {})
    ]
    y_enc = next(a for a in axes if a.get("scale", {}).get("type") == "symlog")
    assert y_enc["axis"]["values"][:4] == [0, 1, 10, 100]
    assert "log scale" in y_enc["title"]
    assert charts.count_decades(5) == [0, 1, 10] and charts.count_decades(10_000) == [
        0,
        1,
        10,
        100,
        1000,
        10_000,
    ]
