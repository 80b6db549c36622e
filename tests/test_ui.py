"""Panels without a browser: state changes, error lines, the threshold readout."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import synthetic_log, to_real_csv

pytest.importorskip("ipywidgets")

from avpviz import dataset, vehicle
from avpviz import threshold as th
from avpviz.ui import AppState, DataPanel, ModelPanel, ThresholdPanel, TrainPanel
from avpviz.ui.upload import UPLOAD_LIMIT


@pytest.fixture
def small_state(tmp_path):
    """Two small subsets (normal and attack), no shipped results."""
    normal, attack = tmp_path / "normal.csv", tmp_path / "attack.csv"
    to_real_csv(synthetic_log(1500, seed=1, label=0, gaps=(700,)), normal)
    to_real_csv(synthetic_log(1500, seed=2, label=1, gaps=(500,)), attack)
    ds = dataset.Dataset().load(normal).load(attack)
    return AppState(dataset=ds, dataset_label="test files")


def test_bad_upload_shows_one_line_and_keeps_dataset(small_state):
    panel = DataPanel(small_state)
    before = small_state.dataset
    panel.uploader.simulate_upload("broken.csv", b"Timestamp (s),ArmDisarm\n1,2,3\n")
    assert small_state.dataset is before
    assert "broken.csv: " in panel.error.value
    assert panel.error.layout.display is None  # visible
    assert "Traceback" not in panel.error.value


def test_upload_above_limit_is_refused_with_the_limit(small_state):
    panel = DataPanel(small_state)
    before = small_state.dataset
    panel.uploader.simulate_upload("huge.csv", b"x" * (UPLOAD_LIMIT + 1))
    assert small_state.dataset is before
    assert "above the 8 MiB upload limit" in panel.error.value


def test_good_upload_adds_subset(small_state, tmp_path):
    panel = DataPanel(small_state)
    path = tmp_path / "more.csv"
    to_real_csv(synthetic_log(400, seed=5, label=None), path)
    panel.upload_label.value = "attack"
    panel.uploader.simulate_upload("more.csv", path.read_bytes())
    assert small_state.dataset.names == ["normal.csv", "attack.csv", "more.csv"]
    assert small_state.dataset["more.csv"].label == 1
    assert panel.error.value == ""


def test_invalid_vehicle_parameter_keeps_previous_params(small_state):
    panel = ModelPanel(small_state)
    before = small_state.params
    panel.fields["m"].value = -1.0
    assert small_state.params == before
    assert "VehicleParams.m must be a finite positive number" in panel.error.value
    panel.fields["m"].value = 3.0
    assert small_state.params.m == 3.0
    assert panel.error.value == ""


def test_convention_shows_stability(small_state):
    panel = ModelPanel(small_state)
    small_state.params = vehicle.QCAR_PAPER
    assert "unstable" in panel.matrices.value and "avp-badge-ok" in panel.matrices.value


def test_train_then_threshold_readout_matches_library(small_state):
    train = TrainPanel(small_state)
    panel = ThresholdPanel(small_state)
    train.models.value = ("nb",)
    train.button.click()
    assert train.error.value == ""
    assert "F1 score" in train.metrics.value
    assert panel.view is not None
    for T in (0.2, 0.5, 0.9):
        panel.slider.value = T
        result = next(iter(small_state.results.values()))
        scores = result.scores["nb"]
        mask = np.isfinite(scores)
        r = th.sweep(result.y[mask], scores[mask]).at(T)
        text = panel.fpfn.value
        assert f"FP = {r.fp:,}" in text and f"FN = {r.fn:,}" in text
        assert f"FP rate = {r.fpr:.4f}" in text
        # the rates chart's lines are the readout's rates (pooled), not a fold median
        rates_chart = panel._charts[1].spec
        rows = [row for values in rates_chart["datasets"].values() for row in values]
        at_half = {r["rate"]: r["value"] for r in rows if "value" in r and abs(r["T"] - 0.5) < 1e-9}
        pooled = th.sweep(result.y[mask], scores[mask]).at(0.5)
        assert at_half == pytest.approx({"FP rate": pooled.fpr, "FN rate": pooled.fnr})


def test_train_without_both_classes_says_so(small_state):
    small_state.dataset = small_state.dataset.remove("normal.csv")
    train = TrainPanel(small_state)
    train.button.click()
    assert "training needs normal and attack data" in train.error.value


def test_training_more_models_keeps_the_earlier_ones(small_state, tmp_path, monkeypatch):
    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path))
    train = TrainPanel(small_state)
    train.models.value = ("nb",)
    train.button.click()
    train.models.value = ("lr",)
    train.button.click()
    (label,) = small_state.results
    assert label == "paper/stratified"
    assert small_state.results[label].models == ["nb", "lr"]  # kept for the other panels
    assert train.last.models == ["lr"]  # this run holds the chosen model only
    assert "done" in train.progress_text.value and train.progress.value == train.progress.max
    assert "trained now" in train.run_summary.value
    assert small_state.current == (label, "lr")  # every panel now shows it
    # the same settings again: precomputed (the cache), said so, no time claimed
    train.button.click()
    assert train.last.cached["lr"]
    assert "precomputed with these settings" in train.run_summary.value
    assert "precomputed" in train.metrics.value
    train.recompute.click()  # really trains
    assert not train.last.cached["lr"] and "trained now" in train.run_summary.value


def test_replay_follows_threshold_and_reports_episodes(small_state):
    from avpviz.ui import ReplayPanel

    train = TrainPanel(small_state)
    train.models.value = ("nb",)
    train.button.click()
    replay = ReplayPanel(small_state)
    assert replay.run.value is not None
    small_state.threshold = 0.3  # no event loop here: applied at once
    assert replay._chart.params.threshold == 0.3
    # the synthetic logs carry no laser column: the panel says why there are no delays
    assert "No per-row laser ground truth" in replay.events.value


def test_charts_share_one_copy_of_the_vega_bundle():
    import altair as alt

    from avpviz.ui import common

    spec = alt.Chart(alt.Data(values=[{"x": 1}])).mark_point().encode(x="x:Q")
    a, b = common.chart_widget(spec), common.chart_widget(spec, "avp-extra")
    assert isinstance(a, alt.JupyterChart) and "avp-extra" in b._dom_classes
    bundle = alt.JupyterChart._esm  # what enable_offline() put there
    assert len(bundle) > 100_000
    # each chart carries a small shim; the one loader widget carries the bundle
    assert len(a._esm) < 2_000 and len(b._esm) < 2_000
    assert common._loader.source == bundle
    assert isinstance(b, common.shared_bundle_chart_class())
