"""Charts whose params move together: one widget message per slider move, not one per chart.

Moving the threshold changes params of four charts (the histogram's rule, the rates
chart's rule, the ROC and PR operating points). Set through each ``alt.JupyterChart``
that is four comm messages, which the browser handles as four tasks, with a page
repaint (5-9 ms here) free to run between any two: measured on the threshold slider,
the last chart drew 10-40 ms after the first (benchmarks/README.md, bench_app).

Here one :class:`ParamBus` widget carries every live chart's params in one trait; its
front end sets the signals of all the charts' Vega views in the same task, so they
redraw together, before one repaint. The charts' kernel-side params are kept equal
to what is drawn (tests and the export read them) without sending them a second
time: :meth:`ParamBus.set` updates them under ipywidgets' property lock.

The same message can carry other widgets' traits (the panel's readout and confusion
matrix): the page sets them on those widgets' models in the same task.

A chart view drawn later (a panel shown again) takes the bus's latest values at once,
not the values its spec was built with.
"""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Mapping, Sequence
from typing import Any

import anywidget
import traitlets

from avpviz import slider
from avpviz.ui import vega

# One registry per page, shared by the bus and every chart module (each widget's
# ``_esm`` is its own module): chart key -> set of holders of a params callback.
_REGISTRY_JS = """
const bus = () => (globalThis.__avpvizBus ??= { charts: new Map(), latest: {}, timings: [] });
"""

BUS_JS = (
    _REGISTRY_JS
    + """
export default {
  initialize({ model }) {
    const b = bus();
    const apply = async () => {
      const values = model.get("values") ?? {};
      const t0 = performance.now();
      const runs = [];
      for (const [key, params] of Object.entries(values)) {
        b.latest[key] = { ...(b.latest[key] ?? {}), ...params };
        for (const h of b.charts.get(key) ?? []) if (h.cb) runs.push(h.cb(params));
      }
      await Promise.all(runs);
      // In-page cost of one move's chart updates [ms], read by benchmarks/bench_app.py.
      b.timings.push(performance.now() - t0);
      if (b.timings.length > 1000) b.timings.shift();
    };
    // Other widgets' traits moved with the charts (the readout, the matrix): set on
    // their models here, in the same task, as their own update messages would.
    const models = new Map();
    const applyWidgets = async () => {
      const widgets = model.get("widgets") ?? {};
      await Promise.all(Object.entries(widgets).map(async ([id, traits]) => {
        if (!models.has(id)) models.set(id, model.widget_manager.get_model(id));
        try {
          (await models.get(id)).set(traits);
        } catch (error) {
          models.delete(id);
          console.warn("avpviz: widget", id, "not moved", error);
        }
      }));
    };
    model.on("change:widgets", applyWidgets);
    model.on("change:values", apply);
    applyWidgets();
    apply();
  },
};
"""
)

# The chart shim: Altair's render, given a model that hands its params callback to the
# bus and does not echo params to the kernel (nothing here sets them from the page).
_CHART_JS = """
export default {
  async render(ctx) {
    const mod = await slot();
    const b = bus();
    const m = ctx.model;
    const key = m.get("bus_key");
    const holder = { cb: null };
    const model = {
      get: (k) => m.get(k),
      set: (k, v, o) => (k === "_params" ? undefined : m.set(k, v, o)),
      save_changes: () => m.save_changes(),
      on: (ev, cb, c) => {
        if (ev === "change:_params") holder.cb = cb;
        return m.on(ev, cb, c);
      },
      off: (...a) => m.off(...a),
      send: (...a) => m.send(...a),
      get widget_manager() { return m.widget_manager; },
    };
    await mod.default.render({ ...ctx, model });
    if (!b.charts.has(key)) b.charts.set(key, new Set());
    b.charts.get(key).add(holder);
    if (holder.cb && b.latest[key]) await holder.cb(b.latest[key]);
    return () => b.charts.get(key)?.delete(holder);
  },
};
"""

_live_cls: Any = None


def _quietly(widget, **state):
    """ipywidgets' lock: setting these JSON values does not send them to the page.

    Should a later ipywidgets drop this private helper, the values are sent as usual
    (one message per widget again: slower, never wrong).
    """
    lock = getattr(widget, "_lock_property", None)
    return lock(**state) if lock is not None else contextlib.nullcontext()


def live_chart_class():
    """The shared-bundle chart class of :mod:`avpviz.ui.vega`, wired to a :class:`ParamBus`."""
    global _live_cls
    if _live_cls is None:
        base = vega.shared_bundle_chart_class()

        class LiveChart(base):
            _esm = vega.SLOT_JS + _REGISTRY_JS + _CHART_JS
            bus_key = traitlets.Unicode("").tag(sync=True)

        _live_cls = LiveChart
    return _live_cls


def forget_chart_class() -> None:
    """The next :func:`live_chart_class` makes the class anew (see vega.page_without_bundle)."""
    global _live_cls
    _live_cls = None


def live_chart(chart, css: str | None = None):
    """As :func:`avpviz.ui.vega.chart_widget`, for a chart moved by a :class:`ParamBus`."""
    return vega.chart_widget(chart, css, cls=live_chart_class(), bus_key=uuid.uuid4().hex)


class ParamBus(anywidget.AnyWidget):
    """One trait, ``values`` (chart key -> that chart's params), for a set of live charts.

    Use :meth:`set` for every param change of the charts in :attr:`charts`; setting
    ``chart.params.x`` directly still works but sends its own message.
    """

    _esm = BUS_JS
    values = traitlets.Dict().tag(sync=True)
    #: Other widgets' traits moved in the same message: model id -> {trait: value}.
    widgets = traitlets.Dict().tag(sync=True)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.charts: list[Any] = []

    def attach(self, charts: Sequence[Any]) -> None:
        """The charts this bus moves from now on (a rebuilt panel's new charts)."""
        self.charts = list(charts)

    def set(
        self,
        updates: Mapping[Any, Mapping[str, float]],
        widgets: Mapping[Any, Mapping[str, Any]] | None = None,
    ) -> None:
        """Set params of several attached charts, and traits of other widgets: one message.

        Parameters
        ----------
        updates : dict
            Chart widget (one of :attr:`charts`) -> {param name: value [its unit]}.
        widgets : dict, optional
            Any widget -> {trait name: JSON value} (e.g. an ``HTML`` widget's ``value``).
        """
        # Kernel-side values follow (chart.params.x, widget.value read what is drawn);
        # the property lock stops ipywidgets sending them one by one: the bus carries them.
        for chart, params in updates.items():
            new = {**chart._params, **params}
            with _quietly(chart, _params=new):
                chart._params = new
        moved = {}
        for widget, traits in (widgets or {}).items():
            with _quietly(widget, **traits):
                for name, value in traits.items():
                    setattr(widget, name, value)
            moved[widget.model_id] = dict(traits)
        with self.hold_sync():
            self.widgets = moved
            # Only what moved: the page merges it into each chart's latest params, so a
            # param the page moves itself (T, by the in-page slider) is not set back.
            self.values = {c.bus_key: dict(updates.get(c, {})) for c in self.charts}

    def follow(self, updates: Mapping[Any, Mapping[str, float]]) -> None:
        """Kernel-side params follow what the page drew by itself; nothing is sent."""
        for chart, params in updates.items():
            new = {**chart._params, **params}
            with _quietly(chart, _params=new):
                chart._params = new


# The threshold slider: avpviz.slider's page code, given the kernel's table of counts and
# the keys of the four charts it moves through the registry above. A move redraws the
# readout, the matrix, the scenarios and the charts in this task; the kernel hears the
# settled T only (``value``: on release, at most every 250 ms while dragging).
_SLIDER_WIDGET_JS = """
export default {
  render({ model, el }) {
    const b = bus();
    const keys = () => model.get("chart_keys") ?? {};
    const moveCharts = (params) => {
      const t0 = performance.now();
      for (const [name, key] of Object.entries(keys())) {
        const p = params[name];
        if (!p) continue;
        b.latest[key] = { ...(b.latest[key] ?? {}), ...p };
        for (const h of b.charts.get(key) ?? []) if (h.cb) h.cb(p);
      }
      b.timings.push(performance.now() - t0);
      if (b.timings.length > 1000) b.timings.shift();
    };
    const ctl = AVP_SLIDER.mount(el, {
      value: model.get("value"),
      empty: () => model.get("empty"),
      onMove: moveCharts,
      onSettle: (T) => { model.set("value", T); model.save_changes(); },
    });
    const load = () => {
      const header = model.get("header") ?? {};
      const bytes = model.get("table");
      const table = header.names && bytes ? AVP_SLIDER.decode(header, bytes) : null;
      ctl.load(table, model.get("exact") ?? null);
    };
    const fromKernel = () => {
      const T = model.get("value");
      if (T !== ctl.T) { ctl.pin(model.get("exact") ?? null); ctl.set(T); }
    };
    model.on("change:table", load);
    model.on("change:header", load);
    model.on("change:empty", load);
    model.on("change:value", fromKernel);
    model.on("change:exact", () => ctl.pin(model.get("exact") ?? null));
    load();
  },
};
"""


class ThresholdSlider(anywidget.AnyWidget):
    """The threshold slider with its readout, matrix and scenario table, drawn in the page.

    Traits: ``value`` (the settled T [score units]; set by the page on release, or by
    the kernel), ``header`` and ``table`` (:meth:`avpviz.slider.SliderTable.encode`),
    ``exact`` (counts at an off-grid T the kernel set: ``{"T", "tp", "fp", "flagged"}``),
    ``chart_keys`` (``hist``, ``rates``, ``roc``, ``pr`` -> a live chart's ``bus_key``).
    """

    _esm = _REGISTRY_JS + slider.SLIDER_JS + _SLIDER_WIDGET_JS
    _css = """
.avp-t-row {display: flex; align-items: center; gap: 8px; max-width: 560px;}
.avp-t-label {width: 90px; font-size: 13px;}
.avp-t-range {flex: 1; min-width: 120px;}
.avp-t-input {width: 72px;}
.avp-t-out {display: flex; flex-flow: row wrap; gap: 12px;}
"""
    value = traitlets.Float(0.5).tag(sync=True)
    header = traitlets.Dict().tag(sync=True)
    table = traitlets.Bytes(b"").tag(sync=True)
    exact = traitlets.Dict().tag(sync=True)
    chart_keys = traitlets.Dict().tag(sync=True)
    empty = traitlets.Unicode("").tag(sync=True)

    def show(self, table: slider.SliderTable | None, charts: Mapping[str, Any]) -> None:
        """Send what every position needs (one message); ``charts``: name -> live chart."""
        header, buf = table.encode() if table is not None else ({}, b"")
        with self.hold_sync():
            self.chart_keys = {name: c.bus_key for name, c in charts.items()}
            self.header = header
            self.table = buf
