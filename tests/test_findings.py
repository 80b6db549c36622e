"""Findings: each function on a hand-built grid with known numbers, and its source."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from avpviz import findings
from avpviz.dataset import Dataset, make_subset, segment_runs
from avpviz.evaluate import CVResult, summarize


def _result(scheme, feature_set, f1s, y=None, subset=None, fold=None, scores=None, laser=None,
            run=None, gap=0, models=("lr", "nb"), extra=None):  # fmt: skip
    """A CVResult whose per-fold F1 (and other metrics) are given by hand."""
    y = np.array([0, 0, 1, 1]) if y is None else np.asarray(y)
    n = y.size
    per_fold = {}
    for k in models:
        folds = []
        for f in f1s[k]:
            m = {"precision": f, "recall": f, "f1": f, "accuracy": f, "roc_auc": f, "pr_auc": f}
            m.update((extra or {}).get(k, {}))
            folds.append(m)
        per_fold[k] = folds
    return CVResult(
        scheme=scheme,
        feature_set=feature_set,
        seed=0,
        models=list(models),
        y=y,
        run=np.zeros(n, int) if run is None else np.asarray(run),
        subset=np.array(["n"] * n, dtype=object) if subset is None else np.asarray(subset, object),
        t=np.arange(n) / 600.0,
        laser=None if laser is None else np.asarray(laser),
        fold=np.arange(n) % 2 if fold is None else np.asarray(fold),
        scores={k: (np.full(n, 0.9) if scores is None else np.asarray(scores[k])) for k in models},
        per_fold=per_fold,
        summary={k: summarize(per_fold[k]) for k in models},
        fit_seconds={k: 0.0 for k in models},
        predict_seconds={k: 0.0 for k in models},
        notes={k: "" for k in models},
        thresholds={k: 0.99 if k in ("physres", "ocsvm", "iforest") else 0.5 for k in models},
        gap=gap,
    )


def _dataset(origin_sim=True):
    rows = []
    for name, label in (("sim-normal", 0), ("sim-attack-1", 1)):
        f = pd.DataFrame({"t": np.arange(4) / 600.0, "label": label, "armed": [1, 1, 0, 0]})
        f["run"] = 0
        if origin_sim:
            f["laser"] = label
        rows.append(make_subset(f, name, label, {"origin": "simulated" if origin_sim else "real"}))
    ds = Dataset()
    for s in rows:
        ds = ds.add(s)
    return ds


def test_scheme_f1_reports_every_scheme_with_numbers():
    grid = {
        ("paper", "stratified"): _result(
            "stratified", "paper", {"lr": [0.9, 0.9], "nb": [0.7, 0.7]}
        ),
        ("paper", "runs"): _result("runs", "paper", {"lr": [0.6, 0.7], "nb": [0.7, 0.7]}),
    }
    f = findings.scheme_f1(grid, None, "paper")
    assert f.text == (
        "With the paper features the classifiers' mean F1 is 0.800 (stratified) with LR best at "
        "0.900; 0.675 (runs) with NB best at 0.700."
    )
    assert f.source == "data" and f.source_text == "data as loaded"
    assert findings.scheme_f1({k: v for k, v in grid.items() if k[1] == "runs"}, None) is None


def test_stratified_gain_is_not_claimed_for_every_model():
    grid = {
        ("paper", "stratified"): _result(
            "stratified", "paper", {"lr": [0.9, 0.9], "nb": [0.7, 0.7]}
        ),
        ("paper", "runs"): _result("runs", "paper", {"lr": [0.6, 0.6], "nb": [0.695, 0.695]}),
    }
    f = findings.stratified_gain(grid, None, "paper")
    assert "higher under stratified CV for LR (+0.300)" in f.text
    assert "within 0.01 for NB" in f.text


def test_blocked_spread_names_the_folds_that_test_one_subset():
    y = np.array([0, 0, 1, 1, 1, 1])
    subset = ["n", "n", "a", "a", "b", "b"]
    fold = np.array([0, 1, 0, 1, 0, 0])  # fold 1 tests only "a"
    grid = {
        ("paper", "blocked"): _result(
            "blocked", "paper", {"lr": [0.9, 0.1], "nb": [0.5, 0.5]}, y=y, subset=subset, fold=fold
        ),  # fmt: skip
        ("paper", "runs"): _result("runs", "paper", {"lr": [0.6, 0.6], "nb": [0.5, 0.5]}),
    }
    f = findings.blocked_spread(grid, None, "paper")
    assert "(fold 1 only a)" in f.text
    assert "F1 per fold (paper features) swings: 0.90, 0.10" in f.text
    assert "LR's F1 is 0.600 ± 0.000 against 0.500 ± 0.566" in f.text
    # every fold holds every attack subset: nothing to explain
    # (a result is a record, never changed in place: the findings memoize on it)
    b = grid[("paper", "blocked")]
    grid[("paper", "blocked")] = dataclasses.replace(b, fold=np.array([0, 1, 0, 1, 0, 1]))
    assert findings.blocked_spread(grid, None, "paper") is None


def test_trivial_baseline_counts_classifiers_at_or_below_it():
    # attack share 0.5 -> F1 of flagging everything = 2 * 0.5 / 1.5 = 0.667
    grid = {("paper", "runs"): _result("runs", "paper", {"lr": [0.6, 0.6], "nb": [0.8, 0.8]})}
    f = findings.trivial_baseline(grid, None)
    assert f.text.startswith("Flagging every sample as an attack scores F1 = 0.667 here")
    assert "1 of 2 with the paper features" in f.text


def test_laser_off_only_on_simulated_data_and_named_as_an_assumption():
    y = np.array([0, 0, 1, 1, 1, 1])
    laser = np.array([0, 0, 1, 1, 0, 0])  # half the attack rows with the laser off
    scores = {"lr": [0.1, 0.9, 0.9, 0.9, 0.1, 0.9], "nb": [0.1] * 6}
    grid = {("paper", "runs"): _result("runs", "paper", {"lr": [0.9, 0.9], "nb": [0.1, 0.1]},
                                       y=y, laser=laser, scores=scores)}  # fmt: skip
    f = findings.laser_off(grid, _dataset(True))
    assert "50% of the rows labelled attack have the laser off" in f.text
    assert (
        "flags 100% of laser-on rows, 50% of laser-off attack rows and 50% of normal rows" in f.text
    )
    assert f.source == "simulator" and "simulator assumption" in f.source_text
    assert findings.laser_off(grid, _dataset(False)) is None  # real data: no laser column


def test_armdisarm_is_a_simulator_assumption_on_simulated_data():
    f = findings.armdisarm({}, _dataset(True))
    # armed = 0 on 2 of 4 rows of each class: precision 0.50, recall 0.50
    assert "ArmDisarm is 0 on 50% of attack rows and 50% of normal rows" in f.text
    assert "precision 0.50 and recall 0.50" in f.text
    assert f.source == "simulator" and "parked normal runs" in f.text
    real = findings.armdisarm({}, _dataset(False))
    assert real.source == "data" and real.source_text.startswith("data as loaded: real subsets")
    # no normal row disarmed (the bundled mix): the sentence says the mix has no parked normal run
    ds = _dataset(True)
    normal = ds["sim-normal"].frame.assign(armed=1)
    ds = ds.remove("sim-normal").add(make_subset(normal, "sim-normal", 0, {"origin": "simulated"}))
    f = findings.armdisarm({}, ds)
    assert "0% of normal rows" in f.text and "precision 1.00" in f.text
    assert "no normal run parks disarmed" in f.text and "parked normal runs" not in f.text


def test_classifier_findings_skip_a_cell_of_detectors_only():
    # reproduce trains the normal-only detectors on the physics features as a cell of their own
    clf = {"lr": [0.6, 0.6], "nb": [0.8, 0.8]}
    det = _result("runs", "physics", {"ocsvm": [0.7, 0.7]}, models=("ocsvm",))
    grid = {
        ("paper", "stratified"): _result("stratified", "paper", clf),
        ("paper", "runs"): _result("runs", "paper", clf),
        ("physics", "stratified"): _result(
            "stratified", "physics", {"ocsvm": [0.7, 0.7]}, models=("ocsvm",)
        ),  # fmt: skip
        ("physics", "runs"): det,
    }
    assert findings.scheme_f1(grid, None, "physics") is None
    assert findings.physics_vs_paper(grid, None, "runs") is None
    assert findings.stratified_gain(grid, None, "physics") is None
    f = findings.trivial_baseline(grid, None)
    assert "with the physics features" not in f.text and "1 of 2 with the paper features" in f.text
    assert all("nan" not in x.text for x in findings.protocol_findings(grid, None))


def test_neighbour_leak_counts_test_rows_with_a_training_neighbour():
    # folds alternate: every row's neighbour is in the other fold (training)
    grid = {("paper", "stratified"): _result("stratified", "paper", {"lr": [1, 1], "nb": [1, 1]})}
    f = findings.neighbour_leak(grid, None)
    assert f.text.startswith("Under stratified CV 100% of test samples have a neighbour 1.7 ms")
    grid[("paper", "runs")] = _result("runs", "paper", {"lr": [1, 1], "nb": [1, 1]}, gap=60)
    assert "with runs held out, 0% do" in findings.neighbour_leak(grid, None).text


def test_every_finding_in_the_report_names_a_source():
    grid = {
        ("paper", "stratified"): _result(
            "stratified", "paper", {"lr": [0.9, 0.9], "nb": [0.7, 0.7]}
        ),
        ("paper", "runs"): _result("runs", "paper", {"lr": [0.6, 0.7], "nb": [0.7, 0.7]}),
    }
    out = findings.protocol_findings(grid, _dataset(True))
    assert out and all(f.source in {"data", "simulator"} and f.source_text for f in out)
    assert all(set(f.to_json()) >= {"text", "source"} for f in out)


def test_paper_checks_compute_their_numbers():
    checks = {c["key"]: c for c in findings.paper_checks()}
    assert (
        "about 9,000 normal and 8,795 attack (49.4% attack), not 78.1%"
        in checks["table_iv_fold"]["check"]
    )
    assert "misses 10.6% of attacks, about 1,474" in checks["table_iii_vs_iv"]["check"]
    assert "Iz of about 0.044145" in checks["iz"]["check"]
    assert "+0.7407, +1.1610" in checks["eq15_unstable"]["check"]


@pytest.mark.slow
def test_real_vs_simulated_only_when_mixed(tmp_path):
    from conftest import synthetic_log

    ds = Dataset()
    for i, (name, origin) in enumerate((("a", "real"), ("b", "simulated"))):
        f = synthetic_log(1200, seed=i, label=i % 2, gaps=(200, 400, 600, 800, 1000))
        f["run"] = segment_runs(f["t"].to_numpy())
        if origin == "simulated":
            f["v_x"] = f["v_x"] + 3.0  # a simulator that drives 3 m/s faster: easy to tell apart
            f["laser"] = 0
        ds = ds.add(make_subset(f, name, i % 2, {"origin": origin}))
    f = findings.real_vs_simulated({}, ds)
    assert f is not None and "ROC AUC" in f.text
    auc = float(f.text.split("ROC AUC ")[1].split(" ")[0])
    assert auc > 0.9
    assert findings.real_vs_simulated({}, _dataset(True)) is None
