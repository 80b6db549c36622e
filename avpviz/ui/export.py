"""Export panel: tables and scores as CSV, charts as PNG/SVG, as browser downloads."""

from __future__ import annotations

import base64
import html
import io

import ipywidgets as W
import numpy as np
import pandas as pd

from avpviz import charts
from avpviz import threshold as th
from avpviz.ui.common import STYLE, Panel
from avpviz.ui.threshold import ThresholdView, model_options


def metrics_frame(result) -> pd.DataFrame:
    """Per model: mean and std of each metric, fit and predict seconds."""
    rows = []
    for key in result.models:
        if key not in result.summary:
            continue
        row = {"model": key, "note": result.notes.get(key, "")}
        for metric, s in result.summary[key].items():
            row[f"{metric}_mean"] = s["mean"]
            row[f"{metric}_std"] = s["std"]
        row["fit_seconds"] = result.fit_seconds.get(key)
        row["predict_seconds"] = result.predict_seconds.get(key)
        rows.append(row)
    return pd.DataFrame(rows)


def _link(name: str, data: bytes, mime: str) -> str:
    b64 = base64.b64encode(data).decode("ascii")
    return (
        f'<a download="{html.escape(name)}" href="data:{mime};base64,{b64}" '
        f'class="avp-download">{html.escape(name)}</a> ({len(data) / 1024:,.0f} KiB)'
    )


def _csv(frame: pd.DataFrame) -> bytes:
    buf = io.StringIO()
    frame.to_csv(buf, index=False)
    return buf.getvalue().encode()


class ExportPanel(Panel):
    """Prepare downloads for the selected result and model.

    CSS classes: ``avp-export-model``, ``avp-export`` (button),
    ``avp-downloads`` (the links), ``avp-error``.
    """

    title = "6 · Export"

    def __init__(self, state, **kwargs):
        super().__init__(state, **kwargs)
        self.model = W.Dropdown(description="Model", layout=W.Layout(width="560px"))
        self.model.add_class("avp-export-model")
        self.button = W.Button(description="Prepare downloads", icon="file-export")
        self.button.add_class("avp-export")
        self.links = W.HTML()
        self.links.add_class("avp-downloads")
        self.button.on_click(self.guard(lambda _b: self.prepare()))
        state.observe(self.guard(lambda _c: self._on_results()), names="results")
        self.children = [STYLE, W.HBox([self.model, self.button]), self.error, self.links]
        self._on_results()

    def _on_results(self) -> None:
        options = model_options(self.state.results)
        self.model.options = options
        self.links.value = ""

    def prepare(self) -> None:
        if not self.model.value:
            raise ValueError("train a model first")
        self.clear_error()
        label, key = self.model.value
        result = self.state.results[label]
        view = ThresholdView(result, key)
        T = self.state.threshold
        margins = pd.DataFrame(th.margin_table(view.y, view.scores))
        stem = f"avpviz-{key}-{result.feature_set}-{result.scheme}"
        hist = charts.score_histogram(view.hist, threshold=T, log_y=True)
        roc = charts.roc_chart(view.roc, threshold=T)
        links = [
            _link(f"{stem}-metrics.csv", _csv(metrics_frame(result)), "text/csv"),
            _link(f"{stem}-margins.csv", _csv(margins), "text/csv"),
            _link(f"{stem}-scores.csv", _csv(result.scores_frame()), "text/csv"),
            _link(f"{stem}-histogram.png", charts.to_png(hist), "image/png"),
            _link(f"{stem}-histogram.svg", charts.to_svg(hist).encode(), "image/svg+xml"),
            _link(f"{stem}-roc.png", charts.to_png(roc), "image/png"),
        ]
        self.links.value = (
            "<br>".join(links)
            + f"<br><small>Threshold T = {T:.3f}; {np.isfinite(view.scores).sum():,} scored samples.</small>"
        )
