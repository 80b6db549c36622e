"""The identity memo (``avpviz._utils.memo_on_identity``) and the functions that use it.

A kernel forked from the server's fork parent finds the default page's audit, fold
coverage, verdict and threshold views computed (not the scenario rates: 0.7 MB each, for
about a millisecond). That is only right if a call with other inputs never gets a result
computed for different ones.
"""

from __future__ import annotations

import gc
import json

import numpy as np
import pytest

from avpviz import _utils


def _counting():
    calls = []

    @_utils.memo_on_identity(maxsize=2)
    def total(a, scale=1, keys=()):
        calls.append(1)
        return {"sum": float(np.sum(a)) * scale, "keys": list(keys)}

    return total, calls


def test_the_same_objects_give_the_result_computed_before():
    total, calls = _counting()
    a = np.arange(5.0)
    first = total(a, scale=2, keys=["x"])
    assert total(a, scale=2, keys=["x"]) is first and len(calls) == 1
    # scalars and containers by value: another scale or key list is another call
    assert total(a, scale=3, keys=["x"])["sum"] == 30.0
    assert total(a, scale=2, keys=["y"])["keys"] == ["y"]
    assert len(calls) == 3


def test_an_equal_array_that_is_another_object_is_computed_anew():
    total, calls = _counting()
    a = np.arange(5.0)
    total(a)
    b = a.copy()
    b[0] = 100.0  # same shape, another object: never mistaken for a
    assert total(b)["sum"] == 110.0 and len(calls) == 2


def test_an_object_gone_is_never_matched_by_one_that_reuses_its_id():
    total, calls = _counting()
    for value in (1.0, 2.0, 3.0, 4.0):
        a = np.full(3, value)  # the previous array is freed: its id may come back
        assert total(a)["sum"] == 3 * value
        del a
        gc.collect()
    assert len(calls) == 4


def test_only_the_last_entries_are_kept_and_unreferenceable_arguments_are_not_memoized():
    total, calls = _counting()
    a, b, c = np.zeros(1), np.ones(1), np.full(1, 2.0)
    total(a), total(b), total(c)  # maxsize 2: a's entry is dropped
    total(a)
    assert len(calls) == 4

    @_utils.memo_on_identity()
    def ident(x):
        calls.append(1)
        return x

    ident(object())  # a plain object() cannot be weakly referenced: no entry, no error
    assert ident.__wrapped__(5) == 5  # the function itself, without the memo


@pytest.mark.slow
def test_the_default_pages_memoized_results_are_those_computed_anew():
    """On the bundled data and shipped results: each memoized function's result for the
    app's default state equals the function's own (``__wrapped__``) result."""
    from avpviz import dataset as ds
    from avpviz import evaluate, findings, threshold
    from avpviz.ui import AppState

    state = AppState.default()
    data = state.dataset

    def same(a, b):  # NaN where a share cannot be computed: compared as text
        return json.dumps(a, sort_keys=True, default=str) == json.dumps(
            b, sort_keys=True, default=str
        )

    for s in data:
        assert same(ds.audit(s.frame, s.name), ds.audit.__wrapped__(s.frame, s.name))
    grid = {}
    for r in state.results.values():
        grid.setdefault((r.feature_set, r.scheme), r)
    assert findings.verdict(grid, data) is findings.verdict(dict(grid), data)
    assert findings.verdict(grid, data).text == findings.verdict.__wrapped__(grid, data).text
    result = next(iter(state.results.values()))
    cov = evaluate.fold_coverage(result.y, result.subset, result.fold)
    assert cov == evaluate.fold_coverage.__wrapped__(result.y, result.subset, result.fold)
    key = result.models[0]
    view = threshold.threshold_view(result, key)
    assert view is threshold.threshold_view(result, key)
    fresh = threshold.ThresholdView(result, key)
    assert view.sweep.at(0.37) == fresh.sweep.at(0.37)
    np.testing.assert_array_equal(view.scores, fresh.scores)
