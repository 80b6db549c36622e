"""The behaviour panel's sentence: zero predictor, and what computed lateral states mean."""

from __future__ import annotations

import numpy as np
from conftest import synthetic_log

from avpviz import vehicle
from avpviz.dataset import behaviour_note


def test_zero_rmse_is_the_rms():
    assert vehicle.zero_rmse(np.array([3.0, -4.0, np.nan])) == np.sqrt(12.5)
    assert np.isnan(vehicle.zero_rmse(np.array([np.nan])))


def test_note_on_computed_states_and_the_textbook_v_y():
    frame = synthetic_log(600, label=1)  # lateral states computed as in the real files
    worse = {
        "v_y": {"model": 2.0, "previous": 1.0, "zero": 0.5},
        "r": {"model": 3, "previous": 4, "zero": 5},
    }
    text = behaviour_note(frame, worse, "textbook")
    assert "v_y: model 2, previous sample 1, predicting 0 0.5 m/s, best 0" in text
    assert "r: model 3, previous sample 4, predicting 0 5 rad/s, best the model" in text
    assert "The audit finds the lateral states computed, not sensed" in text
    assert "cannot validate a dynamics model" in text
    assert "its -v_x r term is fed the logged yaw rate" in text
    better = {"v_y": {"model": 0.1, "previous": 1.0, "zero": 0.5}}
    assert "-v_x r term" not in behaviour_note(frame, better, "textbook")
    assert "-v_x r term" not in behaviour_note(frame, worse, "paper")


def test_note_on_sensed_states():
    frame = synthetic_log(600, label=1)
    frame["v_y"] = frame["v_y"] + 0.05 * np.random.default_rng(0).standard_normal(600)
    text = behaviour_note(frame, {"v_y": {"model": 1, "previous": 1, "zero": 1}}, "textbook")
    assert "does not find the lateral states computed" in text
    assert "cannot validate" not in text


def test_model_panel_shows_the_zero_predictor_and_the_note(tmp_path):
    from conftest import to_real_csv

    from avpviz import dataset
    from avpviz.ui import AppState, ModelPanel

    path = tmp_path / "attack.csv"
    to_real_csv(synthetic_log(1500, seed=2, label=1), path)
    state = AppState(dataset=dataset.Dataset().load(path), dataset_label="test")
    panel = ModelPanel(state)
    panel.reveal()
    panel.range.value = (100, 400)
    assert "zero-predictor RMSE" in panel.residual.value
    shown = state.dataset["attack.csv"].frame.iloc[100:401]
    assert f"{vehicle.zero_rmse(shown['r'].to_numpy()):.4g}" in panel.residual.value
    assert "avp-behaviour-note" in panel.behaviour_note._dom_classes
    assert "cannot validate a dynamics model" in panel.behaviour_note.value
