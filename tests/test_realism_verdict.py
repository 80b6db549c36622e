"""The realism verdict: no easier to tell from the real file than its halves are from each other.

A simulated log is realistic when every metric is within the tolerance or the
real runs' spread, and its two-sample AUC against the real log is at most the
AUC of the real log's first half against its second half.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import REAL_DIR, REPO

from avpviz import dataset, realism, simulate
from avpviz.dataset import read_log

REAL = {"attack1": REAL_DIR / "AVP-Abnormal-Dataset-1.csv", "attack2": REAL_DIR / "AVP-Abnormal-Dataset-2.csv"}  # fmt: skip


def _real(kind: str) -> pd.DataFrame:
    if not REAL[kind].is_file():
        pytest.skip(f"real AVP file not present at {REAL[kind]}")
    return read_log(REAL[kind])


def _bundled(kind: str) -> pd.DataFrame:
    return read_log(REPO / "data" / simulate.FILE_NAMES[kind])


def _fixed(rows: list[dict]) -> list[dict]:
    """The rows as ``compare`` without ``spread`` gives them."""
    drop = {"spread", "within_spread", "spread_note"}
    return [{k: v for k, v in r.items() if k not in drop} for r in rows]


@pytest.fixture(scope="module")
def small() -> pd.DataFrame:
    """A short simulated moving-attack log (2,400 rows: the forest runs on all of them)."""
    return simulate.simulate_subset("attack1", 2400, seed=5)


@pytest.fixture(scope="module")
def small_halves(small) -> dict:
    return realism.halves_auc(small)


def _yaw_offset(f: pd.DataFrame) -> pd.DataFrame:
    # The yaw angle shifted by 0.05 rad: no metric of the suite reads it, the forest does.
    out = f.copy()
    out["psi"] = f["psi"] + 0.05
    return out


@pytest.mark.slow
def test_a_log_easier_to_tell_apart_than_the_halves_fails_on_the_auc(small, small_halves):
    rows = realism.compare(_yaw_offset(small), small, halves_test=small_halves)
    metrics, test = rows[:-1], rows[-1]
    assert all(r["ok"] for r in metrics)  # the metrics cannot see it
    halves = small_halves["auc"]
    assert test["real"] == test["tolerance"] == halves
    assert test["sim"] > 0.9 > halves + 0.1 and test["ok"] is False
    verdict = realism.verdict(rows)
    assert verdict["passed"] is False
    assert (verdict["auc"], verdict["halves_auc"]) == (test["sim"], halves)
    text = realism.format_comparison(rows)
    assert f"simulated vs real {test['sim']:.3f}" in text and f"second half {halves:.3f}" in text
    assert "easier to tell apart" in text and "no easier" not in text
    assert text.splitlines()[-1].startswith("Verdict: NOT realistic")


@pytest.mark.slow
def test_a_log_no_easier_to_tell_apart_passes_on_the_auc(small, small_halves):
    # The log against itself: the forest cannot tell identical rows apart.
    bar = small_halves
    rows = realism.compare(small, small, halves_test=bar)
    assert set(rows[-1]) == set(rows[0]) | {"importances"}
    assert set(rows[-1]["importances"]) >= {"v_x", "throttle", "delta", "d_obs"}
    assert rows[-1]["metric"].startswith("two-sample AUC") and rows[-1]["kind"] == "max"
    assert rows[-1]["sim"] == pytest.approx(0.5, abs=0.05) and rows[-1]["real"] == bar["auc"]
    assert rows[-1]["ok"] and realism.passed(rows)
    assert "no easier to tell apart" in realism.format_comparison(rows)


def test_halves_are_the_first_and_second_half_of_the_rows(small):
    first, second = realism.halves(small)
    assert len(first) == len(second) == 1200 and "run" not in first
    assert first["t"].iloc[-1] < second["t"].iloc[0]
    pd.testing.assert_frame_equal(
        pd.concat([first, second], ignore_index=True), small.drop(columns="run", errors="ignore")
    )


def test_the_verdict_without_the_two_sample_test_says_so(small):
    verdict = realism.verdict(realism.compare(small, small, two_sample=False))
    assert verdict["auc"] is None and verdict["halves_auc"] is None
    assert verdict["notes"] == [
        "the two-sample test was not run: the verdict covers the metrics only"
    ]


# --------------------------------------------------------------------------- bundled data


@pytest.fixture(scope="module")
def moving_rows() -> list[dict]:
    """``avpviz compare data/sim-attack-1.csv.gz AVP-Abnormal-Dataset-1.csv --spread``'s rows."""
    return realism.compare(_bundled("attack1"), _real("attack1"), spread=True)


@pytest.mark.slow
def test_bundled_moving_attack_is_realistic_with_the_spread(moving_rows):
    # What DATA.md states: one metric out of tolerance (the autocorrelation of
    # "valid reading" at 0.5 s), within the real runs' spread; AUC 0.614 against
    # the real halves' 0.711.
    rows = moving_rows
    assert [r["metric"] for r in rows if not r["ok"]] == ["valid reading, autocorrelation at 0.5 s"]
    assert all(r["within_spread"] for r in rows[:-1])
    verdict = realism.verdict(rows)
    assert verdict["auc"] == pytest.approx(0.614, abs=5e-4)
    assert verdict["halves_auc"] == pytest.approx(0.711, abs=5e-4)
    assert verdict["passed"] and verdict["metrics_ok"] == len(realism.METRICS)
    # on the fixed tolerances alone (compare without --spread) it is not
    assert not realism.passed(_fixed(rows))


@pytest.mark.slow
def test_bundled_parked_attack_is_realistic_with_or_without_the_spread():
    # The parked file is one continuous run: --spread keeps the fixed tolerances.
    real = _real("attack2")
    rows = realism.compare(_bundled("attack2"), real, spread=True)
    verdict = realism.verdict(rows)
    assert verdict["passed"] and realism.CONTINUOUS_NOTE in verdict["notes"]
    assert verdict["metrics_ok"] == verdict["within_tolerance"] == len(realism.METRICS)
    assert verdict["auc"] == pytest.approx(0.475, abs=5e-4)
    assert verdict["halves_auc"] == pytest.approx(0.639, abs=5e-4)
    assert realism.passed(_fixed(rows))
    assert np.isnan(rows[0]["spread"])


def test_a_real_file_pairs_by_its_bytes_whatever_its_name():
    if not REAL["attack1"].is_file():
        pytest.skip(f"real AVP file not present at {REAL['attack1']}")
    sim = dataset.read_subset(
        REPO / "data" / simulate.FILE_NAMES["attack1"], label=1, name="sim-attack-1"
    )
    renamed = dataset.read_subset(REAL["attack1"], name="renamed.csv")
    changed = REAL["attack1"].read_bytes().replace(b"\r\n", b"\n")  # same values, other bytes
    other = dataset.read_subset(changed, name="changed.csv")
    ds = dataset.Dataset((sim, renamed, other))
    assert realism.published(renamed) == "AVP-Abnormal-Dataset-1.csv"
    assert realism.published(other) is None and realism.published(sim) is None
    assert realism.realism_pairs(ds) == [("sim-attack-1", "renamed.csv")]
    # the parked file is not the moving subset's real file
    if not REAL["attack2"].is_file():
        return
    parked = dataset.read_subset(REAL["attack2"])
    assert realism.realism_pairs(ds.add(parked)) == [("sim-attack-1", "renamed.csv")]
