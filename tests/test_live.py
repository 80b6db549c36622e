"""The threshold panel's charts move through one ParamBus message (avpviz.ui.live), no browser."""

from __future__ import annotations

import pytest

W = pytest.importorskip("ipywidgets")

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


def test_one_move_is_one_message_with_the_readout_matrix_and_params(panel, sent):
    moving = {panel.fpfn, panel.confusion, panel.note, *panel._charts}
    for T in (0.0, 0.437, 1.0):
        sent.clear()
        panel.slider.value = T
        by_widget = [w for w, _ in sent]
        assert by_widget.count(panel.bus) == 1, T
        assert not moving & set(by_widget), "a moved widget sent its own message"
        # what the page is told to draw is what the kernel-side widgets hold
        for chart in panel._charts:
            assert panel.bus.values[chart.bus_key] == chart._params
            assert chart.params.threshold == T
        for widget in (panel.fpfn, panel.confusion):
            assert panel.bus.widgets[widget.model_id] == {"value": widget.value}
        r = panel.view.sweep.at(T)
        assert f"TP = {r.tp:,}" in panel.fpfn.value and f"<b>{r.tn:,}</b>" in panel.confusion.value
        op = operating_xy(r)
        roc, pr = panel._charts[2], panel._charts[3]
        assert (roc.params.op0_x, roc.params.op0_y) == op["roc"]
        assert (pr.params.op0_x, pr.params.op0_y) == op["pr"]
    # T = 1 flags nothing: the note appeared, in the same message
    assert "flags nothing" in panel.bus.widgets[panel.note.model_id]["value"]
    assert panel.bus.widgets[panel.note.model_id] == {"value": panel.note.value}
    panel.slider.value = 0.5
    assert panel.note.value == ""
    panel.slider.value = 0.501  # the note unchanged: not sent again
    assert panel.note.model_id not in panel.bus.widgets


def test_margin_goes_through_the_bus_and_keeps_the_threshold(panel, sent):
    panel.slider.value = 0.3
    sent.clear()
    panel.state.margin = (0.2, 0.7)
    hist = panel._charts[0]
    assert [w for w, _ in sent if w in (panel.bus, *panel._charts)] == [panel.bus]
    assert panel.bus.values[hist.bus_key] == {
        "threshold": 0.3,
        "margin_lo": 0.2,
        "margin_hi": 0.7,
    }


def test_rebuilt_charts_replace_the_old_ones_on_the_bus(panel):
    old = {c.bus_key for c in panel._charts}
    panel.compare.dropdown.value = ("paper/stratified", "nb")
    new = {c.bus_key for c in panel._charts}
    assert len(new) == 4 and not old & new
    assert set(panel.bus.values) == new
    roc = panel._charts[2]
    r2 = panel.view2.sweep.at(panel.slider.value)
    assert (roc.params.op1_x, roc.params.op1_y) == (r2.fpr, r2.tpr)
    assert panel.bus.values[roc.bus_key]["op1_x"] == r2.fpr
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
