"""Threshold panel: the detector's T, live FP/FN, curves, the paper's margins, choosing T."""

from __future__ import annotations

import html
import math

import ipywidgets as W
import numpy as np

from avpviz import charts, models
from avpviz import threshold as th
from avpviz.ui.common import STYLE, Panel, chart_widget, html_table
from avpviz.ui.train import pretty_label


def model_options(results: dict) -> list[tuple[str, tuple[str, str]]]:
    """Dropdown options: one per (result, model)."""
    options = []
    for label, result in results.items():
        for key in result.models:
            if key in result.scores:
                name = models.MODELS[key].name if key in models.MODELS else key
                options.append((f"{name} · {pretty_label(label)}", (label, key)))
    return options


def choose_model(dropdown, results: dict, default=None) -> bool:
    """Refill a model dropdown from ``results``, keeping its choice while it is offered.

    Otherwise picks ``default(values)`` (default: the first). Returns False when
    there is nothing to choose.
    """
    options = model_options(results)
    current = dropdown.value
    dropdown.options = options
    values = [v for _, v in options]
    if values:
        dropdown.value = current if current in values else (default or (lambda v: v[0]))(values)
    return bool(values)


def _fmt_t(t: float) -> str:
    return "below all scores" if t == -math.inf else f"{t:.3f}"


def fpfn_text(r: th.Rates) -> str:
    """The plain-text readout (class ``avp-fpfn``) for one operating point."""

    def pct(x):
        return "n/a" if x != x else f"{x:.4f}"

    return (
        f"T = {r.threshold:.3f}  |  FP = {r.fp:,}  FN = {r.fn:,}  TP = {r.tp:,}  TN = {r.tn:,}  |  "
        f"FP rate = {pct(r.fpr)}  FN rate = {pct(r.fnr)}  |  precision = {pct(r.precision)}  "
        f"recall = {pct(r.recall)}  F1 = {pct(r.f1)}  accuracy = {pct(r.accuracy)}  "
        f"queue rate = {pct(r.queue_rate)}"
    )


class ThresholdView:
    """Everything the panel shows for one model, computed once (the fit step).

    Moving the threshold only indexes :attr:`sweep` and sets chart params.
    """

    def __init__(self, result, key: str, bins: int = 50):
        mask = np.isfinite(result.scores[key])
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


class ThresholdPanel(Panel):
    """Tune the detection threshold T on out-of-fold attack probabilities.

    CSS classes: ``avp-model-select``, ``avp-threshold`` (slider),
    ``avp-fpfn`` (plain-text readout), ``avp-margin`` (range slider),
    ``avp-margin-table``, ``avp-cost``, ``avp-min-cost``, ``avp-target-far``,
    ``avp-for-far``, ``avp-max-f1``, ``avp-error``.
    """

    title = "4 · Threshold"

    def __init__(self, state, **kwargs):
        super().__init__(state, **kwargs)
        self.view: ThresholdView | None = None
        self.select = W.Dropdown(description="Model", layout=W.Layout(width="560px"))
        self.select.add_class("avp-model-select")
        self.slider = W.FloatSlider(
            value=state.threshold,
            min=0.0,
            max=1.0,
            step=0.001,
            readout_format=".3f",
            description="Threshold T",
            continuous_update=True,
            layout=W.Layout(width="560px"),
            style={"description_width": "90px"},
        )
        self.slider.add_class("avp-threshold")
        self.fpfn = W.HTML()
        self.fpfn.add_class("avp-fpfn")
        self.margin = W.FloatRangeSlider(
            value=(0.4, 0.5),
            min=0.0,
            max=1.0,
            step=0.01,
            description="Margin",
            continuous_update=True,
            layout=W.Layout(width="560px"),
            style={"description_width": "90px"},
        )
        self.margin.add_class("avp-margin")
        self.margin_table = W.HTML()
        self.margin_table.add_class("avp-margin-table")
        self.cost = W.BoundedFloatText(
            value=1.0,
            min=0.0,
            max=1e6,
            description="Cost FP : FN",
            style={"description_width": "90px"},
        )
        self.cost.add_class("avp-cost")
        self.min_cost = W.Button(description="Minimum cost")
        self.min_cost.add_class("avp-min-cost")
        self.far = W.BoundedFloatText(
            value=0.01,
            min=0.0,
            max=1.0,
            step=0.005,
            description="Target FP rate",
            style={"description_width": "100px"},
        )
        self.far.add_class("avp-target-far")
        self.for_far = W.Button(description="Meet target FP rate")
        self.for_far.add_class("avp-for-far")
        self.max_f1 = W.Button(description="Maximum F1")
        self.max_f1.add_class("avp-max-f1")
        self.choice = W.HTML()
        self.charts = W.GridBox(layout=W.Layout(grid_template_columns="repeat(2, 460px)"))
        self._charts = []

        self.select.observe(self.guard(lambda _c: self.show_model()), names="value")
        self.slider.observe(self._on_threshold, names="value")
        self.margin.observe(self.guard(lambda _c: self.show_margin()), names="value")
        self.min_cost.on_click(self.guard(lambda _b: self.choose("cost")))
        self.for_far.on_click(self.guard(lambda _b: self.choose("far")))
        self.max_f1.on_click(self.guard(lambda _b: self.choose("f1")))
        state.observe(self.guard(lambda _c: self._on_results()), names="results")

        self.children = [
            STYLE,
            self.select,
            self.slider,
            self.fpfn,
            self.error,
            self.charts,
            W.HTML(
                "<small>FP and FN rate lines: all out-of-fold samples pooled, the numbers "
                "above. Shaded: the 10-90 % range of the folds taken one at a time; a wide "
                "band means the folds disagree, as they do under blocked CV.</small>"
            ),
            W.HBox([self.cost, self.min_cost]),
            W.HBox([self.far, self.for_far, self.max_f1]),
            self.choice,
            W.HTML(
                "<b>The paper's detection margins (Table IV).</b> <small>Inside the band "
                "[lo, hi] a sample counts as unsure, against both classes: a normal sample is "
                "misclassified when its score is above lo, an attack sample when below hi.</small>"
            ),
            self.margin,
            self.margin_table,
        ]
        self._on_results()

    # ------------------------------------------------------------------ model

    def _on_results(self) -> None:
        if not choose_model(self.select, self.state.results, default=self._best):
            self.view = None
            self.fpfn.value = "Train a model first (panel 3)."
            self.charts.children = []

    def _best(self, values):
        """The model with the highest mean F1 (the paper tunes T on its best model)."""

        def f1(v):
            label, key = v
            s = self.state.results[label].summary.get(key, {}).get("f1", {})
            m = s.get("mean", float("nan"))
            return -1.0 if m != m else m

        return max(values, key=f1)

    def show_model(self) -> None:
        if not self.select.value:
            return
        label, key = self.select.value
        self.view = ThresholdView(self.state.results[label], key)
        T = self.slider.value
        v = self.view
        # Lines: all out-of-fold samples pooled, as in the readout; bands: 10-90 % across
        # folds. (The fold median can sit far from the pooled rate: under blocked CV a
        # model may flag every sample of some folds and few of others.)
        grid = v.bands["threshold"]
        pooled = v.sweep.at_many(grid)
        bands = {name: (v.bands[name][0], v.bands[name][2]) for name in ("fpr", "fnr")}
        lines = {name: pooled[name] for name in ("fpr", "fnr")}
        built = [
            charts.score_histogram(v.hist, threshold=T, margin=self.margin.value, log_y=True),
            charts.rates_vs_threshold(
                grid, lines, bands, threshold=T, line_label="All folds pooled"
            ),
            charts.roc_chart(v.roc, threshold=T),
            charts.pr_chart(v.pr, threshold=T),
        ]
        css = ("avp-hist-chart", "avp-rates-chart", "avp-roc-chart", "avp-pr-chart")
        self._charts = [chart_widget(c, name) for c, name in zip(built, css, strict=True)]
        self.charts.children = self._charts
        self.update(T)
        self.show_margin()

    # ------------------------------------------------------------------ hot path

    def _on_threshold(self, change) -> None:
        try:
            self.update(change["new"])
        except Exception as exc:  # keep the slider alive whatever happens
            self.show_error(str(exc))

    def update(self, T: float) -> None:
        """Move the operating point: one O(log n) lookup, text and chart params."""
        self.state.threshold = T
        if self.view is None:
            return
        self.fpfn.value = (
            f'<pre class="avp-readout">{html.escape(fpfn_text(self.view.sweep.at(T)))}</pre>'
        )
        for chart in self._charts:
            chart.params.threshold = T

    # ------------------------------------------------------------------ margins and choices

    def show_margin(self) -> None:
        if self.view is None:
            return
        lo, hi = self.margin.value
        for chart in self._charts[:1]:
            chart.params.margin_lo = lo
            chart.params.margin_hi = hi
        rows = self.view.margin_rows(lo, hi)
        table = [
            [
                r["margin"],
                f"{r['normal_misclassified']:,} / {r['n_normal']:,}",
                f"{r['attack_misclassified']:,} / {r['n_attack']:,}",
                f"{r['fp_rate']:.4f}",
                f"{r['fn_rate']:.5f}",
            ]
            for r in rows
        ]
        self.margin_table.value = (
            html_table(
                table,
                [
                    "Detection margin",
                    "Normal misclassified",
                    "Attack misclassified",
                    "FP rate",
                    "FN rate",
                ],
                bold={(0, j) for j in range(5)},
            )
            + "<small>All out-of-fold samples pooled (the paper used one fold).</small>"
        )

    def choose(self, how: str) -> None:
        if self.view is None:
            raise ValueError("train a model first")
        s = self.view.sweep
        if how == "cost":
            r = th.threshold_min_cost(s, self.cost.value)
            what = f"minimum cost at FP:FN = {self.cost.value:g}"
        elif how == "far":
            r = th.threshold_for_fpr(s, self.far.value)
            what = f"lowest T with FP rate ≤ {self.far.value:g}"
        else:
            r = th.threshold_max_f1(s)
            what = "maximum F1"
        self.clear_error()
        T = min(max(r.threshold, 0.0), 1.0) if math.isfinite(r.threshold) else 0.0
        self.choice.value = f"<small>{html.escape(what)}: T = {_fmt_t(r.threshold)}</small>"
        self.slider.value = T
