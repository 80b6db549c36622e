"""Per-scenario rates, the verdict, the rule finding and the normal-class note, on known inputs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from avpviz import findings, scenarios
from avpviz.dataset import Dataset, make_subset, scenario_kinds
from avpviz.errors import AVPDataError
from avpviz.evaluate import CVResult, summarize

# 10 moving-attack rows, 10 parked-attack rows, 20 normal rows
SUBSET = np.array(["mov"] * 10 + ["park"] * 10 + ["norm"] * 20, dtype=object)
Y = np.r_[np.ones(20, int), np.zeros(20, int)]
KINDS = {"mov": "moving", "park": "parked", "norm": "normal"}


def _scores(moving: int, parked: int, normal: int) -> np.ndarray:
    """Scores flagging the first ``moving`` / ``parked`` / ``normal`` rows of each subset."""
    s = np.full(40, 0.1)
    s[:moving] = 0.9
    s[10 : 10 + parked] = 0.9
    s[20 : 20 + normal] = 0.9
    return s


def _result(scores: dict, f1: dict, rule="attack if ArmDisarm <= 0.5", laser=None, kinds=KINDS):
    per_fold = {}
    for k, f in f1.items():
        m = {"precision": f, "recall": f, "f1": f, "accuracy": f, "roc_auc": f, "pr_auc": f}
        if k == "rule":
            m["rule"] = rule
        per_fold[k] = [dict(m), dict(m)]
    keys = list(scores)
    return CVResult(
        scheme="recordings",
        feature_set="paper",
        seed=0,
        models=keys,
        y=Y,
        run=np.repeat([0, 1, 2], [10, 10, 20]),
        subset=SUBSET,
        t=np.arange(40) / 600.0,
        laser=laser,
        fold=np.arange(40) % 2,
        scores=scores,
        per_fold=per_fold,
        summary={k: summarize(per_fold[k]) for k in keys},
        fit_seconds=dict.fromkeys(keys, 0.0),
        predict_seconds=dict.fromkeys(keys, 0.0),
        notes=dict.fromkeys(keys, ""),
        thresholds=dict.fromkeys(keys, 0.5),
        scenarios=dict(kinds),
    )


def _data(normal_origin="simulated", attack_origin="real"):
    ds = Dataset()
    for name, label in (("mov", 1), ("park", 1), ("norm", 0)):
        n = int(np.sum(SUBSET == name))
        f = pd.DataFrame({"t": np.arange(n) / 600.0, "label": label, "run": 0})
        origin = normal_origin if name == "norm" else attack_origin
        if origin == "simulated":
            f["laser"] = 0
        ds = ds.add(make_subset(f, name, label, {"origin": origin}))
    return ds


# --------------------------------------------------------------------------- scenarios


def test_scenario_rates_known_shares_moving_first_and_grid():
    r = _result({"nb": _scores(3, 10, 4)}, {"nb": 0.5})
    rates = scenarios.scenario_rates(r, "nb")
    assert rates.names == ("mov", "park", "norm")
    rows = rates.at()
    assert [(x["kind"], x["flagged"], x["rows"]) for x in rows] == [
        ("moving", 3, 10),
        ("parked", 10, 10),
        ("normal", 4, 20),
    ]
    assert rows[0]["share"] == 0.3 and rows[2]["share"] == 0.2
    grid = np.array([0.0, 0.1, 0.5, 0.9, 1.0])
    counts = rates.on_grid(grid)
    assert counts.shape == (3, 5)
    for j, T in enumerate(grid):
        np.testing.assert_array_equal(counts[:, j], rates.flagged(T))
    assert counts[:, 1].tolist() == [3, 10, 4]  # 0.1 itself is not above 0.1
    assert counts[:, 0].tolist() == [10, 10, 20]
    with pytest.raises(AVPDataError, match="model 'xgb' is not in this result"):
        scenarios.scenario_rates(r, "xgb")
    with pytest.raises(AVPDataError, match="threshold grid must be finite"):
        rates.on_grid([np.nan])


def test_scenario_kinds_from_rows():
    frame = pd.DataFrame(
        {
            "subset": ["a"] * 10 + ["b"] * 10 + ["c"] * 10,
            "label": [1] * 20 + [0] * 10,
            "v_x": [1.0] * 10 + [0.0] * 9 + [1.0] + [0.0] * 10,
        }
    )
    # "b" stands still on 90 % of rows: not more than PARKED_SHARE, so moving
    assert scenario_kinds(frame) == {"a": "moving", "b": "moving", "c": "normal"}
    frame.loc[19, "v_x"] = 0.01
    assert scenario_kinds(frame) == {"a": "moving", "b": "parked", "c": "normal"}
    with pytest.raises(AVPDataError, match="need the 'label' and 'v_x' columns"):
        scenario_kinds(frame.drop(columns="v_x"))


def test_scenario_episodes_per_subset():
    laser = np.r_[np.zeros(2), np.ones(3), np.zeros(5), np.ones(10), np.zeros(20)].astype(np.int8)
    s = _scores(0, 10, 0)
    s[3] = 0.9  # one flagged row inside the moving episode (rows 2-4), 1 sample after onset
    r = _result({"nb": s}, {"nb": 0.5}, laser=laser)
    eps = scenarios.scenario_episodes(r, "nb")
    assert eps["mov"]["episodes"] == 1 and eps["mov"]["detected"] == 1
    assert eps["mov"]["delay_median_s"] == pytest.approx(1 / 600.0)
    assert eps["park"] == {"episodes": 1, "detected": 1, "delay_median_s": 0.0, "delay_max_s": 0.0}
    assert scenarios.scenario_episodes(_result({"nb": s}, {"nb": 0.5}), "nb") is None


# --------------------------------------------------------------------------- the verdict


def test_verdict_names_shares_rule_and_simulated_normal_subset():
    r = _result(
        {"lr": _scores(2, 10, 4), "nb": _scores(5, 10, 2), "rule": _scores(0, 10, 0)},
        {"lr": 0.6, "nb": 0.7, "rule": 0.8},
    )
    v = findings.verdict({("paper", "recordings"): r}, _data("simulated"))
    assert v.text.startswith(
        "Recordings held out, laser on a moving car (mov; paper features): the best classifier, "
        "NB, flags 50.0% of its attack rows at 10.0% false alarms"
    )
    assert (
        "the best single-column rule (attack if ArmDisarm <= 0.5 (every fold)), 0.0% at 0.0%"
        in v.text
    )
    assert "On the parked car the best classifier, NB, flags 100.0% of its rows" in v.text
    assert "rests on the simulated normal subset norm" in v.source_text
    assert "real subset mov" in v.source_text and "park" not in v.source_text
    # the normal subset real: no such note
    assert (
        "rests on" not in findings.verdict({("paper", "recordings"): r}, _data("real")).source_text
    )


def test_verdict_says_when_the_best_flags_less_than_normal():
    r = _result({"lr": _scores(1, 10, 4), "nb": _scores(2, 10, 6)}, {"lr": 0.6, "nb": 0.7})
    v = findings.verdict({("paper", "runs"): r}, _data("real"))
    assert v.text.startswith("Runs held out (the parked recording cut into chunks)")
    assert "no better than flagging rows at random" in v.text
    assert "no rule was trained beside it" in v.text


def test_verdict_prefers_recordings_and_needs_a_moving_subset():
    a = _result({"lr": _scores(1, 10, 4)}, {"lr": 0.6})
    b = _result({"lr": _scores(9, 10, 0)}, {"lr": 0.9})
    v = findings.verdict({("paper", "runs"): a, ("paper", "recordings"): b}, _data())
    assert v.text.startswith("Recordings held out") and "flags 90.0%" in v.text
    no_moving = _result({"lr": _scores(1, 10, 4)}, {"lr": 0.6}, kinds={"norm": "normal"})
    assert findings.verdict({("paper", "recordings"): no_moving}, _data()) is None


def test_rule_finding_only_when_a_rule_matches_or_beats():
    wins = _result(
        {"lr": _scores(2, 10, 4), "nb": _scores(5, 10, 2), "rule": _scores(0, 10, 0)},
        {"lr": 0.6, "nb": 0.7, "rule": 0.7},
    )
    f = findings.rule_vs_classifiers({("paper", "runs"): wins}, _data())
    assert f is not None
    assert "A single-column rule matches or beats every classifier" in f.text
    assert (
        "the rule (attack if ArmDisarm <= 0.5 (every fold)) F1 0.700, the best classifier NB 0.700"
        in f.text
    )
    loses = _result(
        {"lr": _scores(2, 10, 4), "nb": _scores(5, 10, 2), "rule": _scores(0, 10, 0)},
        {"lr": 0.6, "nb": 0.7, "rule": 0.69},
    )
    assert findings.rule_vs_classifiers({("paper", "runs"): loses}, _data()) is None
    data = _data("real")
    keys = [x.key for x in findings.protocol_findings({("paper", "runs"): wins}, data)]
    assert "rule_beats_classifiers" in keys
    keys = [x.key for x in findings.protocol_findings({("paper", "runs"): loses}, data)]
    assert "rule_beats_classifiers" not in keys


def test_normal_dependent_findings_say_the_normal_class_is_simulated():
    r = _result({"lr": _scores(2, 10, 4), "rule": _scores(0, 10, 0)}, {"lr": 0.6, "rule": 0.7})
    sim = findings.protocol_findings({("paper", "runs"): r}, _data("simulated", "simulated"))
    real = findings.protocol_findings({("paper", "runs"): r}, _data("real"))
    f_sim = {f.key: f for f in sim}["rule_beats_classifiers"]
    f_real = {f.key: f for f in real}["rule_beats_classifiers"]
    assert "rests on the simulated normal subset norm" in f_sim.source_text
    assert "rests on" not in f_real.source_text


def test_paper_check_rf_recall():
    c = {x["key"]: x for x in findings.paper_checks()}["rf_recall"]
    assert "RF 0.894, below SVC 0.913 and NB 0.923" in c["check"]
    assert "2 classifiers have a higher recall than RF" in c["check"]
