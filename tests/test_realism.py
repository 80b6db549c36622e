"""Realism comparison: the simulated moving-attack subset against the real file."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from avpviz import realism, simulate
from avpviz.dataset import read_log
from avpviz.errors import AVPDataError


@pytest.fixture(scope="module")
def sim_attack() -> pd.DataFrame:
    rows = simulate.DEFAULT_ROWS["attack1"]
    return simulate.simulate_subset("attack1", rows, seed=simulate.DEFAULT_SEED)


def test_default_moving_attack_is_within_tolerance_of_the_real_file(sim_attack, real_attack_file):
    rows = realism.compare(sim_attack, read_log(real_attack_file))
    failed = [
        f"{r['metric']}: sim {r['sim']:.4g} real {r['real']:.4g} ±{r['tolerance']}"
        for r in rows
        if not r["ok"]
    ]
    assert not failed, "; ".join(failed)


def test_compare_files_reads_both(tmp_path, real_attack_file):
    paths = simulate.write_dataset(tmp_path, rows={"normal": 400, "attack1": 3000, "attack2": 400})
    rows = realism.compare_files(paths["attack1"], real_attack_file)
    assert [r["metric"] for r in rows] == [m[0] for m in realism.METRICS]


def test_rows_have_the_documented_keys(sim_attack):
    rows = realism.compare(sim_attack, sim_attack)
    for r in rows:
        assert set(r) == {"metric", "unit", "sim", "real", "tolerance", "ok"}
        assert isinstance(r["ok"], bool)
    # a log compared with itself is within every tolerance
    assert all(r["ok"] for r in rows)


def test_a_different_testbed_fails(sim_attack):
    # Slower logging (2x the step) and no steering clip: the comparison must notice.
    other = sim_attack.copy()
    other["t"] = other["t"] * 2
    other["delta"] = other["delta"] * 0.5
    rows = {r["metric"]: r for r in realism.compare(other, sim_attack)}
    assert not rows["median time step"]["ok"]
    assert not rows["steering max |delta|"]["ok"]


def test_measure_sees_the_sampling(sim_attack):
    m = realism.measure(sim_attack)
    assert m["median time step"] == pytest.approx(1.7, abs=0.05)
    assert m["steering update period (median)"] == pytest.approx(8.4, abs=0.5)
    assert m["distance update period (median)"] == pytest.approx(10.0, abs=1.0)
    assert 0 <= m["distance 0 or empty"] <= 1


def test_format_comparison_is_a_table(sim_attack):
    text = realism.format_comparison(realism.compare(sim_attack, sim_attack))
    lines = text.splitlines()
    assert lines[0].startswith("| metric")
    assert len([ln for ln in lines if ln.startswith("| ")]) == len(realism.METRICS) + 1
    assert lines[-1] == f"{len(realism.METRICS)} of {len(realism.METRICS)} within tolerance"


def test_uncomputable_metric_is_not_ok(sim_attack):
    still = sim_attack.copy()
    still["delta"] = 0.1  # steering never changes: no update period
    rows = {r["metric"]: r for r in realism.compare(still, sim_attack)}
    assert np.isnan(rows["steering update period (median)"]["sim"])
    assert rows["steering update period (median)"]["ok"] is False


@pytest.mark.parametrize(
    ("sim", "message"),
    [
        ("not a frame", "must be a pandas DataFrame"),
        (pd.DataFrame({"t": [0.0, 1.0]}), "lacks column"),
        (
            pd.DataFrame({c: [0.0] for c in ("t", "v_x", "d_obs", "delta", "v_cmd", "throttle")}),
            "fewer than 2 rows",
        ),
    ],
)
def test_bad_input_raises(sim, message, sim_attack):
    with pytest.raises(AVPDataError, match=message):
        realism.compare(sim, sim_attack)
