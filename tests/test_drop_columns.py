"""Column ablation: names and presets, the features, the cache key, cross-validation, the CLI."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import synthetic_log

from avpviz import evaluate, features, simulate
from avpviz.dataset import bundled_dataset
from avpviz.errors import AVPDataError
from avpviz.features import STANDING_CAR_COLUMNS, build_features, parse_drop_columns


def test_parse_names_headers_and_the_preset():
    assert parse_drop_columns("") == ()
    assert parse_drop_columns("ArmDisarm, LongitudinalSpeed (m/s)") == ("armed", "v_x")
    assert parse_drop_columns(["throttle", "Yaw Angle"]) == ("psi", "throttle")
    assert parse_drop_columns("standing-car") == STANDING_CAR_COLUMNS
    assert set(STANDING_CAR_COLUMNS) == {"armed", "v_des", "v_x", "v_y", "v", "throttle", "psi"}
    with pytest.raises(AVPDataError, match="cannot drop 'Timestamp': not one of the paper"):
        parse_drop_columns("Timestamp")
    with pytest.raises(AVPDataError, match="cannot drop 'speedy'"):
        parse_drop_columns("speedy")
    with pytest.raises(AVPDataError, match="cannot drop every column"):
        parse_drop_columns(features.PAPER_COLUMNS)


def test_build_features_drops_columns_and_refuses_physics_inputs():
    frame = synthetic_log(400, label=1)
    full = build_features(frame, "paper")
    less = build_features(frame, "paper", drop_columns="standing-car")
    assert less.names == [n for n in full.names if n not in STANDING_CAR_COLUMNS]
    np.testing.assert_array_equal(less.X, full.X[:, [full.names.index(n) for n in less.names]])
    # ArmDisarm, desired speed and yaw angle are not physics inputs: droppable with "all"
    a = build_features(frame, "all", drop_columns="ArmDisarm,psi")
    assert "armed" not in a.names and "psi" not in a.names
    with pytest.raises(AVPDataError, match="physics features are computed from v_x"):
        build_features(frame, "physics", drop_columns="v_x")


def test_cache_key_unchanged_without_drops_and_different_with():
    args = ("fp", "paper", True, (60, 300), "runs", 60, 0, 5)
    assert evaluate.cv_key(*args) == evaluate.cv_key(*args, ())
    assert evaluate.cv_key(*args, ("armed",)) != evaluate.cv_key(*args)
    assert evaluate.cv_key(*args, ("armed", "v_x")) != evaluate.cv_key(*args, ("armed",))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    simulate.write_dataset(d, seed=5, rows={"normal": 2400, "attack1": 1200, "attack2": 1200})
    return bundled_dataset(d)


def test_cross_validate_without_the_standing_car_columns(tiny, tmp_path):
    full = evaluate.cross_validate(tiny, ["rule"], cv="runs", cache_dir=tmp_path)
    less = evaluate.cross_validate(
        tiny, ["rule"], cv="runs", cache_dir=tmp_path, drop_columns="standing-car"
    )
    assert less.drop_columns == STANDING_CAR_COLUMNS
    assert not set(less.feature_names) & set(STANDING_CAR_COLUMNS)
    assert less.entries["rule"] != full.entries["rule"]
    assert "without armed, v_des, v_x, v_y, v, psi, throttle" in evaluate.table_iii(less)
    # the learnt rule no longer uses a dropped column (with them, ties between exact
    # zeros decide which standing-car column a fold picks)
    standing = ("ArmDisarm", "DesiredSpeed", "LongitudinalSpeed", "LateralSpeed",
                "MeasuredSpeed", "YawAngle", "Throttle")  # fmt: skip
    assert any(c in evaluate.rule_text(full, "rule") for c in standing)
    assert not any(c in evaluate.rule_text(less, "rule") for c in standing)
    assert evaluate.CVResult.from_json(less.to_json(scores=True)).drop_columns == less.drop_columns


def _real_names(tmp_path, seed=5):
    import gzip
    import shutil

    src = tmp_path / "sim"
    simulate.write_dataset(src, seed=seed, rows={"normal": 2400, "attack1": 1200, "attack2": 1200})
    out = tmp_path / "real-names"
    out.mkdir()
    for sim, real in (
        ("sim-normal.csv.gz", "AVP-Normal-Dataset.csv"),
        ("sim-attack-1.csv.gz", "AVP-Abnormal-Dataset-1.csv"),
        ("sim-attack-2.csv.gz", "AVP-Abnormal-Dataset-2.csv"),
    ):
        with gzip.open(src / sim, "rb") as f, open(out / real, "wb") as g:
            shutil.copyfileobj(f, g)
    return out


@pytest.mark.slow
def test_cli_drop_columns_changes_the_output(tmp_path, capsys, monkeypatch):
    import json

    from avpviz import cli

    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path / "cache"))
    d = _real_names(tmp_path)
    base = ["reproduce", "--data", str(d), "--models", "nb,rule", "--cv", "runs"]
    assert cli.main([*base, "--json", str(tmp_path / "a.json")]) == 0
    full = capsys.readouterr().out
    assert (
        cli.main([*base, "--drop-columns", "standing-car", "--json", str(tmp_path / "b.json")]) == 0
    )
    less = capsys.readouterr().out
    assert full != less
    assert "without armed, v_des, v_x, v_y, v, psi, throttle" in less
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert b["results"]["runs"]["drop_columns"] == list(STANDING_CAR_COLUMNS)
    assert a["verdict"]["key"] == "verdict" and a["verdict"]["text"].startswith("Runs held out")
    kinds = [r["kind"] for r in a["scenarios"]["runs"]["nb"]["rows"]]
    assert set(a["importance"]["runs"]) == {"nb", "rule"}
    assert set(a["importance"]["runs"]["rule"]) == set(a["results"]["runs"]["feature_names"])
    assert kinds == ["moving", "parked", "normal"]
    assert cli.main([*base, "--drop-columns", "Timestamp"]) == 2
    assert "cannot drop 'Timestamp'" in capsys.readouterr().err


def test_moving_car_only_keeps_normal_and_moving_subsets(tiny):
    from avpviz.dataset import moving_car_only

    m = moving_car_only(tiny)
    assert sorted(m.names) == ["sim-attack-1", "sim-normal"]
    with pytest.raises(AVPDataError, match="no attack subset of a moving car"):
        moving_car_only(tiny.remove("sim-attack-1"))
    with pytest.raises(AVPDataError, match="no normal subset"):
        moving_car_only(tiny.remove("sim-normal"))
    r = evaluate.cross_validate(m, ["nb", "rule"], cv="runs", cache=False)
    assert set(r.scenarios.values()) == {"moving", "normal"}


# --------------------------------------------------------------------------- importance


def test_fold_importance_known_answer_and_seeded():
    from avpviz.models import make_model

    rng = np.random.default_rng(0)
    X = rng.standard_normal((3000, 3))
    y = (X[:, 1] > 0.3).astype(int)
    rule = make_model("rule").fit(X[:2000], y[:2000])
    imp = evaluate.fold_importance(rule, X[2000:], y[2000:], seed=1)
    assert imp[0] == 0.0 and imp[2] == 0.0  # columns the rule does not look at
    assert imp[1] > 0.3  # shuffling its column costs ROC AUC
    assert imp == evaluate.fold_importance(rule, X[2000:], y[2000:], seed=1)
    assert evaluate.fold_importance(rule, X[2000:], np.zeros(1000, int), seed=1) is None


@pytest.mark.slow
def test_importance_is_cached_with_the_results(tiny, tmp_path):
    a = evaluate.cross_validate(tiny, ["rule", "nb"], cv="runs", cache_dir=tmp_path)
    b = evaluate.cross_validate(tiny, ["rule", "nb"], cv="runs", cache_dir=tmp_path)
    assert b.cached == {"rule": True, "nb": True}
    for k in ("rule", "nb"):
        ia, ib = evaluate.mean_importance(a, k), evaluate.mean_importance(b, k)
        assert ia is not None and ia == ib
        assert set(ia) == set(a.feature_names)
    off = evaluate.cross_validate(tiny, ["nb"], cv="runs", cache=False, importance=False)
    assert evaluate.mean_importance(off, "nb") is None
