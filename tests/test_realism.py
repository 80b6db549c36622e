"""Realism suite: it passes where logs share a testbed and fails on broken logs."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from conftest import REAL_DIR, to_real_csv

from avpviz import cli, realism, simulate
from avpviz.dataset import read_log
from avpviz.errors import AVPDataError

REAL = {"attack1": REAL_DIR / "AVP-Abnormal-Dataset-1.csv", "attack2": REAL_DIR / "AVP-Abnormal-Dataset-2.csv"}  # fmt: skip


def _real(kind: str) -> pd.DataFrame:
    if not REAL[kind].is_file():
        pytest.skip(f"real AVP file not present at {REAL[kind]}")
    return read_log(REAL[kind])


@pytest.fixture(scope="module")
def sim_attack() -> pd.DataFrame:
    rows = simulate.DEFAULT_ROWS["attack1"]
    return simulate.simulate_subset("attack1", rows, seed=simulate.DEFAULT_SEED)


def _failed(rows: list[dict]) -> set[str]:
    return {r["metric"] for r in rows if not r["ok"]}


# --------------------------------------------------------------------------- broken logs


def _reversed(f: pd.DataFrame) -> pd.DataFrame:
    # Every signal runs backwards; the clock still runs forwards.
    out = f.copy()
    for c in f.columns:
        if c not in ("t", "run"):
            out[c] = f[c].to_numpy()[::-1]
    return out


def _shuffled_distance(f: pd.DataFrame) -> pd.DataFrame:
    # Distance readings in 0.1 s blocks (60 rows) put in random order, and
    # the speed command re-gated on them so "v_cmd 0 iff distance 0" still holds.
    out = f.copy()
    d = f["d_obs"].to_numpy()
    n = d.size // 60 * 60
    blocks = d[:n].reshape(-1, 60)[np.random.default_rng(0).permutation(n // 60)]
    d = np.concatenate([blocks.ravel(), d[n:]])
    v_set = float(np.median(f["v_cmd"][f["v_cmd"] > 0]))
    out["d_obs"] = d
    out["v_cmd"] = np.where(d > 0, v_set, 0.0)
    return out


def _frozen_steering(f: pd.DataFrame) -> pd.DataFrame:
    out = f.copy()
    out["delta"] = out["delta_cmd"] = float(np.median(f["delta"]))
    return out


def _slow_clock(f: pd.DataFrame) -> pd.DataFrame:
    # Logged at half the rate: every step twice as long.
    out = f.copy()
    t = f["t"].to_numpy()
    out["t"] = t[0] + 2.0 * (t - t[0])
    return out


def _noise_speed(f: pd.DataFrame) -> pd.DataFrame:
    out = f.copy()
    v = f["v_x"].to_numpy()
    noise = np.random.default_rng(1).normal(v.mean(), v.std(), v.size)
    out["v_x"] = out["v"] = noise
    return out


def _unheld_distance(f: pd.DataFrame) -> pd.DataFrame:
    # A new distance on every row (no 10 ms camera frames), same values.
    out = f.copy()
    d = f["d_obs"].to_numpy()
    valid = d > 0
    d = d.copy()
    d[valid] = np.random.default_rng(2).permutation(d[valid])
    out["d_obs"] = d
    return out


def _stops_at_zero(f: pd.DataFrame) -> pd.DataFrame:
    # A controller that logs exact zeros at rest (the old simulator).
    out = f.copy()
    rest = np.abs(f["v_x"]) < 0.01
    out.loc[rest, ["v_x", "v", "throttle"]] = 0.0
    return out


def _no_clip(f: pd.DataFrame) -> pd.DataFrame:
    out = f.copy()
    out["delta"] = out["delta_cmd"] = 0.6 * f["delta"]
    return out


def _continuous(f: pd.DataFrame) -> pd.DataFrame:
    # The runs joined into one log (gaps removed).
    out = f.drop(columns=[c for c in ("run",) if c in f]).copy()
    t = f["t"].to_numpy()
    dt = np.diff(t)
    dt[dt > 1.0] = 0.0017
    out["t"] = t[0] + np.concatenate([[0.0], np.cumsum(dt)])
    return out


BROKEN = {
    "time-reversed": (_reversed, {"throttle vs speed change in the next 0.1 s"}),
    "distance shuffled in 0.1 s blocks, command re-gated": (
        _shuffled_distance,
        {
            "command - speed vs speed change in the next 0.05 s",
            "valid reading, autocorrelation at 0.5 s",
        },
    ),
    "frozen steering": (_frozen_steering, {"steering update period (median)"}),
    "half the sampling rate": (_slow_clock, {"median time step"}),
    "noise in place of speed": (_noise_speed, {"v_x autocorrelation at 0.1 s"}),
    "distance not held between camera frames": (
        _unheld_distance,
        {"distance update period (median)", "d_obs repeats the previous row"},
    ),
    "exact zeros at rest": (_stops_at_zero, {"v_x exactly 0", "throttle exactly 0"}),
    "steering never reaches the clip": (_no_clip, {"steering max |delta|"}),
    "runs joined into one log": (_continuous, {"runs per 10,000 rows"}),
}


@pytest.mark.parametrize("name", BROKEN)
def test_a_broken_simulated_log_is_rejected(name, sim_attack):
    make, expected = BROKEN[name]
    rows = realism.compare(make(sim_attack), sim_attack, two_sample=False)
    assert expected <= _failed(rows), _failed(rows)
    assert not realism.passed(rows)


#: What the broken logs miss beyond both the tolerance and the real runs' spread (the
#: verdict of ``compare(spread=...)``): as above, except the runs joined into one log,
#: whose runs per 10,000 rows the spread of the real file's five runs of 1.3-12 s covers
#: (a resample of its shortest run five times reads 12); a log with no gaps has none.
BEYOND_SPREAD = {
    **{name: expected for name, (_, expected) in BROKEN.items()},
    "runs joined into one log": {"gap between runs (median)", "run duration (median)"},
}


@pytest.fixture(scope="module")
def sim_spread(sim_attack) -> dict:
    return realism.run_spread(sim_attack)


@pytest.mark.slow  # the spread of the simulated file's runs (its fixture) takes ~5 s
@pytest.mark.parametrize("name", BROKEN)
def test_a_broken_simulated_log_fails_the_verdict_with_the_spread(name, sim_attack, sim_spread):
    # The verdict with the spread lets a metric through within the real runs' spread;
    # no broken log gets through it. (The AUC could only add a failure.)
    make, _ = BROKEN[name]
    rows = realism.compare(make(sim_attack), sim_attack, two_sample=False, spread=sim_spread)
    assert BEYOND_SPREAD[name] <= {r["metric"] for r in rows if not r["within_spread"]}
    assert not realism.passed(rows)


@pytest.fixture(scope="module")
def real_moving_spread() -> tuple[pd.DataFrame, dict]:
    real = _real("attack1")
    return real, realism.run_spread(real)


@pytest.mark.slow  # the spread of the real file's runs (its fixture) takes ~5 s
@pytest.mark.parametrize("name", BROKEN)
def test_a_broken_real_log_fails_the_verdict_with_the_spread(name, real_moving_spread):
    real, spread = real_moving_spread
    make, _ = BROKEN[name]
    rows = realism.compare(make(real), real, two_sample=False, spread=spread)
    assert BEYOND_SPREAD[name] <= {r["metric"] for r in rows if not r["within_spread"]}
    assert not realism.passed(rows)


@pytest.mark.parametrize("name", BROKEN)
def test_a_broken_real_log_is_rejected(name):
    real = _real("attack1")
    make, expected = BROKEN[name]
    rows = realism.compare(make(real), real, two_sample=False)
    assert expected <= _failed(rows), _failed(rows)


@pytest.mark.slow  # two forests' two-sample tests, ~1 s
def test_the_two_sample_test_sees_a_broken_log(sim_attack):
    # 1,000 of each log's rows and 20 trees (default 6,000 and 60: the CLI test and the
    # bundled-data verdicts run those): AUC 0.958 here, 0.960 with 60 trees, 0.959 with
    # 2,000 rows, 0.97 with 6,000, and 0.5 for the log against itself in every case
    # (2026-12-22); a twentieth of the default forests' cost
    broken = _noise_speed(sim_attack)
    small = {"max_rows": 1000, "n_estimators": 20}
    assert realism.two_sample_auc(broken, sim_attack, **small)["auc"] > 0.9
    # the same log against itself: the forest cannot do better than chance
    assert realism.two_sample_auc(sim_attack, sim_attack, **small)["auc"] < 0.6


# --------------------------------------------------------------------------- real halves


@pytest.mark.parametrize("kind", ["attack1", "attack2"])
def test_a_real_file_passes_against_itself_on_testbed_metrics(kind):
    # First half against second half: every property of the car, controller
    # and logger agrees; the scenario metrics (testbed=False) need not.
    real = _real(kind).drop(columns="run")
    n = len(real) // 2
    rows = realism.compare(
        real.iloc[:n].reset_index(drop=True), real.iloc[n:].reset_index(drop=True), two_sample=False
    )
    failed = [r["metric"] for r in rows if r["testbed"] and not r["ok"]]
    assert not failed, failed


@pytest.mark.parametrize("kind", ["attack1", "attack2"])
def test_a_real_file_passes_against_itself(kind):
    real = _real(kind)
    rows = realism.compare(real, real, two_sample=False)
    assert realism.passed(rows)


# --------------------------------------------------------------------------- the rows


def test_rows_have_the_documented_keys(sim_attack):
    rows = realism.compare(sim_attack, sim_attack, two_sample=False)
    for r in rows:
        assert set(r) == {
            "metric",
            "unit",
            "sim",
            "real",
            "tolerance",
            "kind",
            "why",
            "testbed",
            "ok",
        }
        assert isinstance(r["ok"], bool) and r["why"]
    assert realism.passed(rows)  # the two-sample row: tests/test_realism_verdict.py


def test_metric_that_applies_to_one_log_only_is_not_ok(sim_attack):
    still = sim_attack.copy()
    still["delta"] = 0.1  # steering never changes: no update period
    rows = {r["metric"]: r for r in realism.compare(still, sim_attack, two_sample=False)}
    assert np.isnan(rows["steering update period (median)"]["sim"])
    assert rows["steering update period (median)"]["ok"] is False


def test_metric_that_applies_to_neither_is_ok():
    m = realism.METRICS[0]
    assert m.ok(float("nan"), float("nan"))
    assert not m.ok(float("nan"), 1.7)


def test_factor_tolerance():
    m = next(m for m in realism.METRICS if m.kind == "factor")
    assert m.ok(0.1, 0.1 * m.tolerance)
    assert not m.ok(0.1, 0.1 * m.tolerance * 1.01)
    assert not m.ok(0.0, 0.1)


def test_format_comparison_is_a_table(sim_attack):
    rows = realism.compare(sim_attack, sim_attack, two_sample=False)
    lines = realism.format_comparison(rows).splitlines()
    assert lines[0].startswith("| metric")
    assert len([ln for ln in lines if ln.startswith("| ")]) == len(realism.METRICS) + 1
    n = len(realism.METRICS)
    assert lines[-3:] == [
        f"{n} of {n} metrics within tolerance",
        "The two-sample test was not run: the verdict covers the metrics only.",
        "Verdict: realistic (rule: every metric within the tolerance)",
    ]


@pytest.mark.parametrize(
    ("sim", "message"),
    [
        ("not a frame", "must be a pandas DataFrame"),
        (pd.DataFrame({"t": [0.0, 1.0]}), "lacks column"),
        (
            pd.DataFrame({c: [0.0] for c in ("t", "v_x", "d_obs", "delta", "v_cmd", "throttle")}),
            "fewer than 2 rows",
        ),
        (
            pd.DataFrame(
                {c: [1.0, 0.0] for c in ("t", "v_x", "d_obs", "delta", "v_cmd", "throttle")}
            ),
            "non-decreasing",
        ),
    ],
)
def test_bad_input_raises(sim, message, sim_attack):
    with pytest.raises(AVPDataError, match=message):
        realism.compare(sim, sim_attack)


def test_two_sample_bad_input(sim_attack):
    with pytest.raises(AVPDataError, match="lacks Table I column"):
        realism.two_sample_auc(sim_attack.drop(columns="psi"), sim_attack)
    with pytest.raises(AVPDataError, match="n_folds must be an integer"):
        realism.two_sample_auc(sim_attack, sim_attack, n_folds=1)
    with pytest.raises(AVPDataError, match="fewer than 50 rows"):
        realism.two_sample_auc(sim_attack.iloc[:20], sim_attack)


# --------------------------------------------------------------------------- CLI


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cmp")
    # 2,000 moving rows: the CLI's forests cost a third of what 4,000 cost, with the same
    # margins (AUC of the file against itself 0.5, its halves 0.67; 0.66 with 4,000)
    paths = simulate.write_dataset(d, rows={"normal": 400, "attack1": 2000, "attack2": 400})
    good = paths["attack1"]
    broken = d / "broken.csv"
    to_real_csv(_frozen_steering(read_log(good)).drop(columns="run"), broken)
    return good, broken


@pytest.mark.slow  # the CLI's two-sample test and halves on 2,000 rows, ~3 s
def test_compare_cli_exit_status_and_json(files, capsys):
    good, broken = files
    assert cli.main(["compare", str(good), str(good), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["passed"] is True and 0.3 < out["auc"] <= out["halves_auc"]
    assert out["verdict"]["passed"] is True and out["verdict"]["auc"] == out["auc"]
    assert len(out["metrics"]) == len(realism.METRICS) + 1
    assert {"metric", "sim", "real", "tolerance", "ok", "why"} <= set(out["metrics"][0])
    assert cli.main(["compare", str(broken), str(good), "--no-two-sample"]) == 1
    text = capsys.readouterr().out
    assert "steering update period (median)" in text and "NO" in text
    assert text.strip().splitlines()[-1].startswith("Verdict: NOT realistic")


def test_compare_cli_bad_input(files, tmp_path, capsys):
    good, _ = files
    missing = tmp_path / "nope.csv"
    assert cli.main(["compare", str(missing), str(good)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope.csv" in err[0]


def test_the_rank_autocorrelation_is_pandas_ranks_to_the_bit():
    """realism._acf ranks each row once for both sides of its pairs (one sort of the log);
    it gives the float of the rank correlation of pandas' ranks of the two sides together:
    ties (held signals, 0/1), empty readings, -0.0 beside 0.0, runs, with or without the
    sort passed in."""

    def reference(x, run, lag):  # the definition: pandas' ranks of the pairs' values
        a, b = x[:-lag], x[lag:]
        ok = (run[:-lag] == run[lag:]) & np.isfinite(a) & np.isfinite(b)
        r = pd.Series(np.concatenate([a[ok], b[ok]])).rank().to_numpy()
        a, b = r[: ok.sum()], r[ok.sum() :]
        if a.size < 10 or np.std(a) < 1e-9 or np.std(b) < 1e-9:
            return float("nan")
        return float(np.corrcoef(a, b)[0, 1])

    rng = np.random.default_rng(0)
    for i in range(60):
        n = int(rng.integers(30, 3000))
        x = [
            rng.standard_normal(n),
            np.round(np.cumsum(rng.standard_normal(n)) / 3),  # held levels: many ties
            (rng.random(n) < 0.6).astype(float),  # two values
            np.where(rng.random(n) < 0.2, np.nan, rng.choice([-0.0, 0.0, 1.0, 2.5], n)),
        ][i % 4]
        run = np.repeat(np.arange(4), -(-n // 4))[:n] if i % 3 else np.zeros(n, int)
        lag = int(rng.integers(1, n // 2))
        want = reference(x, run, lag)
        for got in (realism._acf(x, run, lag), realism._acf(x, run, lag, np.argsort(x))):
            assert got == want or (np.isnan(got) and np.isnan(want)), (i, got, want)
