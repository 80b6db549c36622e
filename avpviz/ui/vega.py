"""Altair charts in the page with one shared copy of the Vega bundle, offline.

Every ``alt.JupyterChart`` carries the whole Vega bundle (about 0.9 MB); here it travels
once per page, in one loader widget, and is cached on disk between kernels.
"""

from __future__ import annotations

import contextlib
import functools
import os
from pathlib import Path

import pooch

_offline = False


# Every alt.JupyterChart carries the whole Vega bundle (about 0.9 MB) in its own
# ``_esm``; with eight charts that was 7 MB per page load, parsed and evaluated
# eight times. Here the bundle travels once, in one loader widget, and each chart's
# ``_esm`` is a shim that waits for it. ``globalThis`` holds the promise so the
# order in which the browser creates the models does not matter.
SLOT_JS = """
const slot = () => (globalThis.__avpvizVegaBundle ??= (() => {
  let resolve, reject;
  const p = new Promise((res, rej) => { resolve = res; reject = rej; });
  return Object.assign(p, { resolve, reject, started: false });
})());
"""


_SHIM_JS = (
    SLOT_JS
    + """
export default {
  async render(ctx) {
    const mod = await slot();
    return mod.default.render(ctx);
  },
};
"""
)


_LOADER_JS = (
    SLOT_JS
    + """
export default {
  async initialize({ model }) {
    const p = slot();
    if (p.started) return;
    p.started = true;
    const url = URL.createObjectURL(new Blob([model.get("source")], { type: "text/javascript" }));
    try {
      p.resolve(await import(url));
    } catch (error) {
      p.reject(error);
    } finally {
      URL.revokeObjectURL(url);
    }
  },
};
"""
)


_loader = None


_chart_cls = None


def _bundle_cache() -> Path:
    import altair as alt
    import vl_convert

    base = Path(os.environ.get("AVPVIZ_CACHE") or pooch.os_cache("avpviz"))
    return base / f"jupyterchart-{alt.__version__}-{vl_convert.__version__}.js"  # type: ignore[attr-defined]


def enable_offline() -> None:
    """``alt.JupyterChart.enable_offline()``, with its Vega bundle cached on disk.

    Building the bundle (vl-convert) takes about 2 s, in every new kernel, i.e.
    on every page load in Voila; read from the cache it takes milliseconds.
    Falls back to Altair's own call if its internals change.
    """
    import altair as alt

    global _offline
    if _offline:
        return
    chart_cls = alt.JupyterChart
    path = _bundle_cache()
    try:
        if path.is_file() and hasattr(chart_cls, "_is_offline"):
            chart_cls._esm = path.read_text()
            chart_cls._is_offline = True
        else:
            chart_cls.enable_offline()
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(chart_cls._esm)
            tmp.replace(path)
    except (OSError, AttributeError, TypeError):
        chart_cls.enable_offline()
    _offline = True


def shared_bundle_chart_class():
    """A ``JupyterChart`` subclass whose instances share one copy of the Vega bundle.

    Returns the class; on first use in a kernel also creates the loader widget that
    carries the bundle of :func:`enable_offline` to the browser. If the bundle is not a
    string (Altair's internals changed), plain offline ``JupyterChart`` is used.
    """
    import altair as alt
    import anywidget
    import traitlets

    global _loader, _chart_cls
    if _chart_cls is None:
        enable_offline()
        bundle = alt.JupyterChart._esm
        if not isinstance(bundle, str) or "default" not in bundle:
            _chart_cls = alt.JupyterChart
            return _chart_cls

        class VegaBundle(anywidget.AnyWidget):
            _esm = _LOADER_JS
            source = traitlets.Unicode().tag(sync=True)

        class Chart(alt.JupyterChart):
            _esm = _SHIM_JS

        Chart._avp_loader_cls = VegaBundle
        _chart_cls = Chart
    loader_cls = getattr(_chart_cls, "_avp_loader_cls", None)
    if loader_cls is not None and (_loader is None or _loader.comm is None):
        # Created once per kernel (again after forget_page_widgets): the browser builds
        # every widget model the kernel holds, so the loader runs without being displayed.
        _loader = loader_cls(source=alt.JupyterChart._esm)
    return _chart_cls


@contextlib.contextmanager
def page_without_bundle():
    """Charts made inside get no Vega bundle, and the chart classes made inside are dropped.

    For the server's fork parent's warm-up page (:func:`avpviz.ui.warm.warm_page`): with
    no bundle on disk yet, :func:`enable_offline` would run vl-convert, whose threads
    would stay in the fork parent, and a process with threads is not forked. Its page's
    widgets are discarded; a kernel makes its classes and its Vega loader itself.
    """
    global _loader, _chart_cls
    saved = enable_offline
    globals()["enable_offline"] = lambda: None
    _chart_cls = None
    try:
        yield
    finally:
        globals()["enable_offline"] = saved
        _loader = _chart_cls = None
        from avpviz.ui import live

        live.forget_chart_class()


def chart_widget(chart, css: str | None = None, cls=None, **traits):
    """An ``alt.JupyterChart`` for ``chart``, with the Vega bundle served offline, once.

    SVG rendering keeps text crisp and lets tests and benchmarks observe updates.
    ``cls`` (a subclass of :func:`shared_bundle_chart_class`) and ``traits`` are for
    charts with more wiring (:func:`avpviz.ui.live.live_chart`).
    """
    if cls is None:
        cls = shared_bundle_chart_class()  # offline: classroom networks may block CDNs
    # The embed menu's export actions make every chart savable as SVG or PNG.
    actions = {"export": True, "source": False, "compiled": False, "editor": False}
    # JupyterChart serialises with schema validation: about a third of a panel's start-up.
    # The builders in avpviz.charts are validated by the tests, so the app skips it; a
    # chart they built before (the same input) gives the spec built then (charts.spec_of).
    object.__setattr__(chart, "to_dict", functools.partial(_spec, chart))
    widget = cls(chart, embed_options={"renderer": "svg", "actions": actions}, **traits)
    widget.add_class("avp-chart")
    if css:
        widget.add_class(css)
    return widget


def _spec(chart, *args, validate=False, **kwargs):
    """``chart.to_dict``: :func:`avpviz.charts.spec_of` when called as JupyterChart does."""
    if not args and not kwargs and not validate:
        from avpviz import charts

        return charts.spec_of(chart)
    return type(chart).to_dict(chart, *args, validate=validate, **kwargs)


@functools.cache
def standalone_bundle() -> str:
    """Vega, Vega-Lite and vega-embed as one script that sets ``window.vegaEmbed`` (no CDN).

    For pages without a kernel (the lesson page, :mod:`avpviz.ui.lesson`). Built by
    vl-convert (several seconds) on first use, then read from the same disk cache as
    :func:`enable_offline`'s bundle.
    """
    import vl_convert

    path = _bundle_cache().with_name(f"standalone-{vl_convert.__version__}.js")  # type: ignore[attr-defined]
    try:
        return path.read_text()
    except OSError:
        pass
    source = vl_convert.javascript_bundle(None)  # type: ignore[arg-type]  # None: its default snippet
    if "</script" in source:  # would end the page's <script> element early
        source = source.replace("</script", "<\\/script")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(source)
        tmp.replace(path)
    except OSError:
        pass  # no cache: built again next time
    return source
