"""Pieces every panel uses: the error line, guarded callbacks, charts, tables."""

from __future__ import annotations

import contextlib
import functools
import html
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import ipywidgets as W
import pooch

from avpviz.errors import AVPDataError

log = logging.getLogger("avpviz.ui")

_offline = False

# Every alt.JupyterChart carries the whole Vega bundle (about 0.9 MB) in its own
# ``_esm``; with eight charts that was 7 MB per page load, parsed and evaluated
# eight times. Here the bundle travels once, in one loader widget, and each chart's
# ``_esm`` is a shim that waits for it. ``globalThis`` holds the promise so the
# order in which the browser creates the models does not matter.
_SLOT_JS = """
const slot = () => (globalThis.__avpvizVegaBundle ??= (() => {
  let resolve, reject;
  const p = new Promise((res, rej) => { resolve = res; reject = rej; });
  return Object.assign(p, { resolve, reject, started: false });
})());
"""

_SHIM_JS = (
    _SLOT_JS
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
    _SLOT_JS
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
    return base / f"jupyterchart-{alt.__version__}-{vl_convert.__version__}.js"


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

    Returns the class; on first use also creates the loader widget that carries
    the bundle of :func:`enable_offline` to the browser. If the bundle is not a
    string (Altair's internals changed), plain offline ``JupyterChart`` is used.
    """
    import altair as alt
    import anywidget
    import traitlets

    global _loader, _chart_cls
    if _chart_cls is not None:
        return _chart_cls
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

    # Created once per kernel: the browser builds every widget model the kernel
    # holds, so the loader runs without being displayed.
    _loader = VegaBundle(source=bundle)
    _chart_cls = Chart
    return _chart_cls


def chart_widget(chart, css: str | None = None):
    """An ``alt.JupyterChart`` for ``chart``, with the Vega bundle served offline, once.

    SVG rendering keeps text crisp and lets tests and benchmarks observe updates.
    """
    cls = shared_bundle_chart_class()  # offline: classroom networks may block CDNs
    widget = cls(chart, embed_options={"renderer": "svg", "actions": False})
    widget.add_class("avp-chart")
    if css:
        widget.add_class(css)
    return widget


def one_line(exc: BaseException) -> str:
    """A user-facing one-line message for an exception."""
    text = " ".join(str(exc).split())
    if isinstance(exc, AVPDataError):
        return text
    return f"internal error ({type(exc).__name__}): {text}" if text else type(exc).__name__


class Panel(W.VBox):
    """A titled panel with an error line (class ``avp-error``).

    Callbacks wrapped with :meth:`guard` never let an exception reach the
    page: the message goes to the error line, the traceback to the log.
    """

    title = "Panel"

    def __init__(self, state, **kwargs):
        self.state = state
        self.error = W.HTML("", layout=W.Layout(display="none"))
        self.error.add_class("avp-error")
        self.status = W.HTML("")
        self.status.add_class("avp-status")
        self._quiet = False
        super().__init__(**kwargs)
        self.add_class("avp-panel")

    @contextlib.contextmanager
    def _quietly(self):
        """Callbacks that check ``self._quiet`` skip their redraw inside this block."""
        self._quiet = True
        try:
            yield
        finally:
            self._quiet = False

    def show_error(self, message: str) -> None:
        self.error.value = f'<div class="avp-error-text" role="alert">{html.escape(message)}</div>'
        self.error.layout.display = None

    def clear_error(self) -> None:
        self.error.value = ""
        self.error.layout.display = "none"

    def guard(self, fn: Callable) -> Callable:
        """Wrap a widget callback: errors become the panel's one-line message."""

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            try:
                result = fn(*args, **kwargs)
            except Exception as exc:  # the UI never shows a traceback
                if not isinstance(exc, AVPDataError):
                    log.exception("panel callback failed")
                self.show_error(one_line(exc))
                return None
            return result

        return wrapper


def html_table(
    rows: Sequence[Sequence], header: Sequence[str], css: str = "avp-table", bold=None
) -> str:
    """A small HTML table; cells are escaped. ``bold[(i, j)]`` marks best cells."""
    bold = bold or set()
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = []
    for i, row in enumerate(rows):
        cells = []
        for j, cell in enumerate(row):
            text = html.escape(str(cell))
            cells.append(f"<td><b>{text}</b></td>" if (i, j) in bold else f"<td>{text}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (
        f'<table class="{css}"><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table>'
    )


STYLE = W.HTML(
    """<style>
.avp-table {border-collapse: collapse; font-size: 13px; margin: 4px 0;}
.avp-table th, .avp-table td {border-bottom: 1px solid #ddd; padding: 2px 8px; text-align: right;}
.avp-table th:first-child, .avp-table td:first-child {text-align: left;}
.avp-error-text {color: #a40000; background: #fff0f0; border-left: 4px solid #D55E00; padding: 4px 8px;}
.avp-warn {color: #6b4e00; background: #fff8e0; border-left: 4px solid #E69F00; padding: 4px 8px;}
.avp-badge-ok {background: #009E73; color: white; padding: 1px 8px; border-radius: 8px;}
.avp-badge-bad {background: #D55E00; color: white; padding: 1px 8px; border-radius: 8px;}
.avp-readout {font-family: monospace; font-size: 14px;}
</style>"""
)
