"""Threshold panel: the per-scenario table follows the slider; the verdict is computed."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import synthetic_log, to_real_csv

from avpviz import dataset, scenarios
from avpviz.ui import AppState, ThresholdPanel, TrainPanel


@pytest.fixture
def state(tmp_path, monkeypatch):
    monkeypatch.setenv("AVPVIZ_TRAIN_IN_PROCESS", "1")
    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path / "cache"))
    normal, attack = tmp_path / "normal.csv", tmp_path / "attack.csv"
    to_real_csv(synthetic_log(1500, seed=1, label=0, gaps=(300, 600, 900, 1200)), normal)
    to_real_csv(synthetic_log(1500, seed=2, label=1, gaps=(300, 600, 900, 1200)), attack)
    ds = dataset.Dataset().load(normal).load(attack)
    return AppState(dataset=ds, dataset_label="test files")


@pytest.mark.slow
def test_scenario_table_moves_with_the_slider_and_verdict_is_shown(state):
    train = TrainPanel(state)
    panel = ThresholdPanel(state)
    panel.reveal()
    assert panel.verdict.value.count("Verdict") == 1 and "Needs a classifier" in panel.verdict.value
    train.models.value = ("nb", "rule")
    train.cv.value = "recordings"
    train.button.click()
    assert train.error.value == ""
    result = next(iter(state.results.values()))
    key = state.current[1]
    # the page's table: rows flagged per scenario at every slider position, moving car first
    header = panel.slider.header
    scen = header["scenarios"][0]
    rates = scenarios.scenario_rates(result, key)
    assert scen["names"] == list(rates.names) and rates.kinds[0] == "moving"
    assert scen["labels"][0] == "laser on a moving car"
    G = header["steps"] + 1
    buf = np.frombuffer(panel.slider.table, dtype="<i4")
    flagged = buf[2 * G * len(header["names"]) :][: len(scen["names"]) * G].reshape(-1, G)
    np.testing.assert_array_equal(flagged, rates.on_grid(np.arange(G) / header["steps"]))
    assert len({tuple(flagged[:, k]) for k in (50, 500, 950)}) > 1  # it moves with T
    assert "Recordings held out, laser on a moving car (attack.csv" in panel.verdict.value
    assert "avp-verdict" in panel.verdict._dom_classes
    # the Train results hold the same shares, per model at its own threshold
    at = scenarios.scenario_rates(result, "rule").at()
    assert "avp-train-scenarios" in train.metrics.value
    assert f"<td>{at[0]['share']:.1%}</td>" in train.metrics.value


@pytest.mark.slow
def test_drop_columns_preset_train_importance_and_share_link(state):
    from avpviz.features import STANDING_CAR_COLUMNS

    train = TrainPanel(state)
    train.reveal()
    assert "does not hide a standing car" in train.include_armed.description
    train.drop_preset.click()
    assert train.drop.value == (
        "ArmDisarm, DesiredSpeed, LongitudinalSpeed, LateralSpeed, MeasuredSpeed, YawAngle, "
        "Throttle"
    )
    train.models.value = ("nb",)
    train.cv.value = "runs"
    train.button.click()
    assert train.error.value == ""
    label = "paper/runs/drop-" + "+".join(STANDING_CAR_COLUMNS)
    assert label in state.results
    assert state.results[label].drop_columns == STANDING_CAR_COLUMNS
    assert "avp-importance" in train.importance_box._dom_classes
    assert len(train.importance_box.children) == 2  # heading and chart
    # the share link carries the dropped columns, and a link asks for them back
    q = state.query()
    assert "drop=armed,v_des,v_x,v_y,v,psi,throttle" in q
    state.current = None
    assert state.apply_query(q) == []
    assert state.current == (label, "nb")
    msgs = state.apply_query("model=nb&cv=runs&drop=Throttle")
    assert state.requested == ("nb", "paper", "runs", ("throttle",), True)  # True: with ArmDisarm
    assert "under runs CV without throttle is not trained" in msgs[0]
    assert train.drop.value == "throttle"
    bad = state.apply_query("model=nb&cv=runs&drop=Timestamp")
    assert any("drop='Timestamp'" in m and "cannot drop 'Timestamp'" in m for m in bad)
    train.drop.value = "nonsense"
    train.button.click()
    assert "cannot drop &#x27;nonsense&#x27;" in train.error.value


def test_importance_data_known_answer():
    from avpviz import charts
    from avpviz.errors import AVPDataError

    d = charts.importance_data(
        {"NB": {"a": 0.1, "b": -0.3}, "RULE": {"a": 0.0, "b": 0.0}, "X": None}
    )
    assert list(dict.fromkeys(d["feature"])) == ["b", "a"]  # largest |drop| first
    assert set(d["model"]) == {"NB", "RULE"}
    assert charts.importance_bars({"NB": {"a": 0.1}}).to_dict()["mark"]["type"] == "bar"
    with pytest.raises(AVPDataError, match="no permutation importance"):
        charts.importance_data({"NB": None})
