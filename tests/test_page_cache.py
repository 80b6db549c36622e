"""Charts built once (avpviz.charts.memoized), the page built ahead in the fork parent
(avpviz.ui.warm), and a preheated kernel's wait for its request without voila."""

from __future__ import annotations

import asyncio
import json
import os
import threading

import numpy as np
import pandas as pd
import pytest

from avpviz import charts


@pytest.fixture
def fresh_memo(monkeypatch):
    """An empty memo for the test (the module's own is left as it was)."""
    from collections import OrderedDict

    monkeypatch.setattr(charts, "_MEMO", OrderedDict())
    return charts._MEMO


def _hist(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    edges = np.linspace(0, 1, 41)
    return {
        "edges": edges,
        "normal_counts": rng.integers(0, 900, 40).astype(float),
        "attack_counts": rng.integers(0, 900, 40).astype(float),
    }


def test_equal_input_gives_the_same_chart_and_the_uncached_spec(fresh_memo):
    a = charts.score_histogram(_hist(), threshold=0.4, margin=(0.3, 0.5), log_y=True)
    # equal values in new objects: the same chart, its spec built once
    b = charts.score_histogram(_hist(), threshold=0.4, margin=(0.3, 0.5), log_y=True)
    assert b is a
    assert charts.spec_of(b) is charts.spec_of(a)
    uncached = charts.score_histogram.__wrapped__(
        _hist(), threshold=0.4, margin=(0.3, 0.5), log_y=True
    )
    assert "_avp_memo" not in uncached.__dict__
    assert charts.spec_of(a) == uncached.to_dict(validate=False)
    assert charts.spec_of(a) == a.to_dict(validate=False)


def test_any_change_of_input_builds_another_chart(fresh_memo):
    base = charts.score_histogram(_hist(), threshold=0.4)
    spec = charts.spec_of(base)
    other_T = charts.score_histogram(_hist(), threshold=0.45)
    h = _hist()
    h["attack_counts"][7] += 1  # one count of one bin
    other_data = charts.score_histogram(h, threshold=0.4)
    other_model = charts.score_histogram(_hist(seed=1), threshold=0.4)
    for chart in (other_T, other_data, other_model):
        assert chart is not base
        assert charts.spec_of(chart) != spec
    assert charts.spec_of(base) == spec  # the first one kept


def test_frames_are_keyed_by_values_names_and_order(fresh_memo):
    t = np.arange(50) / 600.0
    frame = pd.DataFrame({"t": t, "measured": np.sin(t), "estimated": np.cos(t)})
    a = charts.dynamics_chart(frame, signal="v_y")
    assert charts.dynamics_chart(frame.copy(), signal="v_y") is a
    assert charts.dynamics_chart(frame, signal="r") is not a
    changed = frame.copy()
    changed.loc[10, "estimated"] = 5.0
    assert charts.dynamics_chart(changed, signal="v_y") is not a
    renamed = frame.rename(columns={"estimated": "estimated_b"})
    assert charts._call_key(charts.dynamics_chart, (renamed,), {}) != charts._call_key(
        charts.dynamics_chart, (frame,), {}
    )
    cats = pd.DataFrame({"x": pd.Categorical(["a", "b"], categories=["a", "b"])})
    swapped = pd.DataFrame({"x": pd.Categorical(["a", "b"], categories=["b", "a"])})
    assert charts._call_key(len, (cats,), {}) != charts._call_key(len, (swapped,), {})


def test_unkeyable_arguments_are_built_every_time(fresh_memo):
    class Opaque:
        pass

    assert charts._call_key(len, (Opaque(),), {}) is None
    calls = []

    @charts.memoized
    def build(x):
        calls.append(x)
        return charts.score_histogram.__wrapped__(_hist(), threshold=0.5)

    build(Opaque())
    build(Opaque())
    assert len(calls) == 2 and not fresh_memo


def test_the_memo_is_bounded(fresh_memo, monkeypatch):
    monkeypatch.setattr(charts, "MEMO_SIZE", 3)
    built = [charts.score_histogram(_hist(), threshold=0.1 * i) for i in range(5)]
    assert len(fresh_memo) == 3
    assert charts.score_histogram(_hist(), threshold=0.4) is built[4]  # newest kept
    assert charts.score_histogram(_hist(), threshold=0.0) is not built[0]  # oldest dropped


@pytest.mark.slow
def test_a_panel_drawn_from_the_memo_equals_one_built_anew(fresh_memo, monkeypatch):
    from avpviz.ui import AppState, ThresholdPanel

    state = AppState.default()
    if not state.current:
        pytest.skip("no shipped results")
    panel = ThresholdPanel(state, lazy=True).reveal()
    first = [w.spec for w in panel._charts]
    assert len(fresh_memo) == 4  # histogram, rates, ROC, PR
    panel.show_model()  # drawn again: new widgets, the specs from the memo
    assert all(w.spec is s for w, s in zip(panel._charts, first, strict=True))
    monkeypatch.setattr(charts, "MEMO_SIZE", 0)  # built anew, nothing kept
    panel.show_model()
    assert all(w.spec is not s for w, s in zip(panel._charts, first, strict=True))
    assert [w.spec for w in panel._charts] == first
    # another model: other charts
    monkeypatch.setattr(charts, "MEMO_SIZE", 64)
    key = next(k for k in state.results[state.current[0]].models if k != state.current[1])
    state.current = (state.current[0], key)
    changed = [w.spec for w in panel._charts]
    assert changed[0] != first[0] and changed[2] != first[2]
    assert len(fresh_memo) == 8


@pytest.mark.slow
def test_warm_page_leaves_no_widget_and_memoizes_the_default_page(
    fresh_memo, monkeypatch, tmp_path
):
    from ipywidgets.widgets.widget import _instances

    from avpviz.server import process
    from avpviz.ui import live, vega
    from avpviz.ui.warm import warm_page

    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path))  # no Vega bundle built yet
    threads = process.thread_count()
    before = set(_instances)
    warm_page()
    assert set(_instances) == before  # the page's widgets closed, the modules' kept
    assert vega._loader is None  # a kernel sends the Vega bundle to its own page
    assert vega._chart_cls is None and live._live_cls is None  # and makes its own classes
    assert process.thread_count() == threads  # no vl-convert threads (a bundle not on disk)
    assert len(fresh_memo) >= 8  # the lazy panels' charts: model, train, threshold, replay
    assert all("_avp_spec" in c.__dict__ for c in fresh_memo.values())


def test_preheated_kernel_reads_its_request_without_voila(monkeypatch):
    websockets = pytest.importorskip("websockets")
    from websockets.asyncio.server import serve

    from avpviz.ui import state as state_mod

    paths: list[str] = []
    ready = threading.Event()
    stop: dict = {}

    async def handler(ws):
        paths.append(ws.request.path)
        await ws.send(json.dumps({"QUERY_STRING": "T=0.42&model=rf", "SERVER_NAME": "x"}))

    async def main():
        async with serve(handler, "127.0.0.1", 0) as server:
            stop["port"] = server.sockets[0].getsockname()[1]
            stop["loop"] = asyncio.get_running_loop()
            stop["done"] = asyncio.Event()
            ready.set()
            await stop["done"].wait()

    thread = threading.Thread(target=lambda: asyncio.run(main()))
    thread.start()
    try:
        assert ready.wait(10)
        monkeypatch.setenv("VOILA_PREHEAT", "True")
        monkeypatch.setenv("VOILA_APP_PORT", str(stop["port"]))
        monkeypatch.setenv("VOILA_SERVER_URL", "/base/")
        monkeypatch.setenv("VOILA_KERNEL_ID", "k-123")
        monkeypatch.delenv("VOILA_WS_BASE_URL", raising=False)
        monkeypatch.delenv("QUERY_STRING", raising=False)
        monkeypatch.delenv("SERVER_NAME", raising=False)
        assert state_mod.page_query() == "T=0.42&model=rf"
        assert os.environ["SERVER_NAME"] == "x"
        assert paths == ["/base/voila/query/k-123"]
    finally:
        stop["loop"].call_soon_threadsafe(stop["done"].set)
        thread.join(10)
    assert websockets  # imported for the client too
