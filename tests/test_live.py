"""The threshold slider's table (avpviz.ui.live.ThresholdSlider) and the ParamBus, no browser."""

from __future__ import annotations

import numpy as np
import pytest

W = pytest.importorskip("ipywidgets")

from avpviz.slider import grid  # noqa: E402
from avpviz.threshold import operating_xy  # noqa: E402
from avpviz.ui import AppState, ThresholdPanel  # noqa: E402
from avpviz.ui.live import ParamBus, live_chart, live_chart_class  # noqa: E402


@pytest.fixture(scope="module")
def panel():
    """The shipped results' LR (stratified, paper features): scores spread over T."""
    state = AppState.default()
    assert state.apply_query("model=lr&cv=stratified&features=paper&T=0.4") == []
    return ThresholdPanel(state)


@pytest.fixture
def sent(monkeypatch):
    """Every widget message the kernel would send: (widget, state keys)."""
    out: list[tuple[object, list[str]]] = []
    original = W.Widget._send

    def record(self, msg, buffers=None):
        out.append((self, sorted(msg.get("state", {}))))
        return original(self, msg, buffers)

    monkeypatch.setattr(W.Widget, "_send", record)
    return out


def _decoded(slider):
    """The slider's table as numpy arrays: tp, fp of shape (models, 1001)."""
    header, buf = slider.header, slider.table
    arr = np.frombuffer(buf, dtype="<i4")
    m, g = len(header["names"]), header["steps"] + 1
    return arr[: m * g].reshape(m, g), arr[m * g : 2 * m * g].reshape(m, g)


@pytest.mark.slow
def test_the_table_holds_the_library_counts_at_every_slider_position(panel):
    tp, fp = _decoded(panel.slider)
    got = panel.view.sweep.at_many(grid())
    assert (tp[0] == got["tp"]).all() and (fp[0] == got["fp"]).all()
    assert panel.slider.header["n_pos"] == [panel.view.sweep.n_pos]
    assert panel.slider.header["n_neg"] == [panel.view.sweep.n_neg]
    assert set(panel.slider.chart_keys.values()) == {c.bus_key for c in panel._charts}


def test_a_move_in_the_page_sends_nothing_back_and_the_kernel_copies_follow(panel, sent):
    for T in (0.0, 0.437, 1.0):
        sent.clear()
        panel.slider.set_state({"value": T})  # as the page's settled T arrives
        # at most ipywidgets 8's echo of the value itself (the page ignores echoes of its own)
        assert sent in ([], [(panel.slider, ["value"])]), "the kernel answered a move"
        assert panel.state.threshold == T
        r = panel.view.sweep.at(T)
        assert f"TP = {r.tp:,}" in panel.fpfn.value and f"<b>{r.tn:,}</b>" in panel.confusion.value
        op = operating_xy(r)
        hist, rates, roc, pr = panel._charts
        assert hist.params.threshold == rates.params.threshold == T
        assert (roc.params.op0_x, roc.params.op0_y) == op["roc"]
        assert (pr.params.op0_x, pr.params.op0_y) == op["pr"]
    assert "flags nothing" in panel.note.value  # T = 1
    panel.slider.set_state({"value": 0.5})
    assert panel.note.value == ""


def test_a_threshold_off_the_grid_carries_its_own_counts(panel, sent):
    sent.clear()
    panel.set_threshold(0.43217)
    assert [w for w, _ in sent] == [panel.slider]  # value and exact in one message
    r = panel.view.sweep.at(0.43217)
    from avpviz.scenarios import scenario_rates

    label, key = panel.state.current
    per_subset = scenario_rates(panel.state.results[label], key).on_grid([0.43217])[:, 0]
    assert panel.slider.exact == {
        "T": 0.43217,
        "tp": [r.tp],
        "fp": [r.fp],
        "flagged": [[int(v) for v in per_subset]],
    }
    # the page's table shows these, not the grid's nearest position
    assert int(per_subset.sum()) == r.tp + r.fp
    panel.set_threshold(0.4)
    assert panel.slider.exact == {}


def test_margin_goes_through_the_bus_and_keeps_the_threshold(panel, sent):
    panel.slider.value = 0.3
    sent.clear()
    panel.state.margin = (0.2, 0.7)
    hist = panel._charts[0]
    assert [w for w, _ in sent if w in (panel.bus, *panel._charts)] == [panel.bus]
    # only the margin travels: the page's own T is not set back
    assert panel.bus.values[hist.bus_key] == {"margin_lo": 0.2, "margin_hi": 0.7}
    assert hist.params.threshold == 0.3


@pytest.mark.slow
def test_rebuilt_charts_replace_the_old_ones_on_the_bus(panel):
    old = {c.bus_key for c in panel._charts}
    panel.compare.dropdown.value = ("paper/stratified", "nb")
    new = {c.bus_key for c in panel._charts}
    assert len(new) == 4 and not old & new
    assert set(panel.slider.chart_keys.values()) == new
    tp, fp = _decoded(panel.slider)
    r2 = panel.compared_view.sweep.at(panel.slider.value)
    k = round(panel.slider.value * 1000)
    assert (tp[1, k], fp[1, k]) == (r2.tp, r2.fp)
    roc = panel._charts[2]
    assert (roc.params.op1_x, roc.params.op1_y) == (r2.fpr, r2.tpr)
    panel.compare.dropdown.value = None


def test_live_chart_is_a_shared_bundle_chart_with_a_key():
    import altair as alt

    from avpviz.ui import vega

    spec = alt.Chart(alt.Data(values=[{"x": 1}])).mark_point().encode(x="x:Q")
    a, b = live_chart(spec, "avp-x"), live_chart(spec)
    assert isinstance(a, vega.shared_bundle_chart_class()) and isinstance(a, live_chart_class())
    assert a.bus_key and a.bus_key != b.bus_key
    assert "avp-x" in a._dom_classes and "avp-chart" in b._dom_classes
    assert len(a._esm) < 4_000  # a shim, not the 0.9 MB bundle
    bus = ParamBus()
    bus.attach([a])
    bus.set({})
    assert bus.values == {a.bus_key: {}}  # no params: nothing to move, nothing invented
