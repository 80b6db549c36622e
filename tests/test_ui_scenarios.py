"""Threshold panel: the per-scenario table follows the slider; the verdict is computed."""

from __future__ import annotations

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
    seen = set()
    for T in (0.05, 0.5, 0.95):
        panel.slider.value = T
        html = panel.scenarios.value
        rows = scenarios.scenario_rates(result, key).at(T)
        assert rows[0]["kind"] == "moving"  # the moving-car attack first
        for r in rows:
            assert f"{r['flagged']:,} / {r['rows']:,}" in html
        assert html.index("laser on a moving car") < html.index("normal driving")
        seen.add(html)
    assert len(seen) > 1  # the table changed when the slider moved
    assert "Recordings held out, laser on a moving car (attack.csv" in panel.verdict.value
    assert "avp-verdict" in panel.verdict._dom_classes
    assert "avp-scenarios" in panel.scenarios._dom_classes
