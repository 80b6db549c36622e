"""Threshold sweep, margins, threshold choice and event metrics (avpviz.threshold)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from avpviz import threshold as th
from avpviz.errors import AVPDataError

COUNT_NAMES = ("tp", "fp", "tn", "fn")


def _data(seed: int, n: int = 400, kind: str = "continuous"):
    """Labels and scores; 'ties' rounds scores to 0.05 so many samples share a value."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 2, n)
    s = np.clip(rng.normal(0.35 + 0.3 * y, 0.2), 0, 1)
    if kind == "ties":
        s = np.round(s * 20) / 20
    elif kind == "real":  # decision-function style, outside [0, 1]
        s = rng.normal(2.0 * y - 1.0, 1.5)
    return y, s


def _brute(y, s, T):
    flagged = s > T
    return {
        "tp": int((flagged & (y == 1)).sum()),
        "fp": int((flagged & (y == 0)).sum()),
        "tn": int((~flagged & (y == 0)).sum()),
        "fn": int((~flagged & (y == 1)).sum()),
    }


def _probe_thresholds(s, rng, n_random=50):
    """Random T, every score value exactly, midpoints, below min, above max, +-inf."""
    u = np.unique(s)
    mids = (u[1:] + u[:-1]) / 2
    return np.concatenate(
        [
            rng.uniform(s.min() - 0.1, s.max() + 0.1, n_random),
            u,
            mids,
            [s.min() - 1.0, np.nextafter(s.min(), -np.inf), s.max(), s.max() + 1.0],
            [-np.inf, np.inf],
        ]
    )


# --------------------------------------------------------------------------- sweep


@pytest.mark.parametrize("kind", ["continuous", "ties", "real"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sweep_matches_brute_force(seed, kind):
    y, s = _data(seed, kind=kind)
    sw = th.sweep(y, s)
    rng = np.random.default_rng(100 + seed)
    for T in _probe_thresholds(s, rng):
        got = sw.at(T)
        want = _brute(y, s, T)
        assert {c: getattr(got, c) for c in COUNT_NAMES} == want, T
        assert got.threshold == T


def test_sweep_endpoints():
    y, s = _data(3, kind="ties")
    sw = th.sweep(y, s)
    below = sw.at(s.min() - 1e-9)
    assert (below.tp, below.fp) == (sw.n_pos, sw.n_neg)  # flags everything
    none = sw.at(s.max())
    assert none.tp + none.fp == 0  # T >= max flags nothing
    assert sw.thresholds[0] == -np.inf
    np.testing.assert_array_equal(sw.thresholds[1:], np.unique(s))


def test_sweep_hand_example_strict_threshold():
    # Scores 0.4 appear for a normal and an attack: at T = 0.4 neither is flagged.
    sw = th.sweep([0, 0, 1, 1, 1], [0.1, 0.4, 0.4, 0.8, 0.9])
    r = sw.at(0.4)
    assert (r.tp, r.fp, r.tn, r.fn) == (2, 0, 2, 1)
    r = sw.at(0.39)
    assert (r.tp, r.fp, r.tn, r.fn) == (3, 1, 1, 0)


@pytest.mark.parametrize("seed", [0, 5])
def test_at_many_equals_at(seed):
    y, s = _data(seed, kind="ties")
    sw = th.sweep(y, s)
    Ts = _probe_thresholds(s, np.random.default_rng(seed))
    many = sw.at_many(Ts)
    for j, T in enumerate(Ts):
        one = sw.at(T).as_dict()
        for key, value in one.items():
            np.testing.assert_equal(many[key][j], value, err_msg=f"{key} at T={T}")


def test_at_many_keeps_shape():
    sw = th.sweep(*_data(0))
    out = sw.at_many(np.linspace(0, 1, 12).reshape(3, 4))
    assert all(v.shape == (3, 4) for v in out.values())


@pytest.mark.parametrize("kind", ["continuous", "ties"])
def test_rates_invariants(kind):
    y, s = _data(7, kind=kind)
    sw = th.sweep(y, s)
    for T in _probe_thresholds(s, np.random.default_rng(7), n_random=20):
        r = sw.at(T)
        assert r.tp + r.fn == r.n_pos == int(y.sum())
        assert r.fp + r.tn == r.n_neg == int((y == 0).sum())
        assert r.tpr == r.recall
        assert math.isclose(r.fpr + r.tn / r.n_neg, 1.0)
        assert math.isclose(r.tpr + r.fnr, 1.0)
        assert math.isclose(r.queue_rate, (r.tp + r.fp) / len(y))
        assert math.isclose(r.accuracy, (r.tp + r.tn) / len(y))
        if r.tp + r.fp:
            p, q = r.precision, r.recall
            assert math.isclose(r.f1, 2 * p * q / (p + q) if p + q else 0.0)
        else:
            assert math.isnan(r.precision)
    # Counts are monotone in T.
    assert (np.diff(sw.tp) <= 0).all() and (np.diff(sw.fp) <= 0).all()
    assert (np.diff(sw.tn) >= 0).all() and (np.diff(sw.fn) >= 0).all()


def test_no_warnings_when_nothing_flagged_or_single_class():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sw = th.sweep([1, 1, 1], [0.2, 0.5, 0.5])  # attacks only
        r = sw.at(1.0)
        assert math.isnan(r.precision) and math.isnan(r.fpr)
        assert r.f1 == 0.0
        assert np.isnan(sw.fpr).all()
        sw0 = th.sweep([0, 0], [0.2, 0.3])  # normals only
        assert np.isnan(sw0.tpr).all() and np.isnan(sw0.at(1.0).f1)
        assert np.isnan(sw0.precision[-1])


def test_sweep_arrays_are_read_only():
    sw = th.sweep(*_data(0))
    with pytest.raises(ValueError):
        sw.tp[0] = 0
    with pytest.raises(ValueError):
        sw.fpr[0] = 0.5


@pytest.mark.parametrize(
    ("labels", "scores", "match"),
    [
        (
            [0, 1, 2],
            [0.1, 0.2, 0.3],
            r"labels must be 0 or 1; 1 other values \(first 2 at index 2\)",
        ),
        ([0, 1, np.nan], [0.1, 0.2, 0.3], r"labels must be 0 or 1"),
        (["a", "b"], [0.1, 0.2], r"labels must be 0 or 1; got non-numeric"),
        ([0, 1], [0.1, 0.2, 0.3], r"scores has 3 values but labels has 2"),
        (
            [0, 1, 1],
            [0.1, np.nan, np.inf],
            r"scores must be finite; 2 NaN/inf values \(first at index 1\)",
        ),
        ([], [], r"empty; need at least one sample"),
        ([[0, 1]], [[0.1, 0.2]], r"labels must be one-dimensional"),
    ],
)
def test_sweep_bad_input(labels, scores, match):
    with pytest.raises(AVPDataError, match=match):
        th.sweep(labels, scores)


@pytest.mark.parametrize("T", [float("nan"), "high", None])
def test_at_rejects_bad_threshold(T):
    sw = th.sweep(*_data(0))
    with pytest.raises(AVPDataError, match=r"T must"):
        sw.at(T)


def test_at_many_rejects_nan():
    with pytest.raises(AVPDataError, match="Ts must not contain NaN"):
        th.sweep(*_data(0)).at_many([0.1, np.nan])


# --------------------------------------------------------------------------- chart data


def test_histograms_counts():
    y, s = _data(4)
    h = th.histograms(y, s, bins=20)
    assert len(h["edges"]) == 21 and h["edges"][0] == 0 and h["edges"][-1] == 1
    assert h["normal_counts"].sum() == (y == 0).sum() == h["n_normal"]
    assert h["attack_counts"].sum() == (y == 1).sum() == h["n_attack"]
    want, _ = np.histogram(s[y == 1], bins=h["edges"])
    np.testing.assert_array_equal(h["attack_counts"], want)


def test_histograms_range_none_covers_any_scores():
    y, s = _data(4, kind="real")
    h = th.histograms(y, s, bins=10, range=None)
    assert h["normal_counts"].sum() + h["attack_counts"].sum() == len(y)
    assert th.histograms([0, 1], [2.0, 2.0], bins=3, range=None)["attack_counts"].sum() == 1


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"range": (0, 1)}, r"scores lie outside range \(0, 1\).*pass range=None"),
        ({"range": (1, 0)}, r"range must be two finite numbers lo < hi"),
        ({"bins": 0, "range": None}, r"bins must be >= 1"),
        ({"bins": 2.5, "range": None}, r"bins must be an integer"),
    ],
)
def test_histograms_errors(kwargs, match):
    y, s = _data(4, kind="real")
    with pytest.raises(AVPDataError, match=match):
        th.histograms(y, s, **kwargs)


@pytest.mark.parametrize("max_points", [2, 50, 500])
def test_curve_points_downsampled_with_endpoints(max_points):
    y, s = _data(8, n=5000)
    sw = th.sweep(y, s)
    roc = th.roc_points(sw, max_points=max_points)
    assert len(roc["fpr"]) <= max_points
    assert (roc["fpr"][0], roc["tpr"][0]) == (0.0, 0.0)
    assert (roc["fpr"][-1], roc["tpr"][-1]) == (1.0, 1.0)
    assert (np.diff(roc["fpr"]) >= 0).all() and (np.diff(roc["tpr"]) >= 0).all()
    assert (np.diff(roc["threshold"]) < 0).all()
    pr = th.pr_points(sw, max_points=max_points)
    assert len(pr["recall"]) <= max_points and not np.isnan(pr["precision"]).any()
    assert pr["recall"][-1] == 1.0 and (np.diff(pr["recall"]) >= 0).all()
    # Every point is a real operating point of the sweep.
    for T, x, yy in zip(roc["threshold"], roc["fpr"], roc["tpr"], strict=True):
        r = sw.at(T)
        assert (r.fpr, r.tpr) == (x, yy)


def test_roc_points_keep_corners_of_small_curve():
    sw = th.sweep([0, 0, 1, 1], [0.1, 0.4, 0.35, 0.8])
    roc = th.roc_points(sw)
    np.testing.assert_array_equal(roc["fpr"], [0, 0, 0.5, 0.5, 1])
    np.testing.assert_array_equal(roc["tpr"], [0, 0.5, 0.5, 1, 1])


def test_curves_need_both_classes():
    with pytest.raises(AVPDataError, match=r"needs at least one normal sample"):
        th.roc_points(th.sweep([1, 1], [0.1, 0.2]))


def test_pr_points_needs_attacks_and_max_points_checked():
    with pytest.raises(AVPDataError, match=r"pr_points needs at least one attack sample"):
        th.pr_points(th.sweep([0, 0], [0.1, 0.2]))
    with pytest.raises(AVPDataError, match=r"max_points must be >= 2"):
        th.roc_points(th.sweep(*_data(0)), max_points=1)


# --------------------------------------------------------------------------- folds


def test_fold_bands_shape_and_order():
    y, s = _data(9, n=1000, kind="ties")
    folds = np.random.default_rng(1009).integers(0, 5, len(y))
    grid = np.linspace(0, 1, 101)
    out = th.fold_bands(y, s, folds, grid=grid)
    assert out["folds"] == [0, 1, 2, 3, 4]
    np.testing.assert_array_equal(out["threshold"], grid)
    for m in ("fpr", "fnr", "precision", "recall", "f1", "queue_rate"):
        band = out[m]
        assert band.shape == (3, 101)
        assert out["per_fold"][m].shape == (5, 101)
        ok = ~np.isnan(band).any(axis=0)
        assert (band[0, ok] <= band[1, ok]).all() and (band[1, ok] <= band[2, ok]).all()
    # A per-fold row is that fold's own sweep.
    fold3 = th.sweep(y[folds == 3], s[folds == 3]).at_many(grid)
    np.testing.assert_array_equal(out["per_fold"]["fnr"][3], fold3["fnr"])
    np.testing.assert_allclose(out["fnr"][1], np.median(out["per_fold"]["fnr"], axis=0))


def test_fold_bands_ignore_a_fold_without_attacks():
    y = np.array([0, 0, 1, 1, 0, 0, 1, 1, 0, 0])
    s = np.array([0.1, 0.6, 0.7, 0.4, 0.2, 0.3, 0.9, 0.8, 0.5, 0.7])
    folds = np.array([0, 0, 0, 0, 1, 1, 1, 1, 2, 2])  # fold 2 has normals only
    out = th.fold_bands(y, s, folds, grid=[0.5], quantiles=(0.0, 1.0))
    assert np.isnan(out["per_fold"]["fnr"][2]).all()
    np.testing.assert_array_equal(out["fnr"][:, 0], [0.0, 0.5])  # folds 0 and 1 only


def test_fold_bands_string_folds_and_errors():
    y, s = _data(2, n=200)
    folds = np.where(np.arange(200) % 2, "b", "a")
    out = th.fold_bands(y, s, folds, quantiles=(0.5,))
    assert out["folds"] == ["a", "b"] and out["fpr"].shape == (1, 101)
    with pytest.raises(AVPDataError, match=r"quantiles must be non-decreasing"):
        th.fold_bands(y, s, folds, quantiles=(0.9, 0.1))
    with pytest.raises(
        AVPDataError, match=r"quantiles must be a non-empty sequence of values in \[0, 1\]"
    ):
        th.fold_bands(y, s, folds, quantiles=(0.5, 1.5))
    with pytest.raises(AVPDataError, match=r"folds has 3 values but labels has 200"):
        th.fold_bands(y, s, [0, 1, 2])


# --------------------------------------------------------------------------- margins


def _paper_fold():
    """Scores reproducing Table IV's fold: 3,893 normal and 13,902 attack samples.

    Normal: 155 above 0.4, 138 more in (0.3, 0.4] (293 above 0.3), the rest at or below 0.3
    (some exactly at 0.3 and 0.4, which the strict rule must not count). Attack: none below
    0.5, 26 in [0.5, 0.6) (some exactly 0.5), the rest at or above 0.6 (some exactly 0.6).
    """
    normal = np.concatenate(
        [np.full(150, 0.45), np.full(5, 0.9), np.full(100, 0.35), np.full(38, 0.4)]
    )
    normal = np.concatenate([normal, np.full(3893 - len(normal) - 50, 0.1), np.full(50, 0.3)])
    attack = np.concatenate([np.full(20, 0.55), np.full(6, 0.5), np.full(40, 0.6)])
    attack = np.concatenate([attack, np.full(13902 - len(attack), 0.95)])
    y = np.concatenate([np.zeros(len(normal), int), np.ones(len(attack), int)])
    return y, np.concatenate([normal, attack])


def test_margin_table_reproduces_paper_table_iv():
    y, s = _paper_fold()
    rows = {r["margin"]: r for r in th.margin_table(y, s)}
    assert list(rows) == ["0.4 - 0.5", "0.3 - 0.5", "0.4 - 0.6", "0.3 - 0.6"]
    want = {  # Table IV: normal misclassified, attack misclassified
        "0.4 - 0.5": (155, 0),
        "0.3 - 0.5": (293, 0),
        "0.4 - 0.6": (155, 26),
        "0.3 - 0.6": (293, 26),
    }
    for label, (fp, fn) in want.items():
        r = rows[label]
        assert (r["normal_misclassified"], r["attack_misclassified"]) == (fp, fn)
        assert (r["n_normal"], r["n_attack"], r["fold"]) == (3893, 13902, "all")
    assert round(rows["0.4 - 0.5"]["fp_rate"], 4) == 0.0398  # 155 / 3893
    assert round(rows["0.4 - 0.6"]["fn_rate"], 5) == 0.00187  # 26 / 13902
    assert rows["0.4 - 0.5"]["fn_rate"] == 0.0
    # 293 / 3893 = 0.07526: the paper prints 0.0752, truncated rather than rounded.
    fp_03 = rows["0.3 - 0.5"]["fp_rate"]
    assert math.floor(fp_03 * 1e4) / 1e4 == 0.0752
    assert abs(fp_03 - 0.0752) < 1e-4


def test_margin_counts_bound_every_threshold_inside_the_band():
    y, s = _paper_fold()
    sw = th.sweep(y, s)
    for r in th.margin_table(y, s):
        lo, hi = r["lo"], r["hi"]
        inside = sw.thresholds[(sw.thresholds >= lo) & (sw.thresholds < hi)]
        for T in np.concatenate([[lo], inside]):
            at = sw.at(T)
            assert at.fp <= r["normal_misclassified"] and at.fn <= r["attack_misclassified"]
        assert sw.at(lo).fp == r["normal_misclassified"]
        assert sw.at(np.nextafter(hi, -np.inf)).fn == r["attack_misclassified"]


def test_margin_table_hand_example_and_folds():
    #            normals                   attacks
    s = np.array([0.2, 0.4, 0.45, 0.7, 0.3, 0.5, 0.55, 0.9])
    y = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    f = np.array([1, 1, 2, 2, 1, 1, 2, 2])
    rows = th.margin_table(y, s, margins=[(0.4, 0.6), (0.5, 0.5)], folds=f)
    got = [
        (r["fold"], r["margin"], r["normal_misclassified"], r["attack_misclassified"]) for r in rows
    ]
    # normal > lo (0.4 itself is not above 0.4), attack < hi (0.5 itself is not below 0.5)
    assert got == [
        (1, "0.4 - 0.6", 0, 2),
        (1, "0.5 - 0.5", 0, 1),
        (2, "0.4 - 0.6", 2, 1),
        (2, "0.5 - 0.5", 1, 0),
        ("all", "0.4 - 0.6", 2, 3),
        ("all", "0.5 - 0.5", 1, 1),
    ]
    assert rows[2]["fp_rate"] == 1.0 and rows[4]["fn_rate"] == 0.75
    keys = {"fold", "margin", "lo", "hi", "normal_misclassified", "attack_misclassified"}
    assert keys | {"n_normal", "n_attack", "fp_rate", "fn_rate"} == set(rows[0])


def test_margin_table_fold_missing_a_class_gives_nan():
    rows = th.margin_table(
        [0, 0, 1, 1], [0.1, 0.2, 0.8, 0.9], margins=[(0.4, 0.5)], folds=[0, 0, 1, 1]
    )
    assert math.isnan(rows[0]["fn_rate"]) and rows[0]["fp_rate"] == 0.0
    assert math.isnan(rows[1]["fp_rate"]) and rows[1]["fn_rate"] == 0.0


@pytest.mark.parametrize(
    ("margins", "match"),
    [
        ([(0.6, 0.4)], r"margin \(0.6, 0.4\) must satisfy 0 <= lo <= hi <= 1"),
        ([(0.4, 1.2)], r"margin \(0.4, 1.2\) must satisfy"),
        ([(-0.1, 0.5)], r"margin \(-0.1, 0.5\) must satisfy"),
        ([(float("nan"), 0.5)], r"margin \(nan, 0.5\) must satisfy"),
        ([0.4], r"margins must be a sequence of \(lo, hi\) pairs"),
        ([], r"margins is empty"),
    ],
)
def test_margin_table_bad_margins(margins, match):
    with pytest.raises(AVPDataError, match=match):
        th.margin_table([0, 1], [0.1, 0.9], margins=margins)


@pytest.mark.parametrize(
    ("labels", "scores", "match"),
    [
        (
            [0, 1],
            [0.1, 1.5],
            r"scores must lie in \[0, 1\] for detection margins; 1 values outside",
        ),
        ([1, 1], [0.1, 0.5], r"margin_table needs at least one normal sample"),
        ([0, 0], [0.1, 0.5], r"margin_table needs at least one attack sample"),
    ],
)
def test_margin_table_bad_data(labels, scores, match):
    with pytest.raises(AVPDataError, match=match):
        th.margin_table(labels, scores)


# --------------------------------------------------------------------------- choosing T


def _candidates(y, s):
    """All distinct operating points by brute force: below every score, then each score."""
    Ts = np.concatenate([[-np.inf], np.unique(s)])
    return Ts, [_brute(y, s, T) for T in Ts]


@pytest.mark.parametrize("cost_ratio", [0.0, 0.3, 1.0, 5.0])
@pytest.mark.parametrize("kind", ["continuous", "ties"])
def test_min_cost_vs_brute_force(cost_ratio, kind):
    y, s = _data(11, n=300, kind=kind)
    Ts, counts = _candidates(y, s)
    cost = np.array([cost_ratio * c["fp"] + c["fn"] for c in counts])
    r = th.threshold_min_cost(th.sweep(y, s), cost_ratio)
    assert math.isclose(cost_ratio * r.fp + r.fn, cost.min(), abs_tol=1e-9)
    below = Ts < r.threshold  # ties go to the lowest threshold
    assert (cost[below] > cost.min() + 1e-9).all()


@pytest.mark.parametrize("target", [0.0, 0.01, 0.05, 0.2, 1.0])
@pytest.mark.parametrize("kind", ["continuous", "ties"])
def test_threshold_for_fpr_vs_brute_force(target, kind):
    y, s = _data(12, n=300, kind=kind)
    Ts, counts = _candidates(y, s)
    n_neg = (y == 0).sum()
    ok = [c["fp"] / n_neg <= target for c in counts]
    r = th.threshold_for_fpr(th.sweep(y, s), target)
    assert r.threshold == Ts[ok.index(True)]
    assert r.fpr <= target


def test_threshold_for_fpr_exact_boundary():
    # fpr exactly 1/4 at T = 0.6 must satisfy target 0.25.
    r = th.threshold_for_fpr(th.sweep([0, 0, 0, 0, 1], [0.1, 0.2, 0.6, 0.7, 0.9]), 0.25)
    assert (r.threshold, r.fp) == (0.6, 1)


@pytest.mark.parametrize("kind", ["continuous", "ties"])
def test_max_f1_vs_brute_force(kind):
    y, s = _data(13, n=300, kind=kind)
    Ts, counts = _candidates(y, s)
    f1 = np.array([2 * c["tp"] / (2 * c["tp"] + c["fp"] + c["fn"]) for c in counts])
    r = th.threshold_max_f1(th.sweep(y, s))
    assert r.f1 == f1.max()
    assert r.threshold == Ts[int(np.argmax(f1))]


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda sw: th.threshold_min_cost(sw, -1), r"cost_ratio must be finite and >= 0"),
        (lambda sw: th.threshold_min_cost(sw, float("inf")), r"cost_ratio must be finite"),
        (lambda sw: th.threshold_for_fpr(sw, 1.5), r"target_fpr must lie in \[0, 1\]"),
        (lambda sw: th.threshold_for_fpr(sw, float("nan")), r"target_fpr must not be NaN"),
    ],
)
def test_threshold_choice_bad_arguments(call, match):
    with pytest.raises(AVPDataError, match=match):
        call(th.sweep(*_data(0)))


def test_threshold_choice_needs_classes():
    with pytest.raises(AVPDataError, match=r"threshold_for_fpr needs at least one normal sample"):
        th.threshold_for_fpr(th.sweep([1, 1], [0.1, 0.2]), 0.1)
    with pytest.raises(AVPDataError, match=r"threshold_max_f1 needs at least one attack sample"):
        th.threshold_max_f1(th.sweep([0, 0], [0.1, 0.2]))


# --------------------------------------------------------------------------- k of n


def _k_of_n_loop(a, k, n, run):
    out = np.zeros(len(a), bool)
    for i in range(len(a)):
        window = [j for j in range(max(0, i - n + 1), i + 1) if run[j] == run[i]]
        out[i] = sum(a[j] for j in window) >= k
    return out


@pytest.mark.parametrize(("k", "n"), [(1, 1), (1, 3), (2, 3), (3, 3), (4, 10)])
def test_k_of_n_matches_loop_and_respects_runs(k, n):
    rng = np.random.default_rng(20 + k + n)
    a = rng.random(200) < 0.4
    run = np.repeat([0, 1, 2, 3], [50, 7, 80, 63])
    np.testing.assert_array_equal(th.k_of_n(a, k, n, run), _k_of_n_loop(a, k, n, run))


def test_k_of_n_is_causal():
    rng = np.random.default_rng(21)
    a = rng.random(100) < 0.5
    base = th.k_of_n(a, 2, 4)
    for cut in (10, 50, 99):
        b = a.copy()
        b[cut:] = ~b[cut:]  # change the future only
        np.testing.assert_array_equal(th.k_of_n(b, 2, 4)[:cut], base[:cut])


def test_k_of_n_window_cut_at_run_start():
    a = [1, 1, 0, 1, 1]
    run = [0, 0, 0, 1, 1]
    # Without runs row 3 sees rows 1..3 (two alarms); with runs it sees only itself.
    np.testing.assert_array_equal(th.k_of_n(a, 2, 3), [False, True, True, True, True])
    np.testing.assert_array_equal(th.k_of_n(a, 2, 3, run), [False, True, True, False, True])
    np.testing.assert_array_equal(th.k_of_n(a, 1, 1), np.array(a, bool))


@pytest.mark.parametrize(
    ("k", "n", "run", "match"),
    [
        (3, 2, None, r"k must be <= n; got k=3, n=2"),
        (0, 2, None, r"k must be >= 1"),
        (1, 2.0, None, r"n must be an integer"),
        (1, 2, [0, 0], r"run has 2 values but the data has 3"),
    ],
)
def test_k_of_n_errors(k, n, run, match):
    with pytest.raises(AVPDataError, match=match):
        th.k_of_n([1, 0, 1], k, n, run)


def test_k_of_n_rejects_non_binary_alarms():
    with pytest.raises(AVPDataError, match=r"alarms must be 0 or 1"):
        th.k_of_n([0.5, 1], 1, 1)


# --------------------------------------------------------------------------- episodes, events


def test_episodes_split_at_runs_and_inclusive_ends():
    laser = [0, 1, 1, 0, 1, 1, 1, 1, 0, 1]
    t = [0, 1, 2, 3, 4, 5, 0, 1, 2, 3]  # time restarts in run 1
    run = [0, 0, 0, 0, 0, 0, 1, 1, 1, 1]
    assert th.episodes(laser, t, run) == [(1, 2), (4, 5), (6, 7), (9, 9)]
    assert th.episodes([0, 0], [0, 1]) == []


def test_episodes_errors():
    with pytest.raises(
        AVPDataError, match=r"t must not decrease within a run; t\[2\] = 0 s < t\[1\] = 1 s"
    ):
        th.episodes([0, 1, 1], [0, 1, 0])
    with pytest.raises(AVPDataError, match=r"t has 2 values but laser has 3"):
        th.episodes([0, 1, 1], [0, 1])
    with pytest.raises(AVPDataError, match=r"laser must be 0 or 1"):
        th.episodes([0, 2], [0, 1])


def _timeline():
    """Two runs at 10 Hz with a 7 s gap between them.

    Run A, rows 0-29 (t 0.0-2.9 s): laser on rows 10-14 (t 1.0-1.4 s), alarms on rows 13-14;
    false alarms on rows 3-5, 20 and 29. Run B, rows 30-49 (t 10.0-11.9 s): alarm on row 30,
    laser on rows 35-39 with no alarm inside, an alarm on row 40 just after it ends.
    """
    t = np.round(np.concatenate([np.arange(30) * 0.1, 10 + np.arange(20) * 0.1]), 10)
    run = np.repeat([0, 1], [30, 20])
    laser = np.zeros(50, int)
    laser[10:15] = 1
    laser[35:40] = 1
    labels = laser.copy()
    scores = np.full(50, 0.1)
    scores[[3, 4, 5, 13, 14, 20, 29, 30, 40]] = 0.9
    return t, labels, scores, laser, run


# Normal driving: run A 25 rows, 24 with a next sample (0.1 s each); run B 15 rows, 14 with a
# next sample: 3.8 s. The gap between the runs does not count.
NORMAL_MIN = 3.8 / 60


@pytest.mark.parametrize(
    ("k", "n", "delay", "onsets"),
    [
        (1, 1, 0.3, 5),  # first alarm t 1.3 s; onsets rows 3, 20, 29, 30 (new run), 40
        (2, 3, 0.4, 1),  # filtered alarm first at t 1.4 s; only rows 3-5 survive (onset 4)
    ],
)
def test_event_metrics_hand_timeline(k, n, delay, onsets):
    t, labels, scores, laser, run = _timeline()
    ev = th.event_metrics(t, labels, scores, 0.5, laser=laser, run=run, k=k, n=n)
    assert (ev["episodes"], ev["detected"], ev["missed"], ev["detection_rate"]) == (2, 1, 1, 0.5)
    first, second = ev["per_episode"]
    assert (first["start_idx"], first["end_idx"], first["t_on"]) == (10, 14, 1.0)
    assert first["detected"] and math.isclose(first["delay_s"], delay)
    # The alarm at row 40 comes after the laser went off: not a detection.
    assert not second["detected"] and second["first_alarm_idx"] is None
    assert math.isnan(second["delay_s"])
    assert math.isclose(ev["delay_median_s"], delay) and math.isclose(ev["delay_max_s"], delay)
    assert ev["false_alarm_onsets"] == onsets
    assert math.isclose(ev["normal_duration_min"], NORMAL_MIN)
    assert math.isclose(ev["false_alarms_per_min"], onsets / NORMAL_MIN)
    assert ev["normal_rows"] == 40


def test_event_metrics_alarm_on_at_onset_has_zero_delay():
    t, labels, scores, laser, run = _timeline()
    scores[8:12] = 0.9  # an alarm that starts before the laser and is still on at onset
    ev = th.event_metrics(t, labels, scores, 0.5, laser=laser, run=run)
    assert ev["per_episode"][0]["delay_s"] == 0.0


def test_event_metrics_without_laser():
    t, labels, scores, _, run = _timeline()
    ev = th.event_metrics(t, labels, scores, 0.5, run=run)
    assert ev["episodes"] is None and ev["per_episode"] == []
    assert math.isnan(ev["detection_rate"])
    assert ev["false_alarm_onsets"] == 5  # normal rows = label 0, same as laser here


def test_event_metrics_no_normal_time_is_nan():
    ev = th.event_metrics([0.0, 0.1, 0.2], [1, 1, 1], [0.9, 0.9, 0.1], 0.5, laser=[1, 1, 0])
    assert ev["normal_duration_min"] == 0.0 and math.isnan(ev["false_alarms_per_min"])
    assert ev["per_episode"][0]["delay_s"] == 0.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"t": [0.0, 0.1]}, r"t has 2 values but labels has 3"),
        ({"t": [0.0, np.nan, 0.2]}, r"t must be finite"),
        ({"t": [0.0, 0.2, 0.1]}, r"t must not decrease within a run"),
        ({"laser": [0, 1]}, r"laser has 2 values but labels has 3"),
        ({"T": float("nan")}, r"T must not be NaN"),
        ({"k": 2, "n": 1}, r"k must be <= n"),
    ],
)
def test_event_metrics_errors(kwargs, match):
    args = {"t": [0.0, 0.1, 0.2], "labels": [0, 1, 1], "scores": [0.1, 0.9, 0.9], "T": 0.5}
    args.update(kwargs)
    with pytest.raises(AVPDataError, match=match):
        th.event_metrics(**args)


@pytest.mark.parametrize("seed", range(6))
def test_sweep_counts_equal_scikit_learns_shifted_by_one(seed):
    from sklearn.metrics import confusion_matrix_at_thresholds

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400))
    y = rng.integers(0, 2, n) if seed else np.ones(n, dtype=int)  # seed 0: one class only
    s = rng.random(n).round(int(rng.integers(1, 4)))  # many ties
    sw = th.sweep(y, s)
    _tn, fps, _fn, tps, thr = confusion_matrix_at_thresholds(y, s, pos_label=1)
    # sklearn: score >= t, descending; ours: score > T, ascending, -inf first
    assert (sw.thresholds[1:] == thr[::-1]).all() and sw.thresholds[0] == -np.inf
    assert (sw.fp[:-1] == np.rint(fps[::-1])).all() and (sw.tp[:-1] == np.rint(tps[::-1])).all()
    assert sw.tp[-1] == sw.fp[-1] == 0
    assert (sw.tn == sw.n_neg - sw.fp).all() and (sw.fn == sw.n_pos - sw.tp).all()
