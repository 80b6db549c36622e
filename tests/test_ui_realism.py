"""The Data panel's realism verdict: simulated subsets judged against their real files.

No real file is needed: a simulated log written without its simulator
columns and named as the real file stands in for it ("a file of that name").
"""

from __future__ import annotations

import pandas as pd
import pytest

from avpviz import dataset, realism, schema, simulate
from avpviz.ui import AppState, DataPanel
from avpviz.ui.data import realism_cells

SIM_ONLY = [c.name for c in schema.SIM_COLUMNS]


def _csv(frame: pd.DataFrame, real: bool) -> bytes:
    """``frame`` as a file; ``real``: without the simulator's columns (read back as real)."""
    data = simulate.to_csv_bytes(frame)
    if not real:
        return data
    # the simulator's columns are the last ones: cut them, keep every other cell as written
    n = len(SIM_ONLY)
    return b"".join(b",".join(line.split(b",")[:-n]) + b"\r\n" for line in data.splitlines())


@pytest.fixture(scope="module")
def log() -> pd.DataFrame:
    return simulate.simulate_subset("attack1", 2400, seed=5)


@pytest.fixture
def panel(log) -> DataPanel:
    ds = dataset.Dataset()
    ds = ds.add(dataset.read_subset(_csv(log, real=False), label=1, name="sim-attack-1"))
    ds = ds.add(dataset.read_subset(_csv(log, real=True), label=1, name="other.csv"))
    return DataPanel(AppState(dataset=ds, dataset_label="test files"))


def test_no_pair_no_button_and_no_column(panel):
    # The real-looking file is not named as the real file the subset imitates.
    assert realism.realism_pairs(panel.state.dataset) == []
    assert panel.realism_button.layout.display == "none" and panel.realism.value == ""
    assert "<th>realism</th>" not in panel.audit.value


@pytest.mark.slow
def test_the_pair_is_judged_on_demand_then_named_in_the_audit(panel, log):
    panel.load_bytes("AVP-Abnormal-Dataset-1.csv", _csv(log, real=True), "attack")
    ds = panel.state.dataset
    assert realism.realism_pairs(ds) == [("sim-attack-1", "AVP-Abnormal-Dataset-1.csv")]
    # loading computes nothing: the button is offered, the audit says "not judged yet"
    assert panel.verdicts == {} and panel.realism_button.layout.display is None
    assert "<th>realism</th>" in panel.audit.value
    assert realism_cells(ds, panel.verdicts)[0] == "not judged yet vs AVP-Abnormal-Dataset-1.csv"
    assert "not judged yet" in panel.realism.value

    panel.realism_button.click()
    assert panel.error.value == ""
    (verdict,) = panel.verdicts.values()
    # the same log as its "real" file: every metric equal, AUC 0.5 against its halves'
    assert verdict["passed"] is True and verdict["auc"] == pytest.approx(0.5, abs=0.02)
    real = ds["AVP-Abnormal-Dataset-1.csv"].frame
    assert verdict["halves_auc"] == realism.halves_auc(real)["auc"] > 0.6
    assert verdict["metrics_ok"] == verdict["within_tolerance"] == len(realism.METRICS)
    assert realism_cells(ds, panel.verdicts) == ["realistic vs AVP-Abnormal-Dataset-1.csv", "", ""]
    assert "realistic vs AVP-Abnormal-Dataset-1.csv" in panel.audit.value
    text = panel.realism.value
    assert "sim-attack-1 against AVP-Abnormal-Dataset-1.csv: realistic" in text
    assert f"two-sample AUC {verdict['auc']:.3f}" in text
    assert "not byte for byte the published one" in text and "Computed here in" in text

    # a second simulated subset, easier to tell apart than the halves: judged on its own
    # (the real file's spread and halves reused), the first verdict kept, not recomputed
    first = dict(verdict)
    offset = log.copy()
    offset["psi"] = offset["psi"] + 0.05
    panel.load_bytes("sim-attack-1.csv.gz", _csv(offset, real=False), "attack")
    panel.realism_button.click()
    assert len(panel.verdicts) == 2 and first in panel.verdicts.values()
    cells = realism_cells(panel.state.dataset, panel.verdicts)
    assert cells[0] == "realistic vs AVP-Abnormal-Dataset-1.csv"
    assert cells[-1] == "NOT realistic vs AVP-Abnormal-Dataset-1.csv"
    assert "sim-attack-1.csv.gz against AVP-Abnormal-Dataset-1.csv: not realistic" in (
        panel.realism.value
    )


def test_a_real_file_too_short_to_judge_is_one_line(panel, log):
    panel.load_bytes("AVP-Abnormal-Dataset-1.csv", _csv(log.iloc[:30], real=True), "attack")
    before = panel.state.dataset
    panel.realism_button.click()
    assert "real log has fewer than 50 rows for the test" in panel.error.value
    assert "Traceback" not in panel.error.value
    assert panel.state.dataset is before and panel.verdicts == {}
