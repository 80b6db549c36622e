"""The real runs' spread: resampling a log's own runs, with known answers."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from conftest import to_real_csv

from avpviz import cli, realism, simulate
from avpviz.dataset import segment_runs
from avpviz.errors import AVPDataError


@pytest.fixture(scope="module")
def one_run() -> pd.DataFrame:
    """The longest run of a small simulated moving-attack subset, from t = 0."""
    f = simulate.simulate_subset("attack1", 8000, seed=3)
    run = segment_runs(f["t"].to_numpy())
    longest = np.bincount(run).argmax()
    r = f[run == longest].reset_index(drop=True)
    r["t"] = r["t"] - r["t"].iloc[0]
    return r.drop(columns="run", errors="ignore")


def _log(runs: list[pd.DataFrame], gaps: list[float]) -> pd.DataFrame:
    """Runs one after the other, separated by ``gaps`` [s]; no run column (derived)."""
    parts, start = [], 0.0
    for i, r in enumerate(runs):
        r = r.copy()
        r["t"] = r["t"] - r["t"].iloc[0] + start
        parts.append(r)
        if i < len(gaps):
            start = r["t"].iloc[-1] + gaps[i]
    return pd.concat(parts, ignore_index=True)


def _slow(r: pd.DataFrame) -> pd.DataFrame:
    r = r.copy()
    r["v_x"] = 0.5 * r["v_x"]
    return r


def test_resample_keeps_the_runs_and_the_gaps(one_run):
    log = _log([one_run, _slow(one_run), one_run.iloc[:900]], [10.0, 17.0])
    out = realism.resample_runs(log, np.random.default_rng(0))
    assert np.unique(out["run"]).size == 3
    t = out["t"].to_numpy()
    starts = [np.flatnonzero(out["run"].to_numpy() == k)[0] for k in range(3)]
    ends = [np.flatnonzero(out["run"].to_numpy() == k)[-1] for k in range(3)]
    assert [round(t[starts[1]] - t[ends[0]], 9), round(t[starts[2]] - t[ends[1]], 9)] == [
        10.0,
        17.0,
    ]
    originals = [
        g.reset_index(drop=True) for _, g in log.groupby(segment_runs(log["t"].to_numpy()))
    ]
    for k in range(3):
        slot = out[out["run"] == k].drop(columns=["t", "run"]).reset_index(drop=True)
        assert any(len(slot) == len(o) and slot.equals(o.drop(columns="t")) for o in originals), (
            f"slot {k} is not one of the log's runs"
        )


@pytest.mark.slow
def test_identical_runs_have_no_spread(one_run):
    log = _log([one_run] * 4, [12.0] * 3)
    spread = realism.run_spread(log, n_resamples=30)
    for m in realism.METRICS:
        if np.isfinite(spread[m.name]):
            assert spread[m.name] == pytest.approx(1.0 if m.kind == "factor" else 0.0, abs=1e-9), (
                m.name
            )


@pytest.mark.slow
def test_spread_is_the_deviation_the_resamples_reach(one_run):
    # Two runs, the second at half the speed: a resample reads the log's top
    # speed unless both slots draw the slow run (1 in 4), and then half of it.
    log = _log([one_run, _slow(one_run)], [12.0])
    top = float(one_run["v_x"].max())
    boot = realism.run_bootstrap(log, 200, 0)  # the resamples run_spread draws; drawn once
    high = realism.run_spread(log, quantile=0.95, resamples=boot)["speed max"]
    low = realism.run_spread(log, quantile=0.5, resamples=boot)["speed max"]
    assert high == pytest.approx(0.5 * top)
    assert low == 0.0


@pytest.mark.slow
def test_same_seed_same_spread(one_run):
    log = _log([one_run, _slow(one_run), one_run.iloc[:1200]], [10.0, 15.0])
    a = realism.run_spread(log, n_resamples=20, seed=4)
    b = realism.run_spread(log, n_resamples=20, seed=4)
    assert json.dumps(a) == json.dumps(b)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_resamples": 0}, "n_resamples must be a positive integer"),
        ({"n_resamples": 2.5}, "n_resamples must be a positive integer"),
        ({"quantile": 0.0}, r"quantile must lie in \(0, 1\]"),
        ({"quantile": 1.5}, r"quantile must lie in \(0, 1\]"),
    ],
)
def test_bad_arguments(one_run, kwargs, message):
    log = _log([one_run, one_run], [12.0])
    with pytest.raises(AVPDataError, match=message):
        realism.run_spread(log, **kwargs)


def test_a_continuous_log_has_no_run_spread(one_run):
    with pytest.raises(AVPDataError, match="at least 2 runs, got 1"):
        realism.run_spread(one_run)
    # compare keeps the fixed tolerances for it, and says so
    rows = realism.compare(one_run, one_run, two_sample=False, spread=True)
    assert all(np.isnan(r["spread"]) and r["within_spread"] == r["ok"] for r in rows)
    assert all(r["spread_note"] == realism.CONTINUOUS_NOTE for r in rows)
    verdict = realism.verdict(rows)
    assert verdict["rule"] == "every metric within the tolerance"
    assert realism.CONTINUOUS_NOTE in verdict["notes"]
    # and a continuous log that is off is still off
    broken = one_run.copy()
    broken["delta"] = 0.0
    rows = realism.compare(broken, one_run, two_sample=False, spread=True)
    assert not realism.passed(rows)
    assert "delta exactly 0" in {r["metric"] for r in rows if not r["within_spread"]}


@pytest.mark.slow
def test_the_verdict_takes_a_miss_within_the_spread(one_run):
    # The real log: a run and the same run at half speed. A log of the slow run
    # twice is a file of the real car's own runs (a quarter of the resamples):
    # its top speed is half the real one, beyond the 0.25 m/s tolerance and
    # within the spread, on every metric.
    real = _log([one_run, _slow(one_run)], [12.0])
    sim = _log([_slow(one_run), _slow(one_run)], [12.0])
    fixed = realism.compare(sim, real, two_sample=False)
    assert "speed max" in {r["metric"] for r in fixed if not r["ok"]}
    assert not realism.passed(fixed)
    rows = realism.compare(
        sim, real, two_sample=False, spread=realism.run_spread(real, n_resamples=60)
    )
    assert all(r["within_spread"] for r in rows)
    assert realism.passed(rows)
    verdict = realism.verdict(rows)
    assert verdict["rule"] == "every metric within the tolerance or the real runs' 95 % spread"
    assert verdict["metrics_ok"] == len(realism.METRICS) > verdict["within_tolerance"]


@pytest.mark.slow
def test_compare_marks_a_difference_beyond_tolerance_and_spread(one_run):
    real = _log([one_run, _slow(one_run), one_run.iloc[:1500]], [10.0, 15.0])
    rows = realism.compare(real, real, two_sample=False, spread=True)
    assert all(r["ok"] and r["within_spread"] for r in rows)
    # the real log's spread, as that call computed it (the same for the next; a given
    # spread is used as is: test_a_precomputed_spread_is_used_as_is)
    spread = {r["metric"]: r["spread"] for r in rows}
    # Steering held at exactly 0: no run of the real log has an exact 0, so
    # no resample does either; the miss is beyond both.
    broken = real.copy()
    broken["delta"] = 0.0
    rows = {r["metric"]: r for r in realism.compare(broken, real, two_sample=False, spread=spread)}
    assert rows["delta exactly 0"]["spread"] == 0.0
    assert not rows["delta exactly 0"]["ok"] and not rows["delta exactly 0"]["within_spread"]
    # the spread never changes a row's own ok, and this log fails either way
    plain = realism.compare(broken, real, two_sample=False)
    assert {r["metric"]: r["ok"] for r in plain} == {k: r["ok"] for k, r in rows.items()}
    assert not realism.passed(plain) and not realism.passed(list(rows.values()))


@pytest.mark.slow  # 2 x 200 resamples, ~5 s
def test_a_precomputed_spread_is_used_as_is(one_run):
    real = _log([one_run, _slow(one_run)], [12.0])
    spread = realism.run_spread(real, n_resamples=200, seed=0)
    a = realism.compare(one_run, real, two_sample=False, spread=True)
    b = realism.compare(one_run, real, two_sample=False, spread=spread)
    assert [r["spread"] for r in a] == pytest.approx([r["spread"] for r in b], nan_ok=True)


@pytest.mark.slow  # the CLI's spread twice (2 x 200 resamples), ~6 s
def test_cli_spread(one_run, tmp_path, capsys):
    real = tmp_path / "real.csv"
    to_real_csv(_log([one_run, _slow(one_run), one_run.iloc[:1500]], [10.0, 15.0]), real)
    assert cli.main(["compare", str(real), str(real), "--no-two-sample", "--spread", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert all("spread" in r and r["within_spread"] for r in out["metrics"])
    assert cli.main(["compare", str(real), str(real), "--no-two-sample", "--spread"]) == 0
    text = capsys.readouterr().out
    assert (
        "real runs' spread" in text
        and f"{len(realism.METRICS)} of {len(realism.METRICS)} within the tolerance or" in text
    )
    single = tmp_path / "single.csv"
    to_real_csv(one_run, single)
    # a continuous REAL: the fixed tolerances, said in the output, not an error
    assert cli.main(["compare", str(single), str(single), "--no-two-sample", "--spread"]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    assert "The real log is one continuous run: no runs to resample" in captured.out
    assert "real runs' spread" not in captured.out.splitlines()[0]  # no spread columns
