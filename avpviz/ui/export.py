"""Export panel: tables, scores, charts and a report of the current state, as downloads.

The files stay in the kernel until a link is clicked: each link is a small
widget that asks the kernel for its bytes then, so a large scores file never
sits in the page (as a base64 ``data:`` URL it did, 17 MB of it).
"""

from __future__ import annotations

import datetime as _dt
import gzip
import html
import io

import anywidget
import ipywidgets as W
import numpy as np
import pandas as pd
import traitlets

from avpviz._imports import lazy_module
from avpviz.errors import AVPDataError
from avpviz.threshold import threshold_view
from avpviz.ui.chooser import ModelChooser
from avpviz.ui.labels import model_name, pretty_label
from avpviz.ui.panel import Panel
from avpviz.ui.style import STYLE
from avpviz.ui.tables import confusion_html, fpfn_text, html_table, metrics_table

# Altair is imported when the first chart is drawn (a lazy panel: when it is shown).
charts = lazy_module("avpviz.charts")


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
        row["precomputed"] = bool(result.cached.get(key))
        rows.append(row)
    return pd.DataFrame(rows)


def size_text(n: int) -> str:
    """``532 bytes``, ``12.3 KiB``, ``1.4 MiB``."""
    if n < 1024:
        return f"{n:,} bytes"
    if n < 2**20:
        return f"{n / 1024:.1f} KiB"
    return f"{n / 2**20:.1f} MiB"


def _csv(frame: pd.DataFrame) -> bytes:
    buf = io.StringIO()
    frame.to_csv(buf, index=False)
    return buf.getvalue().encode()


def scores_csv_gz(result, keys) -> bytes:
    """Out-of-fold scores of ``keys`` with label, subset, run, t, fold (and laser), gzip CSV."""
    frame = result.scores_frame()
    drop = [f"score_{k}" for k in result.models if k not in keys]
    frame = frame.drop(columns=[c for c in drop if c in frame])
    # mtime=0: the same data gives the same bytes
    return gzip.compress(_csv(frame), compresslevel=6, mtime=0)


class Download(anywidget.AnyWidget):
    """A link (class ``avp-download``) whose bytes are sent by the kernel when clicked."""

    _esm = """
    function render({ model, el }) {
      const a = document.createElement("a");
      a.className = "avp-download";
      a.href = "#";
      a.textContent = model.get("filename");
      const size = document.createElement("span");
      size.textContent = " (" + model.get("size") + ")";
      el.append(a, size);
      a.addEventListener("click", (e) => {
        e.preventDefault();
        model.send({ kind: "get" });
      });
      model.on("msg:custom", (msg, buffers) => {
        if (msg.kind !== "data" || !buffers.length) return;
        const url = URL.createObjectURL(new Blob([buffers[0]], { type: model.get("mime") }));
        const link = document.createElement("a");
        link.href = url;
        link.download = model.get("filename");
        document.body.appendChild(link);
        link.click();
        link.remove();
        setTimeout(() => URL.revokeObjectURL(url), 10000);
      });
    }
    export default { render };
    """
    filename = traitlets.Unicode("").tag(sync=True)
    mime = traitlets.Unicode("application/octet-stream").tag(sync=True)
    size = traitlets.Unicode("").tag(sync=True)

    def __init__(self, filename: str, data: bytes, mime: str, **kwargs):
        super().__init__(filename=filename, mime=mime, size=size_text(len(data)), **kwargs)
        self.data = data
        self.on_msg(self._on_request)

    def _on_request(self, _widget, content, _buffers) -> None:
        if content.get("kind") == "get":
            self.send({"kind": "data"}, buffers=[self.data])


def report_html(state, view, result, key, charts_svg: dict[str, str]) -> str:
    """A self-contained HTML report of the current state: settings, tables, charts."""
    T_ = state.threshold
    lo, hi = state.margin
    r = view.sweep.at(T_)
    margins = view.margin_rows(lo, hi)
    margin_rows = [
        [
            m["margin"],
            f"{m['normal_misclassified']:,} / {m['n_normal']:,}",
            f"{m['attack_misclassified']:,} / {m['n_attack']:,}",
            f"{m['fp_rate']:.4f}",
            f"{m['fn_rate']:.5f}",
        ]
        for m in margins
    ]
    settings = [
        ["data", state.dataset_label or "(unnamed)"],
        [
            "subsets",
            ", ".join(
                f"{sub.name} ({'attack' if sub.label else 'normal'}, "
                f"{sub.provenance.get('origin', 'real')})"
                for sub in state.dataset
            ),
        ],
        ["model", f"{model_name(key)} ({key})"],
        ["features, CV", pretty_label(f"{result.feature_set}/{result.scheme}")],
        ["include ArmDisarm", "yes" if result.include_armed else "no"],
        ["results", "precomputed" if result.cached.get(key) else "trained in this session"],
        ["threshold T", f"{T_:.3f}"],
        ["margin", f"[{lo:g}, {hi:g}]"],
        ["written", _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")],
    ]
    figures = "".join(
        f"<figure><figcaption>{html.escape(name)}</figcaption>{svg}</figure>"
        for name, svg in charts_svg.items()
    )
    return f"""<!doctype html><html><head><meta charset="utf-8">
<title>avpviz report: {html.escape(model_name(key))}</title>
<style>body {{font-family: sans-serif; max-width: 1100px; margin: auto;}}
table {{border-collapse: collapse;}} td, th {{border-bottom: 1px solid #ddd; padding: 2px 8px;}}
figure {{display: inline-block; margin: 8px;}}</style></head><body>
<h1>Anomaly Behavior Analysis: operating point report</h1>
<p>Made with avpviz from the data named below (out-of-fold scores of cross-validation).</p>
<h2>Settings</h2>{html_table(settings, ["setting", "value"])}
<h2>Operating point</h2><pre>{html.escape(fpfn_text(r))}</pre>{confusion_html(r)}
<h2>Metrics (Table III layout: mean ± std over folds, each at the model's alarm threshold)</h2>{metrics_table(result)}
<h2>Detection margins (Table IV layout; first row: the chosen margin)</h2>
{html_table(margin_rows, ["margin", "normal misclassified", "attack misclassified", "FP rate", "FN rate"])}
<h2>Charts</h2>{figures}
</body></html>"""


class ExportPanel(Panel):
    """Prepare downloads for the current model (and the compared one).

    CSS classes: ``avp-export-model``, ``avp-current-model``, ``avp-export``
    (button), ``avp-all-scores``, ``avp-downloads`` (the links),
    ``avp-download`` (each link), ``avp-report`` (the report control),
    ``avp-error``.
    """

    page_name = "export"

    def __init__(self, state, **kwargs):
        super().__init__(state, **kwargs)
        self.chooser = ModelChooser(state, "avp-export-model")
        self.model = self.chooser.dropdown
        self.button = W.Button(
            description="Prepare downloads", icon="file-export", layout=W.Layout(width="auto")
        )
        self.button.add_class("avp-export")
        self.report_button = W.Button(
            description="HTML report", icon="file-alt", layout=W.Layout(width="auto")
        )
        self.report_button.add_class("avp-report")
        self.lesson_button = W.Button(
            description="Lesson page", icon="chalkboard", layout=W.Layout(width="auto")
        )
        self.lesson_button.add_class("avp-lesson")
        self.lesson_button.tooltip = "one HTML file with the threshold lesson; needs no server"
        self.all_scores = W.Checkbox(
            value=False, description="scores of every model in the result", indent=False
        )
        self.all_scores.add_class("avp-all-scores")
        self.links = W.VBox()
        self.links.add_class("avp-downloads")
        self.summary = W.HTML()
        self.button.on_click(self.guard(lambda _b: self.prepare()))
        self.report_button.on_click(self.guard(lambda _b: self.report()))
        self.lesson_button.on_click(self.guard(lambda _b: self.lesson()))
        state.observe(self.guard(lambda _c: self._clear()), names=["results", "current", "compare"])
        self.children = [
            STYLE,
            self.chooser,
            W.HBox(
                [self.button, self.report_button, self.lesson_button, self.all_scores],
                layout=W.Layout(flex_flow="row wrap"),
            ),
            self.error,
            self.links,
            self.summary,
            W.HTML(
                "<small>Every chart on this page also has its own menu (⋯, top right) to save "
                "it as SVG or PNG.</small>"
            ),
        ]

    def _clear(self) -> None:
        self.links.children = []
        self.summary.value = ""

    def _selected(self):
        current = self.state.current
        if not current or current[0] not in self.state.results:
            raise AVPDataError("no model to export yet: train one in panel 3")
        label, key = current
        return label, key, self.state.results[label]

    def _charts(self, view) -> dict[str, object]:
        T_ = self.state.threshold
        r = view.sweep.at(T_)
        prec = r.precision if r.precision == r.precision else -1.0
        name = model_name(view.key)
        grid = view.bands["threshold"]
        pooled = view.sweep.at_many(grid)
        return {
            "histogram": charts.score_histogram(
                view.hist, threshold=T_, margin=self.state.margin, log_y=True
            ),
            "rates": charts.rates_vs_threshold(
                grid,
                {k: pooled[k] for k in ("fpr", "fnr")},
                {k: (view.bands[k][0], view.bands[k][2]) for k in ("fpr", "fnr")},
                threshold=T_,
                line_label="All folds pooled",
            ),
            "roc": charts.operating_curves("roc", {name: view.roc}, [(r.fpr, r.tpr)], threshold=T_),
            "pr": charts.operating_curves("pr", {name: view.pr}, [(r.recall, prec)], threshold=T_),
        }

    def prepare(self) -> list[Download]:
        """Build the download links of the current model (and the compared one)."""
        label, key, result = self._selected()
        keys = [key]
        other = self.state.compare
        if other and other[0] == label and other[1] != key:
            keys.append(other[1])
        if self.all_scores.value:
            keys = [k for k in result.models if k in result.scores]
        view = threshold_view(result, key)
        lo, hi = self.state.margin
        T_ = self.state.threshold
        setting = f"{result.feature_set}-{result.scheme}" + (
            "" if result.include_armed else "-no-armed"
        )
        who = "-".join(keys) if len(keys) <= 3 else f"{len(keys)}-models"
        margins = pd.DataFrame(view.margin_rows(lo, hi))
        files = [
            (
                f"avpviz-metrics-{setting}-{len(result.models)}-models.csv",
                _csv(metrics_frame(result)),
                "text/csv",
            ),
            (
                f"avpviz-margins-{key}-{setting}-your-margin-{lo:g}-{hi:g}.csv",
                _csv(margins),
                "text/csv",
            ),
            (
                f"avpviz-scores-{who}-{setting}.csv.gz",
                scores_csv_gz(result, keys),
                "application/gzip",
            ),
        ]
        for name, chart in self._charts(view).items():
            stem = f"avpviz-{name}-{key}-{setting}-T{T_:.3f}"
            files.append((f"{stem}.svg", charts.to_svg(chart).encode(), "image/svg+xml"))
            files.append((f"{stem}.png", charts.to_png(chart), "image/png"))
        links = [Download(n, d, m) for n, d, m in files]
        self.links.children = links
        self.summary.value = (
            f"<small>{html.escape(model_name(key))}, {html.escape(pretty_label(label))}; "
            f"T = {T_:.3f}; {np.isfinite(view.scores).sum():,} scored samples. Scores: "
            f"{html.escape(', '.join(keys))}.</small>"
        )
        return links

    def report(self) -> Download:
        """The HTML report of the current state, as a download link."""
        label, key, result = self._selected()
        view = threshold_view(result, key)
        svgs = {name: charts.to_svg(c) for name, c in self._charts(view).items()}
        page = report_html(self.state, view, result, key, svgs).encode()
        link = Download(
            f"avpviz-report-{key}-{result.feature_set}-{result.scheme}.html", page, "text/html"
        )
        link.add_class("avp-report-link")
        self.links.children = [link, *[w for w in self.links.children if w is not link]]
        return link

    def lesson(self) -> Download:
        """The lesson page (:mod:`avpviz.ui.lesson`) of the current result, as a download link.

        Its models: the current one first, then the result's other scored models.
        """
        from avpviz.ui import lesson

        label, key, result = self._selected()
        keys = [key] + [k for k in result.models if k in result.scores and k != key]
        source = (
            f"Data: {self.state.dataset_label}. Out-of-fold scores of {', '.join(keys)}, "
            f"{pretty_label(label)}, seed {result.seed}."
        )
        T_ = round(self.state.threshold, 3)
        page = lesson.lesson_html(
            self.state.results, self.state.dataset, [(label, k) for k in keys], T_, source
        ).encode()
        link = Download(
            f"avpviz-lesson-{result.feature_set}-{result.scheme}.html", page, "text/html"
        )
        link.add_class("avp-lesson-link")
        self.links.children = [link, *[w for w in self.links.children if w is not link]]
        return link
