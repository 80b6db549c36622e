"""Pieces every panel uses: the error line, guarded callbacks, charts, tables."""

from __future__ import annotations

import contextlib
import ctypes
import functools
import gc
import html
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import anywidget
import ipywidgets as W
import numpy as np
import pooch

from avpviz import _utils
from avpviz import threshold as th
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
    # The builders in avpviz.charts are validated by the tests, so the app skips it.
    object.__setattr__(chart, "to_dict", functools.partial(chart.to_dict, validate=False))
    widget = cls(chart, embed_options={"renderer": "svg", "actions": actions}, **traits)
    widget.add_class("avp-chart")
    if css:
        widget.add_class(css)
    return widget


def release_memory() -> bool:
    """Hand the memory a finished computation freed back to the system.

    A training run leaves tens of MB of freed blocks in the allocator's arenas
    (one per worker thread), which the kernel keeps holding for as long as the
    page is open: measured here, training all seven models left 433 MB, 379 MB
    after this. Runs the garbage collector, then glibc's ``malloc_trim(0)``.

    Returns
    -------
    bool
        True when ``malloc_trim`` ran (glibc); False elsewhere (macOS, musl,
        Windows), where only the garbage collector ran.
    """
    gc.collect()
    try:
        trim = ctypes.CDLL(None).malloc_trim  # the process's own C library
    except (OSError, AttributeError, TypeError):
        return False
    trim(0)
    return True


def one_line(exc: BaseException) -> str:
    """A user-facing one-line message for an exception.

    A user mistake (:class:`AVPDataError`) is its own plain sentence; anything
    else is an internal error: a short message (the details go to the log).
    """
    text = " ".join(str(exc).split())
    if isinstance(exc, AVPDataError):
        return text
    return (
        f"Something went wrong inside the app ({type(exc).__name__}); it was logged. "
        "Try again, or reload the page."
    )


# The placeholder of a lazy panel. It asks the kernel to draw the panel once it comes
# within one screen of the visible area (IntersectionObserver, rootMargin 100 %), so the
# drawing starts before the reader gets there. Voila scrolls an inner container, and a
# root margin applies to the root only: the root is that container.
# The button is the fallback when no observer fires (or none exists).
_LAZY_JS = """
function scrollRoot(el) {
  // The outermost scrolling ancestor no taller than the window (Voila: #rendered_cells);
  // widget boxes have overflow: auto too, but they grow with their content.
  let root = null;
  for (let p = el.parentElement; p && p !== document.body; p = p.parentElement) {
    const s = getComputedStyle(p);
    if (/(auto|scroll)/.test(s.overflowY) && p.clientHeight <= window.innerHeight + 1) root = p;
  }
  return root;
}
function render({ model, el }) {
  el.classList.add("avp-lazy");
  el.style.cssText = "padding: 12px 16px; margin: 6px 0; border: 1px dashed #bbb; " +
    "background: #fafafa; color: #555; min-height: 48px;";
  const text = document.createElement("div");
  text.className = "avp-lazy-text";
  text.textContent = "Drawing this panel\u2026";
  const button = document.createElement("button");
  button.className = "avp-lazy-show jupyter-button widget-button";
  button.textContent = "Show this panel";
  button.style.display = "none";
  button.style.marginTop = "6px";
  el.append(text, button);
  let asked = false;
  const ask = (why) => { asked = true; el.dataset.asked = why; model.send({ kind: "show" }); };
  button.addEventListener("click", () => ask("button"));
  let observer = null;
  let timer = null;
  const watch = () => {
    if (!el.isConnected) { timer = setTimeout(watch, 50); return; }
    if (typeof IntersectionObserver !== "function") { ask("no observer"); return; }
    const root = scrollRoot(el);
    el.dataset.root = root ? (root.id || root.className || root.tagName) : "viewport";
    observer = new IntersectionObserver((entries) => {
      if (!asked && entries.some((e) => e.isIntersecting)) { observer.disconnect(); ask("near"); }
    }, { root, rootMargin: "100% 0px" });
    observer.observe(el);
  };
  watch();
  const fallback = setTimeout(() => { button.style.display = ""; }, 3000);
  return () => { clearTimeout(timer); clearTimeout(fallback); if (observer) observer.disconnect(); };
}
export default { render };
"""


class LazyGate(anywidget.AnyWidget):
    """Placeholder of a lazy panel (class ``avp-lazy``): 'Drawing this panel...'.

    The browser sends ``{"kind": "show"}`` when the placeholder comes within
    one screen of view, or when its 'Show this panel' button (class
    ``avp-lazy-show``, shown after 3 s) is pressed; ``on_show`` is then called
    (every time: the panel's :meth:`Panel.reveal` draws once). The element's
    ``data-asked`` says what asked (``near``, ``button``, ``no observer``) and
    ``data-root`` which scrolling container the observer watches.
    """

    _esm = _LAZY_JS

    def __init__(self, on_show: Callable[[], object], **kwargs):
        super().__init__(**kwargs)
        self._on_show = on_show
        self.on_msg(self._on_message)

    def _on_message(self, _widget, content, _buffers) -> None:
        # Anything else a client sends is ignored: a page must not be able to break it.
        if isinstance(content, dict) and content.get("kind") == "show":
            self._on_show()


class Panel(W.VBox):
    """A panel with an error line (class ``avp-error``), drawn now or when first shown.

    Callbacks wrapped with :meth:`guard` never let an exception reach the
    page: the message goes to an error line (the panel's, or one placed next
    to the control), the traceback of an internal error to the log. The line
    is cleared as soon as the same callback succeeds.

    With ``lazy=True`` the panel's controls are built at once and follow the
    state as usual, but its heavy part (charts, sweeps: :meth:`_draw`) waits
    until the browser shows the panel: a :class:`LazyGate` placeholder stands
    where the charts go, and :meth:`reveal` draws them from the state as it is
    then. Without a browser (tests, scripts) call :meth:`reveal`.
    """

    def __init__(self, state, lazy: bool = False, **kwargs):
        self.state = state
        self.error = error_line()
        self.status = W.HTML("")
        self.status.add_class("avp-status")
        self._quiet = False
        self._lazy = bool(lazy)
        #: True once the heavy part is drawn; the redraw methods do nothing before.
        self._drawn = False
        self.gate = LazyGate(self.guard(self.reveal)) if self._lazy else None
        super().__init__(**kwargs)
        self.add_class("avp-panel")

    def _gate(self) -> list:
        """The placeholder, as a list of children ([] for a panel drawn at once)."""
        return [self.gate] if self.gate is not None else []

    def _finish(self) -> None:
        """End of a subclass's ``__init__``: draw now, unless lazy."""
        if not self._lazy:
            self.reveal()

    def _draw(self) -> None:
        """Draw the heavy part from the current state (what a lazy panel defers)."""

    def reveal(self) -> Panel:
        """Draw the heavy part now if it is not drawn yet; returns the panel.

        Errors propagate (through :meth:`guard` when the browser asked), and the
        panel stays undrawn so the next request tries again.
        """
        if self._drawn:
            return self
        self._drawn = True
        try:
            self._draw()
        except BaseException:
            self._drawn = False
            raise
        if self.gate is not None:
            self.gate.layout.display = "none"
        return self

    @contextlib.contextmanager
    def _quietly(self):
        """Callbacks that check ``self._quiet`` skip their redraw inside this block."""
        self._quiet = True
        try:
            yield
        finally:
            self._quiet = False

    def show_error(self, message: str, line: W.HTML | None = None) -> None:
        show_error(line or self.error, message)

    def clear_error(self, line: W.HTML | None = None) -> None:
        clear_error(line or self.error)

    def guard(self, fn: Callable, line: W.HTML | None = None) -> Callable:
        """Wrap a widget callback: errors become a one-line message on ``line``.

        ``line`` defaults to the panel's error line; on success it is cleared.
        """
        target = line if line is not None else self.error

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            try:
                result = fn(*args, **kwargs)
            except Exception as exc:  # the UI never shows a traceback
                if not isinstance(exc, AVPDataError):
                    log.exception("panel callback failed")
                show_error(target, one_line(exc))
                target._avp_owner = "guard"
                return None
            # Clear what a guarded callback said on this line; a message shown by hand stays.
            if getattr(target, "_avp_owner", None) == "guard":
                clear_error(target)
            return result

        return wrapper


def error_line() -> W.HTML:
    """A hidden error line (class ``avp-error``), shown by :func:`show_error`."""
    line = W.HTML("", layout=W.Layout(display="none"))
    line.add_class("avp-error")
    return line


def show_error(line: W.HTML, message: str) -> None:
    line._avp_owner = None
    line.value = f'<div class="avp-error-text" role="alert">{html.escape(message)}</div>'
    line.layout.display = None


def clear_error(line: W.HTML) -> None:
    line.value = ""
    line.layout.display = "none"


# --------------------------------------------------------------------------- models


def result_label(feature_set: str, cv: str, include_armed: bool = True) -> str:
    """The key a training result is filed under (as the shipped results are)."""
    return f"{feature_set}/{cv}" + ("" if include_armed else "/no-armed")


def scheme_label(scheme: str) -> str:
    """A CV scheme's short description (``"runs"`` -> ``"runs held out"``), one wording everywhere."""
    from avpviz import evaluate

    return evaluate.CV_DESCRIPTIONS.get(scheme, (f"{scheme} CV",))[0]


def pretty_label(label: str) -> str:
    """``paper/runs`` -> ``paper features, runs held out`` for menus."""
    parts = label.split("/")
    if len(parts) < 2:
        return label
    text = f"{parts[0]} features, {scheme_label(parts[1])}"
    return text + (", no ArmDisarm" if "no-armed" in parts[2:] else "")


def model_name(key: str) -> str:
    """Display name of a model key (the key itself when unknown)."""
    from avpviz.catalog import MODELS  # not avpviz.models: no scikit-learn before training

    return MODELS[key].name if key in MODELS else key


def model_options(results: dict) -> list[tuple[str, tuple[str, str]]]:
    """Dropdown options: one per (result, model)."""
    options = []
    for label, result in results.items():
        for key in result.models:
            if key in result.scores:
                options.append((f"{model_name(key)} · {pretty_label(label)}", (label, key)))
    return options


def best_model(results: dict) -> tuple[str, str] | None:
    """The (label, key) with the highest mean F1 (the paper tunes T on its best model)."""

    def f1(v):
        label, key = v
        m = results[label].summary.get(key, {}).get("f1", {}).get("mean", float("nan"))
        return -1.0 if m != m else m

    values = [v for _, v in model_options(results)]
    return max(values, key=f1) if values else None


def describe_model(results: dict, choice) -> str:
    """One line saying which model, feature set and CV scheme a panel shows, and whence."""
    if not choice or choice[0] not in results:
        return "<i>No model yet: train one in panel 3.</i>"
    label, key = choice
    result = results[label]
    origin = (
        "precomputed (shipped or cached results)"
        if result.cached.get(key)
        else "trained in this session"
    )
    armed = "" if result.include_armed else ", without ArmDisarm"
    return (
        f"Showing <b>{html.escape(model_name(key))}</b> · {html.escape(result.feature_set)} "
        f"features · {html.escape(scheme_label(result.scheme))}{armed} <small>({origin}; "
        "choosing another model in any panel changes them all)</small>"
    )


class ModelChooser(W.VBox):
    """A model dropdown bound to one trait of the app state (``current`` or ``compare``).

    Every panel that shows a model holds one; choosing in any of them sets the
    state, and every chooser follows. Shows the choice in a line with CSS class
    ``avp-current-model``.
    """

    def __init__(self, state, css: str, trait: str = "current", allow_none: bool = False):
        self._state = state
        self._trait = trait
        self._allow_none = allow_none
        self.dropdown = W.Dropdown(description="Model", layout=W.Layout(width="min(560px, 100%)"))
        self.dropdown.add_class(css)
        self.line = W.HTML()
        if trait == "current":
            self.line.add_class("avp-current-model")
        super().__init__([self.dropdown, self.line])
        self._syncing = False
        self.dropdown.observe(self._on_pick, names="value")
        state.observe(lambda _c: self.refresh(), names=["results", trait])
        self.refresh()

    @property
    def value(self):
        return getattr(self._state, self._trait)

    def refresh(self) -> None:
        options: list = model_options(self._state.results)
        if self._allow_none:  # "" not None: a Dropdown shows None as a blank box
            options = [("(none)", ""), *options]
        want = getattr(self._state, self._trait) or ""
        values = [v for _, v in options]
        self._syncing = True
        try:
            self.dropdown.options = options
            self.dropdown.value = want if want in values else (values[0] if values else None)
        finally:
            self._syncing = False
        if self._trait == "current":
            self.line.value = describe_model(self._state.results, self.dropdown.value)

    def _on_pick(self, change) -> None:
        if not self._syncing:
            setattr(self._state, self._trait, change["new"] or None)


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


# --------------------------------------------------------------------------- views

METRICS = _utils.METRICS
METRIC_NAMES = _utils.METRIC_LABELS


def metrics_table(result) -> str:
    """HTML of the paper's Table III layout: metrics x models, mean ± std, best per row bold."""
    keys = [m for m in result.models if m in result.summary]
    header = ["Metric"] + [model_name(k) for k in keys]
    rows, bold = [], set()
    for i, metric in enumerate(METRICS):
        means = [result.summary[k][metric]["mean"] for k in keys]
        row = [METRIC_NAMES[metric]]
        for k in keys:
            s = result.summary[k][metric]
            row.append(f"{s['mean']:.3f} ± {s['std']:.3f}")
        finite = [m for m in means if m == m]
        if finite:
            best = max(finite)
            bold |= {(i, j + 1) for j, m in enumerate(means) if m == best}
        rows.append(row)
    times = ["Fit + predict [s]"] + [
        "precomputed"
        if result.cached.get(k)
        else f"{result.fit_seconds.get(k, 0) + result.predict_seconds.get(k, 0):.1f}"
        for k in keys
    ]
    rows.append(times)
    notes = [
        f"<li><b>{html.escape(model_name(k))}</b>: {html.escape(result.notes[k])}</li>"
        for k in keys
        if result.notes.get(k)
    ]
    return (
        html_table(rows, header, bold=bold)
        + "<small>Mean ± std over the folds, each fold scored at its own alarm threshold "
        "(0.5 for classifiers); 'precomputed': taken from the shipped results or the cache, "
        "so no time was spent in this run.</small>"
        + (f"<ul class='avp-notes'>{''.join(notes)}</ul>" if notes else "")
    )


def _num(x: float, digits: int = 4) -> str:
    return "n/a" if x != x else f"{x:.{digits}f}"


def fpfn_text(r: th.Rates) -> str:
    """The plain-text readout (class ``avp-fpfn``) for one operating point, three lines."""
    return (
        f"T = {r.threshold:.3f}   FP = {r.fp:,}   FN = {r.fn:,}   TP = {r.tp:,}   TN = {r.tn:,}\n"
        f"FP rate = {_num(r.fpr)}   FN rate = {_num(r.fnr)}   queue rate = {_num(r.queue_rate)}\n"
        f"precision = {_num(r.precision)}   recall = {_num(r.recall)}   F1 = {_num(r.f1)}   "
        f"accuracy = {_num(r.accuracy)}"
    )


def fpfn_note(r: th.Rates) -> str:
    """A plain sentence for the edge cases of an operating point (empty when none)."""
    if r.tp + r.fp == 0:
        return (
            "At this T no sample scores above the threshold: the detector flags nothing, so "
            "every attack is missed (recall 0) and precision is undefined."
        )
    if r.tn + r.fn == 0:
        return "At this T every sample is flagged: no attack is missed, but every normal one is a false alarm."
    return ""


def confusion_html(r: th.Rates) -> str:
    """A 2 x 2 confusion matrix (class ``avp-confusion``), cells shaded by count."""
    top = max(r.tp, r.fp, r.tn, r.fn, 1)

    def cell(n: int, rgb: str, what: str) -> str:
        alpha = 0.08 + 0.6 * n / top
        return (
            f'<td style="background: rgba({rgb}, {alpha:.2f})" title="{what}">'
            f"<b>{n:,}</b><br><small>{what}</small></td>"
        )

    return (
        '<table class="avp-confusion"><tr><th></th><th>flagged (score &gt; T)</th>'
        "<th>not flagged</th></tr>"
        f"<tr><th>attack</th>{cell(r.tp, '213, 94, 0', 'TP')}{cell(r.fn, '213, 94, 0', 'FN')}</tr>"
        f"<tr><th>normal</th>{cell(r.fp, '0, 114, 178', 'FP')}{cell(r.tn, '0, 114, 178', 'TN')}</tr>"
        "</table>"
    )


def operating_xy(r: th.Rates) -> dict[str, tuple[float, float]]:
    """ROC and PR coordinates of an operating point; -1 marks undefined precision."""
    prec = r.precision if r.precision == r.precision else -1.0
    return {"roc": (float(r.fpr), float(r.tpr)), "pr": (float(r.recall), float(prec))}


class ThresholdView:
    """Everything the panel shows for one model, computed once (the fit step).

    Moving the threshold only indexes :attr:`sweep` and sets chart params.
    """

    def __init__(self, result, key: str, bins: int = 50):
        mask = np.isfinite(result.scores[key])
        self.key = key
        self.y = result.y[mask]
        self.scores = result.scores[key][mask]
        self.folds = result.fold[mask]
        self.sweep = th.sweep(self.y, self.scores)
        self.hist = th.histograms(self.y, self.scores, bins=bins, range=(0.0, 1.0))
        self.roc = th.roc_points(self.sweep)
        self.pr = th.pr_points(self.sweep)
        self.bands = th.fold_bands(self.y, self.scores, self.folds)

    def margin_rows(self, lo: float, hi: float) -> list[dict]:
        margins = list(th.PAPER_MARGINS)
        if (lo, hi) not in margins:
            margins.insert(0, (lo, hi))
        return th.margin_table(self.y, self.scores, margins=margins)


STYLE = W.HTML(
    """<style>
.avp-table {border-collapse: collapse; font-size: 13px; margin: 4px 0;}
.avp-table th, .avp-table td {border-bottom: 1px solid #ddd; padding: 2px 8px; text-align: right;}
.avp-table th:first-child, .avp-table td:first-child {text-align: left;}
.avp-error-text {color: #a40000; background: #fff0f0; border-left: 4px solid #D55E00; padding: 4px 8px;}
.avp-warn {color: #6b4e00; background: #fff8e0; border-left: 4px solid #E69F00; padding: 4px 8px;}
.avp-badge-ok {background: #009E73; color: white; padding: 1px 8px; border-radius: 8px;}
.avp-badge-bad {background: #D55E00; color: white; padding: 1px 8px; border-radius: 8px;}
.avp-readout {font-family: monospace; font-size: 13px; white-space: pre-wrap; word-break: normal; overflow-wrap: normal;}
.avp-table td {white-space: nowrap;}
.avp-table.avp-prose td {white-space: normal; text-align: left; vertical-align: top; max-width: 60ch;}
.avp-confusion {border-collapse: collapse; font-size: 13px; margin: 4px 0;}
.avp-confusion td, .avp-confusion th {border: 1px solid #ccc; padding: 4px 10px; text-align: center; white-space: nowrap;}
.avp-chart-grid {display: grid; grid-template-columns: repeat(auto-fit, minmax(480px, 1fr)); gap: 8px; max-width: 100%;}
.avp-chart-grid > * {min-width: 0; overflow-x: auto;}
.avp-current-model {font-size: 13px;}
.avp-downloads a, a.avp-download {color: #0b5cad; text-decoration: underline; cursor: pointer;}
.avp-help {font-size: 12px; color: #333;}
</style>"""
)
