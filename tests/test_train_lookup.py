"""Train on a set-up the app holds as computed before: read in the page, no worker started.

A press of Train on one of the lesson's set-ups used to start a training worker (a new
interpreter importing scikit-learn and xgboost, about 2 s of the server's CPU) only to read
the shipped results. The Train panel now reads what it already holds; the result must be
the one the worker's look-up gives, and anything not computed before still goes to the
training code.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ipywidgets")

from avpviz import dataset, evaluate, store
from avpviz.server import training_worker
from avpviz.ui import AppState, TrainPanel

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def bundled():
    ds = dataset.bundled_dataset()
    return ds, store.shipped_results(fingerprint=ds.fingerprint())


@pytest.fixture
def train(bundled, monkeypatch, tmp_path):
    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path / "cache"))  # trained here, not found
    ds, results = bundled
    state = AppState(dataset=ds, dataset_label="bundled simulated QCar data", results=dict(results))
    return TrainPanel(state, isolated=False)


def _press(train, keys, cv, armed=True, recompute=False):
    train.models.value = tuple(keys)
    train.features.value = "paper"
    train.cv.value = cv
    train.include_armed.value = armed
    (train.recompute if recompute else train.button).click()
    assert train.error.value == "", train.error.value


def _forbid(monkeypatch):
    def no(*_a, **_k):
        raise AssertionError("trained or looked up through the training code")

    monkeypatch.setattr(evaluate, "cross_validate", no)
    monkeypatch.setattr(training_worker, "TrainingRun", no)


def test_a_set_up_computed_before_is_read_here_and_equals_the_look_up(train, bundled, monkeypatch):
    ds, _ = bundled
    looked_up = evaluate.cross_validate(ds, ["nb", "rf"], "paper", "runs", importance=False)
    assert all(looked_up.cached.values())  # the shipped results hold them
    _forbid(monkeypatch)
    _press(train, ["nb", "rf"], "runs")
    got = train.last
    assert got.models == ["nb", "rf"] and got.scheme == "runs" and all(got.cached.values())
    np.testing.assert_array_equal(got.fold, looked_up.fold)
    np.testing.assert_array_equal(got.y, looked_up.y)
    for k in ("nb", "rf"):
        np.testing.assert_array_equal(got.scores[k], looked_up.scores[k])
        assert got.summary[k] == looked_up.summary[k]
    assert "looked up" in train.run_summary.value and "trained now" not in train.run_summary.value
    assert train.state.current == ("paper/runs", "nb")


@pytest.mark.parametrize("case", ["not computed before", "recompute"])
def test_what_was_not_computed_before_goes_to_the_training_code(train, monkeypatch, case):
    calls = []
    real = evaluate.cross_validate

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return real(*args, **{**kwargs, "models": ["nb"]})  # nb only: fast, same path

    monkeypatch.setattr(evaluate, "cross_validate", spy)
    if case == "recompute":
        _press(train, ["nb"], "runs", recompute=True)  # shipped, but Recompute asks again
        assert calls and calls[0]["use_shipped"] is False
    else:
        _press(train, ["nb"], "runs", armed=False)  # no ArmDisarm: not shipped
        assert calls and calls[0]["include_armed"] is False
        assert "trained now" in train.run_summary.value
