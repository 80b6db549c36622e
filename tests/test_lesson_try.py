"""Every "Try:" of app.ipynb, done as written on the bundled data, with its promised effect.

One test per instruction, ``test_try_N_...`` for the notebook's "**Try N:**" (a test below
checks that each has one); widget-level, no browser. Results come from the shipped results
where they exist (a look-up), so only naive Bayes without ArmDisarm is trained here.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ipywidgets")

from avpviz import dataset, store
from avpviz.ui import (
    AppState,
    DataPanel,
    ModelPanel,
    ReplayPanel,
    ThresholdPanel,
    TrainPanel,
)

REPO = Path(__file__).resolve().parents[1]

# The bundled data (89k rows): the model panel's charts and one training take ~1 min in all.
pytestmark = pytest.mark.slow


@pytest.fixture(autouse=True)
def _train_in_process(monkeypatch, tmp_path):
    monkeypatch.setenv("AVPVIZ_TRAIN_IN_PROCESS", "1")
    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def bundled():
    ds = dataset.bundled_dataset()
    return ds, store.shipped_results(fingerprint=ds.fingerprint())


@pytest.fixture
def state(bundled):
    ds, results = bundled
    return AppState(dataset=ds, dataset_label="bundled simulated QCar data", results=dict(results))


def notebook_tries() -> list[str]:
    """The "Try:" paragraphs of app.ipynb, in page order."""
    nb = json.loads((REPO / "app.ipynb").read_text())
    text = "\n".join("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "markdown")
    return re.findall(r"\*\*Try(?: \d+)?:\*\*[^\n]*(?:\n(?!\n)[^\n]*)*", text)


def test_every_try_of_the_notebook_has_its_test():
    tries = notebook_tries()
    numbers = [int(m) for t in tries for m in re.findall(r"\*\*Try (\d+):", t)]
    assert numbers == list(range(1, len(tries) + 1)), tries  # numbered, none unnumbered
    tested = {int(name.split("_")[2]) for name in globals() if re.match(r"test_try_\d+_", name)}
    assert tested == set(numbers)


def _f1(train: TrainPanel, key: str) -> float:
    return train.last.summary[key]["f1"]["mean"]


def _train(train: TrainPanel, keys, features="paper", cv="stratified", armed=True):
    train.models.value = tuple(keys)
    train.features.value = features
    train.cv.value = cv
    train.include_armed.value = armed
    train.button.click()
    assert train.error.value == "", train.error.value


# --------------------------------------------------------------------------- 1 Data


def test_try_1_audit_says_computed_on_the_driving_subsets(state):
    panel = DataPanel(state)
    table = panel.audit.value
    rows = {r[0]: r for r in re.findall(r"<tr><td>(sim-[\w-]+)</td>(.*?)</tr>", table)}
    assert set(rows) == {"sim-normal", "sim-attack-1", "sim-attack-2"}
    assert rows["sim-normal"][1].endswith("<td>computed</td>")
    assert rows["sim-attack-1"][1].endswith("<td>computed</td>")
    assert rows["sim-attack-2"][1].endswith("<td>cannot tell (never moves)</td>")


# --------------------------------------------------------------------------- 2 Model


def test_try_2_paper_matrices_unstable_textbook_stable(state):
    panel = ModelPanel(state, lazy=True)
    paper, textbook = panel.matrices.value.split("</div>")[:2]
    assert "paper:" in paper and "avp-badge-bad" in paper  # positive eigenvalues
    assert "textbook:" in textbook and "avp-badge-ok" in textbook
    eig = [float(x) for x in re.findall(r"eigenvalues ([+-][\d.]+)", paper)]
    assert eig and max(eig) > 0
    panel.convention.value = "textbook"
    assert 'font-weight:bold">textbook:' in panel.matrices.value


def test_try_3_physical_preset_paper_free_run_leaves_the_chart(state):
    panel = ModelPanel(state).reveal()
    # Table II's preset: both stay small over this window (nothing clipped)
    assert "clipped" not in panel.free_text.value
    panel.preset.value = "physical"
    text = panel.free_text.value
    assert re.search(r"paper peak \|v_y\| [\d.e+]+ \(clipped in the chart\)", text)
    assert not re.search(r"textbook peak \|v_y\| [\d.e+-]+ \(clipped", text)
    assert "leaves the chart" in text


def test_try_4_paper_range_is_parked_here_and_the_panel_opens_where_it_drives(state):
    panel = ModelPanel(state).reveal()
    assert panel.subset.value == "sim-normal"
    note = panel.paper_range.value
    assert "The paper plots samples 5000-5200" in note and "stands still there" in note
    lo, hi = panel.range.value
    frame = state.dataset["sim-normal"].frame
    assert f"opened on samples {lo}-{hi}" in note
    assert (frame["v_x"].iloc[lo : hi + 1] > 0.3).all()  # it drives where it opens
    assert frame["v_x"].iloc[5000:5201].abs().max() < 1e-6  # and stands at the paper's


def test_try_5_literal_equation_16_estimates_worst(state):
    panel = ModelPanel(state).reveal()

    def rmse_vy():
        return float(
            re.search(r"<td>v_y \[m/s\]</td><td>([\d.e+-]+)</td>", panel.residual.value)[1]
        )

    found = {}
    for label in panel.method.options:
        panel.method.value = label
        found[label] = rmse_vy()
    exact, euler, literal = found.values()
    assert literal > 3 * exact and literal > 3 * euler


# --------------------------------------------------------------------------- 3 Train


def test_try_6_random_forest_loses_much_more_than_naive_bayes_with_runs_held_out(state):
    train = TrainPanel(state).reveal()
    _train(train, ["nb", "rf"], cv="stratified")
    assert "looked up" in train.run_summary.value  # shipped: nothing trained
    strat = {k: _f1(train, k) for k in ("nb", "rf")}
    _train(train, ["nb", "rf"], cv="runs")
    runs = {k: _f1(train, k) for k in ("nb", "rf")}
    assert strat["rf"] - runs["rf"] > 0.15  # the shuffled folds flattered RF
    assert abs(strat["nb"] - runs["nb"]) < 0.03  # NB hardly moves
    assert f"{runs['rf']:.3f} ±" in train.metrics.value  # the table shows it


def test_try_7_time_blocks_make_the_folds_disagree(state):
    train = TrainPanel(state).reveal()
    _train(train, ["lr"], cv="runs")
    runs_std = train.last.summary["lr"]["f1"]["std"]
    _train(train, ["lr"], cv="blocked")
    blocked_std = train.last.summary["lr"]["f1"]["std"]
    assert blocked_std > 3 * runs_std
    assert f"± {blocked_std:.3f}" in train.metrics.value
    assert "none of" in train.metrics.value or "only" in train.metrics.value  # the fold coverage


def test_try_8_physics_features_win_back_part_of_the_drop(state):
    train = TrainPanel(state).reveal()
    _train(train, ["rf"], features="paper", cv="runs")
    paper = _f1(train, "rf")
    _train(train, ["rf"], features="physics", cv="runs")
    assert _f1(train, "rf") > paper + 0.1


def test_try_9_without_armdisarm_naive_bayes_trades_misses_for_false_alarms(state):
    train = TrainPanel(state).reveal()
    thr = ThresholdPanel(state).reveal()
    _train(train, ["nb"], cv="runs", armed=True)
    thr.slider.value = 0.5
    with_armed = thr.view.sweep.at(0.5)
    # with ArmDisarm NB misses the whole driving attack subset and flags the parked one
    assert with_armed.fn >= state.dataset["sim-attack-1"].rows * 0.95
    _train(train, ["nb"], cv="runs", armed=False)  # trained now (not shipped)
    assert "trained now" in train.run_summary.value and "no ArmDisarm" in train.run_summary.value
    assert state.current == ("paper/runs/no-armed", "nb")
    without = thr.view.sweep.at(0.5)
    assert without.fp > 5 * with_armed.fp and without.fn < with_armed.fn / 2
    assert f"FP = {without.fp:,}" in thr.fpfn.value


# --------------------------------------------------------------------------- 4 Threshold


def _readout(thr):
    text = thr.fpfn.value
    return {k: int(v.replace(",", "")) for k, v in re.findall(r"\b(FP|FN) = ([\d,]+)", text)}


def test_try_10_raising_t_trades_false_alarms_for_misses(state):
    thr = ThresholdPanel(state).reveal()
    assert state.current == ("paper/stratified", "rf")  # the page's opening: the paper's setup
    thr.slider.value = 0.2
    low = _readout(thr)
    thr.slider.value = 0.8
    high = _readout(thr)
    assert high["FP"] < low["FP"] and high["FN"] > low["FN"]


def test_try_11_a_dearer_false_alarm_pushes_t_up(state):
    thr = ThresholdPanel(state).reveal()
    thr.cost.value = 1.0
    thr.min_cost.click()
    t1 = thr.slider.value
    thr.cost.value = 10.0
    thr.min_cost.click()
    assert thr.slider.value > t1 + 0.05
    assert f"T = {thr.slider.value:.3f}" in thr.choice.value
    thr.cost.value = -1.0  # refused, not clamped: T stays
    thr.min_cost.click()
    assert "must be a number of 0 or more" in thr.choice_error.value
    assert thr.cost.value == -1.0


def test_try_12_target_false_alarm_rate_is_met(state):
    thr = ThresholdPanel(state).reveal()
    thr.false_alarm_target.value = 0.01
    thr.meet_false_alarm_target.click()
    r = thr.view.sweep.at(thr.slider.value)
    assert r.fpr <= 0.01
    assert f"FP rate = {r.fpr:.4f}" in thr.fpfn.value


def test_try_13_margin_slider_fills_the_table_iv_row(state):
    thr = ThresholdPanel(state).reveal()
    thr.margin.value = (0.3, 0.7)
    first = re.search(r"<tbody><tr>(.*?)</tr>", thr.margin_table.value)[1]
    assert "0.3 - 0.7" in first
    rows = thr.view.margin_rows(0.3, 0.7)
    assert f"{rows[0]['normal_misclassified']:,} / {rows[0]['n_normal']:,}" in first


def test_try_14_runs_held_out_curves_lie_below_the_papers(state):
    thr = ThresholdPanel(state).reveal()
    thr.compare.dropdown.value = ("paper/runs", "rf")
    auc = [float(np.trapezoid(v.roc["tpr"], v.roc["fpr"])) for v in (thr.view, thr.compared_view)]
    assert auc[0] - auc[1] > 0.1
    roc = thr._charts[2].spec
    names = {row["model"] for rows in roc["datasets"].values() for row in rows if "model" in row}
    # the legend says which scheme each curve is (not "Random Forest (1) / (2)")
    assert any("stratified" in n for n in names) and any("runs held out" in n for n in names)


# --------------------------------------------------------------------------- 5 Replay


def _pooled_per_min(events: str) -> float:
    return float(
        re.search(r"normal runs pooled: \d+ alarm onsets in [\d.]+ min \(([\d.]+) per", events)[1]
    )


def test_try_15_k_of_n_cuts_false_alarms_and_keeps_the_episodes(state):
    rep = ReplayPanel(state).reveal()
    before = _pooled_per_min(rep.events.value)
    detected = rep.events.value.count("<td>yes</td>")
    rep.n.value = 10
    rep.k.value = 5
    after = _pooled_per_min(rep.events.value)
    assert after < before / 3
    assert rep.events.value.count("<td>yes</td>") == detected  # every episode still caught


def test_model_menus_are_grouped_and_hold_only_this_datas_results(state):
    from avpviz.ui.labels import model_options

    thr = ThresholdPanel(state, lazy=True)
    labels = list(thr.chooser.dropdown._options_labels)
    assert labels == [text for text, _v in model_options(state.results)]
    groups = [text.split(" · ")[0] for text in labels]
    assert groups == sorted(groups, key=["classifier", "rule", "detector"].index)
    assert any(
        t.startswith("detector · Isolation Forest (normal only) · physics features") for t in labels
    )
    state.results = {}  # other data: nothing of these results is offered
    assert thr.chooser.dropdown._options_labels == ()
