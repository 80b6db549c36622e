"""Train panel: choose classifiers, features and CV scheme; train; the Table III layout."""

from __future__ import annotations

import html
import time

import ipywidgets as W

from avpviz import evaluate, features, models
from avpviz.ui.common import STYLE, Panel, chart_widget, html_table

METRICS = ("precision", "recall", "f1", "accuracy", "roc_auc", "pr_auc")
METRIC_NAMES = {
    "precision": "Precision",
    "recall": "Recall",
    "f1": "F1 score",
    "accuracy": "Accuracy",
    "roc_auc": "ROC AUC",
    "pr_auc": "PR AUC",
}


def result_label(feature_set: str, cv: str, include_armed: bool = True) -> str:
    """The key a training result is filed under (as the shipped results are)."""
    return f"{feature_set}/{cv}" + ("" if include_armed else "/no-armed")


def pretty_label(label: str) -> str:
    """``paper/blocked`` -> ``paper features, blocked CV`` for menus."""
    parts = label.split("/")
    if len(parts) < 2:
        return label
    text = f"{parts[0]} features, {parts[1]} CV"
    return text + (", no ArmDisarm" if "no-armed" in parts[2:] else "")


def metrics_table(result) -> str:
    """HTML of the paper's Table III layout: metrics x models, mean ± std, best per row bold."""
    keys = [m for m in result.models if m in result.summary]
    header = ["Metric"] + [models.MODELS[k].name if k in models.MODELS else k for k in keys]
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
        f"{result.fit_seconds.get(k, 0) + result.predict_seconds.get(k, 0):.1f}" for k in keys
    ]
    rows.append(times)
    notes = [
        f"<li><b>{html.escape(models.MODELS[k].name)}</b>: {html.escape(result.notes[k])}</li>"
        for k in keys
        if result.notes.get(k)
    ]
    return html_table(rows, header, bold=bold) + (
        f"<ul class='avp-notes'>{''.join(notes)}</ul>" if notes else ""
    )


class TrainPanel(Panel):
    """Train chosen models with cross-validation, with progress per model and fold.

    CSS classes: ``avp-models`` (model choice), ``avp-features``, ``avp-cv``,
    ``avp-train`` (button), ``avp-progress``, ``avp-metrics`` (table),
    ``avp-error``.
    """

    title = "3 · Train"

    def __init__(self, state, **kwargs):
        super().__init__(state, **kwargs)
        options = [(f"{spec.name} ({key})", key) for key, spec in models.MODELS.items()]
        self.models = W.SelectMultiple(
            options=options,
            value=("nb",),
            rows=min(len(options), 10),
            description="Models",
            layout=W.Layout(width="360px"),
        )
        self.models.add_class("avp-models")
        self.features = W.Dropdown(
            options=list(features.FEATURE_SETS), value="paper", description="Features"
        )
        self.features.add_class("avp-features")
        self.include_armed = W.Checkbox(
            value=True, description="include ArmDisarm (can give the subset away)", indent=False
        )
        self.cv = W.Dropdown(
            options=[(evaluate.CV_DESCRIPTIONS[s][0], s) for s in evaluate.CV_SCHEMES],
            value="stratified",
            description="CV",
        )
        self.cv.add_class("avp-cv")
        self.button = W.Button(description="Train", button_style="primary", icon="play")
        self.button.add_class("avp-train")
        self.progress = W.IntProgress(
            value=0, min=0, max=1, description="", layout=W.Layout(width="360px")
        )
        self.progress.add_class("avp-progress")
        self.progress_text = W.HTML()
        self.progress_text.add_class("avp-progress-text")
        self.feature_help = W.HTML()
        self.result_select = W.Dropdown(description="Result", layout=W.Layout(width="480px"))
        self.metrics = W.HTML()
        self.metrics.add_class("avp-metrics")
        self.chart_box = W.VBox()

        self.button.on_click(self.guard(lambda _b: self.train()))
        self.features.observe(self.guard(lambda _c: self._describe()), names="value")
        self.models.observe(self.guard(self._detector_features), names="value")
        self.cv.observe(self.guard(lambda _c: self._describe()), names="value")
        self.result_select.observe(self.guard(lambda _c: self.show()), names="value")
        state.observe(self.guard(lambda _c: self._on_results()), names="results")

        self.children = [
            STYLE,
            W.HBox(
                [self.models, W.VBox([self.features, self.include_armed, self.cv, self.button])]
            ),
            self.feature_help,
            W.HBox([self.progress, self.progress_text]),
            self.error,
            self.result_select,
            self.metrics,
            self.chart_box,
        ]
        self._describe()
        self._on_results()

    def _describe(self) -> None:
        label, cv_help = evaluate.CV_DESCRIPTIONS[self.cv.value]
        self.feature_help.value = (
            f"<small>{html.escape(features.describe_feature_set(self.features.value))}<br>"
            f"{html.escape(label)}: {html.escape(cv_help)}.</small>"
        )

    def _detector_features(self, change) -> None:
        """Only normal-only detectors chosen: default to the features they are meant for."""
        keys = list(change["new"])
        if keys and all(models.MODELS[k].normal_only for k in keys):
            self.features.value = evaluate.DETECTOR_FEATURES

    def _progress(self, model: str, fold: int, n_folds: int) -> None:
        """Progress callback of cross_validate: ``fold`` folds of ``model`` are done."""
        name = models.MODELS[model].name if model in models.MODELS else model
        self._folds_done[model] = min(int(fold), n_folds)
        self.progress.value = sum(self._folds_done.values())
        state = "done" if fold >= n_folds else f"fold {min(fold + 1, n_folds)} of {n_folds}"
        self.progress_text.value = f"{html.escape(name)}: {state}"

    def train(self) -> None:
        self.clear_error()
        keys = list(self.models.value)
        if not keys:
            self.show_error("choose at least one model")
            return
        self.state.dataset.check_trainable()
        label = result_label(self.features.value, self.cv.value, self.include_armed.value)
        old = self.state.results.get(label)
        if old is not None:  # models trained before come back from the cache at once
            keys = list(dict.fromkeys([*old.models, *keys]))
        self._folds_done: dict[str, int] = {}
        self.progress.max = 5 * len(keys)
        self.progress.value = 0
        self.button.disabled = True
        start = time.perf_counter()
        try:
            result = evaluate.cross_validate(
                self.state.dataset,
                models=keys,
                feature_set=self.features.value,
                cv=self.cv.value,
                include_armed=self.include_armed.value,
                progress=self._progress,
            )
        finally:
            self.button.disabled = False
        self.progress.value = self.progress.max
        self.progress_text.value = f"done in {time.perf_counter() - start:.1f} s"
        self.state.add_result(label, result)
        self.result_select.value = label

    def _on_results(self) -> None:
        labels = list(self.state.results)
        current = self.result_select.value
        self.result_select.options = [(pretty_label(k), k) for k in labels]
        if labels:
            self.result_select.value = current if current in labels else labels[0]
        self.show()

    def show(self) -> None:
        label = self.result_select.value
        if not label or label not in self.state.results:
            self.metrics.value = "<i>Nothing trained yet: choose models and press Train.</i>"
            self.chart_box.children = []
            return
        result = self.state.results[label]
        # What the scheme did on these data, computed from the result's folds.
        cov = evaluate.fold_coverage(result.y, result.subset, result.fold)["text"]
        self.metrics.value = metrics_table(result) + f"<small>{html.escape(cov)}</small>"
        from avpviz import charts

        self.chart_box.children = [chart_widget(charts.metric_bars(result.summary, metric="f1"))]
