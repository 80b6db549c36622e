"""Pieces every panel uses: the error line, guarded callbacks, charts, tables."""

from __future__ import annotations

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


def chart_widget(chart, css: str | None = None):
    """An ``alt.JupyterChart`` for ``chart``, with the Vega bundle served offline.

    SVG rendering keeps text crisp and lets tests and benchmarks observe updates.
    """
    import altair as alt

    enable_offline()  # classroom networks may block CDNs
    widget = alt.JupyterChart(chart, embed_options={"renderer": "svg", "actions": False})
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
        super().__init__(**kwargs)
        self.add_class("avp-panel")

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
