"""Threshold panel: the detector's T, live FP/FN, curves, the paper's margins, choosing T."""

from __future__ import annotations

import html
import math

import ipywidgets as W
import traitlets

from avpviz import threshold as th
from avpviz._imports import lazy_module
from avpviz.errors import AVPDataError
from avpviz.slider import GRID_STEPS, scenario_rates_of, slider_table
from avpviz.threshold import ThresholdView, operating_xy, threshold_view
from avpviz.ui.chooser import ModelChooser
from avpviz.ui.labels import distinct_names
from avpviz.ui.live import ParamBus, ThresholdSlider, live_chart
from avpviz.ui.panel import Panel, error_line
from avpviz.ui.style import STYLE
from avpviz.ui.tables import confusion_html, fpfn_note, fpfn_text, margin_html


def _fmt_t(t: float) -> str:
    return "below all scores" if t == -math.inf else f"{t:.3f}"


HELP = (
    "<div class='avp-help'><b>Reading the numbers.</b> FP: normal samples flagged (false "
    "alarms); FN: attack samples missed. <b>Queue rate</b>: the share of all samples flagged, "
    "i.e. how much an operator would have to look at. All numbers here pool every out-of-fold "
    "sample into one count (<b>pooled</b>); Table III in panel 3 gives the <b>mean over the "
    "folds</b> of each fold's score at the model's alarm threshold (0.5 for the classifiers), "
    "so its F1 can differ from the pooled F1 here even at the same T. A sample is flagged when its score is above T: at T = 1 nothing is flagged; "
    "<i>below all scores</i> means every sample is flagged.</div>"
)

COST_HELP = (
    "<small>Cost of a FP: what one false alarm costs, counting one missed attack "
    "(FN) as 1. A value of 10 means a false alarm is ten times worse than a miss, "
    "which pushes T up.</small>"
)

MARGIN_HELP = (
    "<b>The paper's detection margins (Table IV).</b> <small>Inside the band "
    "[lo, hi] a sample counts as unsure, against both classes: a normal sample is "
    "misclassified when its score is above lo, an attack sample when below hi.</small>"
)

# Altair is imported when the first chart is drawn (a lazy panel: when it is shown).
charts = lazy_module("avpviz.charts")


class KernelText:
    """The kernel's copy of a text the page draws by itself (tests and Export read it).

    Never sent: the page computes the same text from the slider's table
    (:data:`avpviz.slider.SLIDER_JS`).
    """

    def __init__(self) -> None:
        self.value = ""


def verdict_html(results: dict, data) -> str:
    """The verdict of :func:`avpviz.findings.verdict` on the results trained so far, with its source."""
    from avpviz import findings  # a panel on screen only (see _draw)

    grid: dict = {}
    for r in results.values():
        grid.setdefault((r.feature_set, r.scheme), r)
    v = findings.verdict(grid, data)
    if v is None:
        return (
            "<div class='avp-help'><b>Verdict.</b> Needs a classifier trained on data with a "
            "moving-car attack subset and a normal subset (train with <i>recordings held "
            "out</i> for the honest figure).</div>"
        )
    return (
        f"<div class='avp-help'><b>Verdict.</b> {html.escape(v.text)} "
        f"<small>[{html.escape(v.source_text)}]</small></div>"
    )


class ThresholdPanel(Panel):
    """Tune the detection threshold T on out-of-fold attack probabilities.

    CSS classes: ``avp-model-select``, ``avp-current-model``, ``avp-compare``,
    ``avp-threshold`` (the in-page slider, :class:`~avpviz.ui.live.ThresholdSlider`,
    with its ``avp-fpfn`` plain-text readout, ``avp-confusion`` 2 x 2 matrix and
    ``avp-scenarios`` table), ``avp-margin`` (range slider), ``avp-margin-table``,
    ``avp-cost``, ``avp-min-cost``, ``avp-target-far`` (the false-alarm-rate target),
    ``avp-for-far`` (its button), ``avp-max-f1``, ``avp-verdict`` (the verdict on the
    method, computed from the results trained so far), ``avp-error``.

    The slider moves in the page: the kernel sends the counts at every slider
    position once per shown model (:meth:`show_model`) and hears the settled T
    (:meth:`update`). Lazy (``lazy=True``): the sweep, the charts and the paper's
    checks are drawn when the panel is first shown (:meth:`Panel.reveal`).
    """

    page_name = "threshold"

    def __init__(self, state, **kwargs):
        super().__init__(state, **kwargs)
        self.view: ThresholdView | None = None
        self.compared_view: ThresholdView | None = None
        self._threshold_widgets(state)
        self._choice_widgets()
        self.charts = W.Box()
        self.charts.add_class("avp-chart-grid")
        self._charts: list = []
        # The margin's params travel in one message (avpviz.ui.live); T moves in the page.
        self.bus = ParamBus()
        self._built: tuple | None = None
        self._scores: list = [None, None]
        self._scenario_rates: list = []
        self.paper = W.Box()  # the paper's checks, drawn with the charts
        self._wire(state)
        self.children = self._layout()
        self._finish()

    def _threshold_widgets(self, state) -> None:
        self.chooser = ModelChooser(state, "avp-model-select")
        self.select = self.chooser.dropdown
        self.compare = ModelChooser(state, "avp-compare", trait="compare", allow_none=True)
        self.compare.dropdown.description = "Compare"
        self.slider = ThresholdSlider(value=state.threshold)
        self.slider.add_class("avp-threshold")
        self.slider.avp_label = "Threshold"  # the name a refused value is reported under
        # What the page shows at the settled T, kept here (never sent).
        self.fpfn, self.confusion, self.note = KernelText(), KernelText(), KernelText()
        self.margin = W.FloatRangeSlider(
            value=tuple(state.margin),
            min=0.0,
            max=1.0,
            step=0.01,
            description="Margin",
            continuous_update=True,
            layout=W.Layout(width="min(560px, 100%)"),
            style={"description_width": "90px"},
        )
        self.margin.add_class("avp-margin")
        self.margin_table = W.HTML()
        self.margin_table.add_class("avp-margin-table")
        self.verdict = W.HTML()
        self.verdict.add_class("avp-verdict")

    def _choice_widgets(self) -> None:
        # Plain number boxes: a bad number is refused with a message (choose), not clamped.
        self.cost = W.FloatText(
            value=1.0,
            description="Cost of a FP",
            style={"description_width": "90px"},
        )
        self.cost.add_class("avp-cost")
        self.min_cost = W.Button(description="Minimum cost")
        self.min_cost.add_class("avp-min-cost")
        self.false_alarm_target = W.FloatText(
            value=0.01,
            step=0.005,
            description="Target FP rate",
            style={"description_width": "100px"},
        )
        self.false_alarm_target.add_class("avp-target-far")
        self.meet_false_alarm_target = W.Button(description="Meet target FP rate")
        # The choices' inputs live in the state (the share link carries them).
        traitlets.link((self.state, "cost"), (self.cost, "value"))
        traitlets.link((self.state, "target_far"), (self.false_alarm_target, "value"))
        self.meet_false_alarm_target.add_class("avp-for-far")
        self.max_f1 = W.Button(description="Maximum F1")
        self.max_f1.add_class("avp-max-f1")
        self.choice = W.HTML()
        self.choice.add_class("avp-choice")
        self.choice_error = error_line()

    def _wire(self, state) -> None:
        self.chooser.dropdown.observe(self.guard(lambda _c: self.show_model()), names="value")
        self.compare.dropdown.observe(self.guard(lambda _c: self.show_model()), names="value")
        self.slider.observe(self.guard(lambda c: self.update(c["new"])), names="value")
        state.observe(self.guard(self._on_state_threshold), names="threshold")
        self.margin.observe(self.guard(lambda c: setattr(state, "margin", c["new"])), names="value")
        state.observe(self.guard(lambda _c: self.show_margin()), names="margin")
        state.observe(self.guard(lambda _c: self._rebuild_if_moved()), names="url_applied")
        state.observe(self.guard(lambda _c: self._rebuild_if_retrained()), names="results")
        for button, how in (
            (self.min_cost, "cost"),
            (self.meet_false_alarm_target, "false_alarm_rate"),
            (self.max_f1, "f1"),
        ):
            button.on_click(self.guard(lambda _b, how=how: self.choose(how), self.choice_error))

    def _layout(self) -> list:
        row = W.Layout(flex_flow="row wrap")
        return [
            STYLE,
            self.chooser,
            self.compare,
            self.slider,
            self.error,
            *self._gate(),
            self.verdict,
            W.HTML(HELP),
            self.charts,
            W.HTML(
                "<small>FP and FN rate lines: all out-of-fold samples pooled, the numbers "
                "above. Shaded: the 10-90 % range of the folds taken one at a time; a wide "
                "band means the folds disagree, as they do under blocked CV.</small>"
            ),
            W.HBox([self.cost, self.min_cost], layout=row),
            W.HTML(COST_HELP),
            W.HBox(
                [self.false_alarm_target, self.meet_false_alarm_target, self.max_f1], layout=row
            ),
            self.choice_error,
            self.choice,
            W.HTML(MARGIN_HELP),
            self.margin,
            self.margin_table,
            self.paper,
        ]

    def _draw(self) -> None:
        # avpviz.findings and the checks' arithmetic: work for a panel on screen only
        from avpviz.ui.paper import paper_checks_widget

        self.paper.children = [paper_checks_widget()]
        self.show_model()

    # ------------------------------------------------------------------ model

    def show_model(self) -> None:
        """Build the views and charts of the current (and compared) model, send the table."""
        if not self._drawn:
            return  # a lazy panel not shown yet: reveal() draws from the state then
        current, other = self.state.current, self.state.compare
        results = self.state.results
        self._scores = self._shown_scores()
        self.verdict.value = verdict_html(results, self.state.dataset)
        # A choice ("minimum total cost ... T = ...") belongs to the model it was made on.
        self.choice.value = ""
        if not current or current[0] not in results:
            self.view = self.compared_view = None
            self.fpfn.value = "Train a model first (panel 3)."
            self.confusion.value = self.note.value = self.margin_table.value = ""
            self.charts.children = []
            self._charts = []
            self.bus.attach([])
            self.slider.empty = self.fpfn.value
            self.slider.show(None, {})
            return
        self.view = threshold_view(results[current[0]], current[1])
        self.compared_view = None
        if other and other != current and other[0] in results:
            self.compared_view = threshold_view(results[other[0]], other[1])
        views = self._views()
        picks = [p for p in (current, other if self.compared_view is not None else None) if p]
        names = distinct_names(picks, results)  # the setting where two could be confused
        T = self.slider.value
        built = charts.threshold_charts(views, names, T, self.margin.value)
        css = ("avp-hist-chart", "avp-rates-chart", "avp-roc-chart", "avp-pr-chart")
        self._charts = [live_chart(c, name) for c, name in zip(built, css, strict=True)]
        self.bus.attach(self._charts)
        self._built = (T, tuple(self.margin.value))
        self._scenario_rates = [
            scenario_rates_of(results[p[0]], w.key)
            for p, w in zip((current, other), views, strict=False)
        ]
        table = slider_table([w.sweep for w in views], names, self._scenario_rates)
        with self.slider.hold_sync():
            self.slider.exact = self._exact(T)
            self.slider.show(
                table, dict(zip(("hist", "rates", "roc", "pr"), self._charts, strict=True))
            )
        self.charts.children = self._charts
        self.update(T)
        self.show_margin()

    def _views(self) -> list[ThresholdView]:
        return [w for w in (self.view, self.compared_view) if w is not None]

    def _exact(self, T: float) -> dict:
        """Counts at a T off the slider's grid (set by a choice or a link), for the page."""
        if int(round(T * GRID_STEPS)) / GRID_STEPS == T or self.view is None:
            return {}
        rates = [w.sweep.at(T) for w in self._views()]
        flagged = [
            None if s is None else [int(x) for x in s.flagged(T)] for s in self._scenario_rates
        ]
        return {
            "T": T,
            "tp": [r.tp for r in rates],
            "fp": [r.fp for r in rates],
            "flagged": flagged,
        }

    def _shown_scores(self) -> list:
        picks = [self.state.current, self.state.compare]
        return [
            self.state.results[p[0]].scores.get(p[1]) if p and p[0] in self.state.results else None
            for p in picks
        ]

    def _rebuild_if_retrained(self) -> None:
        """Same model chosen, new scores (Recompute): the view must follow."""
        now = self._shown_scores()
        if any(a is not b for a, b in zip(now, self._scores, strict=True)):
            self.show_model()

    def _rebuild_if_moved(self) -> None:
        """After a link set T or the margin: charts drawn from their spec need them in it."""
        if self._charts and self._built != (self.state.threshold, tuple(self.state.margin)):
            self.show_model()

    # ------------------------------------------------------------------ hot path

    def _on_state_threshold(self, change) -> None:
        if self.slider.value != change["new"]:
            self.set_threshold(change["new"])  # a link or another panel set T

    def set_threshold(self, T: float) -> None:
        """Move the slider from the kernel (a choice, a link): the page redraws from it."""
        with self.slider.hold_sync():
            self.slider.exact = self._exact(T)
            self.slider.value = T

    def update(self, T: float) -> None:
        """The settled T (the page's slider released, or set here): what follows it.

        The page has drawn the readout, the matrix and the charts by itself; here
        the kernel's copies follow (the readout texts, the charts' params, without
        a message) and the state (the share link, Export, the replay).
        """
        try:
            self._follow(T)
        finally:
            self.state.threshold = T

    def _follow(self, T: float) -> None:
        if self.view is None:
            return
        r = self.view.sweep.at(T)
        note = fpfn_note(r)
        self.fpfn.value = f'<pre class="avp-readout">{html.escape(fpfn_text(r))}</pre>'
        self.confusion.value = confusion_html(r)
        self.note.value = f'<div class="avp-warn">{html.escape(note)}</div>' if note else ""
        if not self._charts:
            return
        ops = [operating_xy(w.sweep.at(T)) for w in self._views()]
        hist, rates, roc, pr = self._charts
        moved: dict = {hist: {"threshold": T}, rates: {"threshold": T}}
        for chart, kind in ((roc, "roc"), (pr, "pr")):
            moved[chart] = {"threshold": T}
            for i, op in enumerate(ops):
                moved[chart][f"op{i}_x"], moved[chart][f"op{i}_y"] = op[kind]
        self.bus.follow(moved)

    # ------------------------------------------------------------------ margins and choices

    def show_margin(self) -> None:
        lo, hi = self.state.margin
        if tuple(self.margin.value) != (lo, hi):
            self.margin.value = (lo, hi)
        if self.view is None:
            return
        if self._charts:
            self.bus.set({self._charts[0]: {"margin_lo": lo, "margin_hi": hi}})
        self.margin_table.value = margin_html(self.view.margin_rows(lo, hi), bold_first=True)

    def choose(self, how: str) -> None:
        self.reveal()
        if self.view is None:
            raise AVPDataError("train a model first (panel 3)")
        s = self.view.sweep
        check_choice_inputs(how, self.cost.value, self.false_alarm_target.value)
        if how == "cost":
            r = th.threshold_min_cost(s, self.cost.value)
            what = (
                f"minimum total cost with a false alarm costing {self.cost.value:g} and a "
                "missed attack 1"
            )
        elif how == "false_alarm_rate":
            r = th.threshold_for_fpr(s, self.false_alarm_target.value)
            what = f"lowest T with FP rate ≤ {self.false_alarm_target.value:g}"
        else:
            r = th.threshold_max_f1(s)
            what = "maximum F1"
        T = min(max(r.threshold, 0.0), 1.0) if math.isfinite(r.threshold) else 0.0
        extra = ""
        if r.tp + r.fp == 0:
            extra = (
                " At this T nothing is flagged: no false alarms, but every attack is missed "
                "(recall 0). No lower T meets the goal better."
            )
        elif r.threshold == -math.inf:
            extra = below_all_note(s)
        self.choice.value = (
            f"<small>{html.escape(what)}: T = {_fmt_t(r.threshold)}.{html.escape(extra)}</small>"
        )
        self.set_threshold(T)


def check_choice_inputs(how: str, cost: float, far: float) -> None:
    """Refuse a cost below 0 or a target FP rate outside [0, 1] (never clamp them)."""
    if how == "cost" and not (math.isfinite(cost) and cost >= 0):
        raise AVPDataError(
            f"the cost of a FP must be a number of 0 or more (a missed attack costs 1); got {cost:g}"
        )
    if how == "false_alarm_rate" and not (math.isfinite(far) and 0 <= far <= 1):
        raise AVPDataError(f"the target FP rate must be a number from 0 to 1; got {far:g}")


def below_all_note(sweep) -> str:
    """What the slider shows when the choice is 'below all scores' (T = 0 flags only scores > 0)."""
    r0 = sweep.at(0.0)
    kept = r0.tn + r0.fn
    if kept == 0:
        return " 'Below all scores': every sample is flagged; the slider shows it at T = 0."
    return (
        f" 'Below all scores': every sample is flagged. The slider stops at T = 0, where the "
        f"{kept:,} samples scoring exactly 0 are not flagged, so the readout there differs."
    )
