"""Train panel: choose classifiers, features and CV scheme; train; the Table III layout."""

from __future__ import annotations

import asyncio
import dataclasses
import html
import time

import ipywidgets as W
import numpy as np

from avpviz import catalog, cvresult, evaluate, features
from avpviz.cvresult import CVResult
from avpviz.errors import AVPDataError
from avpviz.server import training_worker
from avpviz.server.process import release_memory
from avpviz.ui.labels import model_name, pretty_label, result_label
from avpviz.ui.panel import Panel, error_line
from avpviz.ui.style import STYLE
from avpviz.ui.tables import metrics_table, result_scenarios_html
from avpviz.ui.vega import chart_widget


#: Menu text of each CV scheme of :data:`avpviz.evaluate.CV_SCHEMES` (others: the name).
def cv_options() -> list[tuple[str, str]]:
    """The CV menu: every scheme :mod:`avpviz.evaluate` offers."""
    return [(evaluate.CV_DESCRIPTIONS[k][0], k) for k in evaluate.CV_SCHEMES]


def merge_results(old, new):
    """``old`` with the models of ``new`` added or replaced (same data, folds and settings)."""
    if old is None or not np.array_equal(old.fold, new.fold) or old.y.shape != new.y.shape:
        return new
    return cvresult.merge_results(old, new)


class TrainPanel(Panel):
    """Train chosen models with cross-validation, with progress per model and fold.

    CSS classes: ``avp-models`` (model choice), ``avp-features``, ``avp-cv``,
    ``avp-train`` (button), ``avp-stop`` (button), ``avp-progress``, ``avp-metrics`` (table),
    ``avp-error``.

    Lazy (``lazy=True``): the metrics table and chart are drawn when the panel
    is first shown.

    Training runs in a worker process (:mod:`avpviz.server.training_worker`) unless
    ``isolated=False`` (or ``$AVPVIZ_TRAIN_IN_PROCESS=1``): the kernel keeps
    the results only, and a worker killed out of memory leaves the page as it
    was, with a one-line message.
    """

    page_name = "train"

    def __init__(self, state, isolated: bool | None = None, **kwargs):
        super().__init__(state, **kwargs)
        #: Train in a worker process (see :mod:`avpviz.server.training_worker`); False: in this kernel.
        self.isolated = training_worker.enabled() if isolated is None else bool(isolated)
        options = [(f"{spec.name} ({key})", key) for key, spec in catalog.MODELS.items()]
        self.models = W.SelectMultiple(
            options=options,
            value=("nb",),
            rows=min(len(options), 10),
            description="Models",
            layout=W.Layout(width="440px"),
        )
        self.models.add_class("avp-models")
        self.features = W.Dropdown(
            options=list(features.FEATURE_SETS), value="paper", description="Features"
        )
        self.features.add_class("avp-features")
        self.include_armed = W.Checkbox(
            value=True,
            description="include ArmDisarm (unticking it alone does not hide a standing car: "
            "see Drop columns)",
            indent=False,
            layout=W.Layout(width="auto"),
        )
        self.drop = W.Text(
            value="",
            placeholder="e.g. ArmDisarm, Throttle",
            description="Drop columns",
            layout=W.Layout(width="440px"),
            style={"description_width": "90px"},
        )
        self.drop.add_class("avp-drop-columns")
        self.drop_preset = W.Button(description="What gives a standing car away")
        self.drop_preset.tooltip = (
            "ArmDisarm, the speeds, the yaw angle and the throttle: 0 whenever the car stands, "
            "whatever the camera sees"
        )
        self.drop_preset.add_class("avp-drop-preset")
        self.importance_box = W.VBox()
        self.importance_box.add_class("avp-importance")
        self.cv = W.Dropdown(options=cv_options(), value="stratified", description="CV")
        self.cv.add_class("avp-cv")
        self.button = W.Button(description="Train", button_style="primary", icon="play")
        self.button.add_class("avp-train")
        self.recompute = W.Button(description="Recompute", icon="redo")
        self.recompute.tooltip = "train again even when precomputed results exist"
        self.recompute.add_class("avp-recompute")
        self.stop_button = W.Button(description="Stop", icon="stop", disabled=True)
        self.stop_button.tooltip = "stop the training; the models already finished are kept"
        self.stop_button.add_class("avp-stop")
        #: The training running in the background (a kernel), or None.
        self._run: training_worker.TrainingRun | None = None
        self._job: _Job | None = None
        self.models_error = error_line()
        self.run_summary = W.HTML()
        self.run_summary.add_class("avp-run-summary")
        self.last: CVResult | None = None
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

        self.drop_preset.on_click(self.guard(lambda _b: self._preset_drop()))
        self.button.on_click(self.guard(lambda _b: self.train()))
        self.recompute.on_click(self.guard(lambda _b: self.train(recompute=True)))
        self.stop_button.on_click(self.guard(lambda _b: self.stop()))
        self.models.observe(self.guard(lambda _c: self._check_models(), self.models_error), "value")
        state.observe(self.guard(lambda _c: self._requested()), names="requested")
        self.features.observe(self.guard(lambda _c: self._describe()), names="value")
        self.models.observe(self.guard(self._detector_features), names="value")
        self.cv.observe(self.guard(lambda _c: self._describe()), names="value")
        self.result_select.observe(self.guard(lambda _c: self.show()), names="value")
        state.observe(self.guard(lambda _c: self._on_results()), names="results")
        state.observe(self.guard(lambda _c: self._on_dataset()), names="dataset")

        self.children = [
            STYLE,
            W.HBox(
                [
                    W.VBox([self.models, self.models_error]),
                    W.VBox(
                        [
                            self.features,
                            self.include_armed,
                            self.cv,
                            W.HBox([self.button, self.recompute, self.stop_button]),
                        ]
                    ),
                ],
                layout=W.Layout(flex_flow="row wrap"),
            ),
            W.HBox([self.drop, self.drop_preset], layout=W.Layout(flex_flow="row wrap")),
            W.HTML(
                "<small>Drop columns: paper columns left out of the features (names as in the "
                "file header). In the AVP data the parked car is the only attack subset that "
                "stands still, so any column that is 0 when the car stands can tell it apart "
                "without the camera; the button drops them all.</small>"
            ),
            self.feature_help,
            W.HBox([self.progress, self.progress_text]),
            self.error,
            self.run_summary,
            self.result_select,
            *self._gate(),
            self.metrics,
            self.chart_box,
            self.importance_box,
        ]
        self._describe()
        self._on_results()
        self._finish()

    def _draw(self) -> None:
        self.show()

    def _describe(self) -> None:
        label, cv_help = evaluate.CV_DESCRIPTIONS[self.cv.value]
        self.feature_help.value = (
            f"<small>{html.escape(features.describe_feature_set(self.features.value))}<br>"
            f"{html.escape(label)}: {html.escape(cv_help)}.</small>"
        )

    def _detector_features(self, change) -> None:
        """Only normal-only detectors chosen: default to the features they are meant for."""
        keys = list(change["new"])
        if keys and all(catalog.MODELS[k].normal_only for k in keys):
            self.features.value = evaluate.DETECTOR_FEATURES

    def _progress(self, model: str, fold: int, n_folds: int) -> None:
        """Progress callback of cross_validate: ``fold`` folds of ``model`` are done."""
        name = model_name(model)
        self._folds_done[model] = min(int(fold), n_folds)
        self.progress.value = sum(self._folds_done.values())
        state = "done" if fold >= n_folds else f"fold {min(fold + 1, n_folds)} of {n_folds}"
        self.progress_text.value = f"{html.escape(name)}: {state}"

    def _check_models(self) -> None:
        if not self.models.value:
            raise models_error()

    def _requested(self) -> None:
        """A link asked for a model not trained here: preset the controls for it."""
        if self.state.requested is None:
            return
        key, fs, cv, *rest = self.state.requested
        self.models.value = (key,)
        self.features.value = fs
        self.drop.value = ", ".join(rest[0]) if rest else ""
        if len(rest) > 1:
            self.include_armed.value = rest[1]
        if cv in [v for _, v in self.cv.options]:
            self.cv.value = cv

    def train(self, recompute: bool = False) -> None:
        """Cross-validate the chosen models; ``recompute`` ignores shipped and cached results.

        In a kernel (an asyncio loop running in this thread) with a worker
        process, this returns at once: the worker's messages are read when its
        pipe is readable, on the kernel's own loop (the thread the widgets
        live in), so the page's other controls answer while it trains and
        the Stop button (class ``avp-stop``) can end it. Elsewhere (tests,
        scripts) it blocks until done.
        """
        self.reveal()  # a lazy panel trained before it was drawn shows its table all the same
        if self._run is not None:
            raise AVPDataError("a training is already running: wait for it, or press Stop")
        background = False
        try:
            background = self._train(recompute)
        finally:
            if not background:
                # After the panels have redrawn (their old views and charts freed too): the
                # kernel stays open for the whole lesson, holding what it does not hand back.
                release_memory()

    def _train(self, recompute: bool) -> bool:
        """Start (or run) a training; True when it goes on in the background."""
        keys = list(self.models.value)
        if not keys:
            raise models_error()
        self.state.dataset.check_trainable()
        drop = features.parse_drop_columns(self.drop.value)
        label = result_label(self.features.value, self.cv.value, self.include_armed.value, drop)
        self._folds_done: dict[str, int] = {}
        self.progress.max = evaluate.N_SPLITS * len(keys)
        self.progress.value = 0
        self.progress_text.value = ""  # not the last run's "done": this one has not started
        kwargs = dict(
            models=keys,
            feature_set=self.features.value,
            cv=self.cv.value,
            n_splits=evaluate.N_SPLITS,
            include_armed=self.include_armed.value,
            drop_columns=drop,
            cache=not recompute,
            use_shipped=not recompute,
        )
        job = _Job(keys, label, self.state.dataset, time.perf_counter())
        known = None if recompute else self._computed_before(label, keys)
        if known is not None:
            # What a worker would read from the shipped results or the cache: read here,
            # without starting an interpreter that imports the training libraries (~2 s of
            # the server's CPU for each press of Train on the lesson's set-ups).
            self.clear_error()
            self._apply(known, job)
            return False
        loop = _running_loop()
        if self.isolated and loop is not None:
            self._start_background(loop, job, kwargs)
            return True
        self.button.disabled = self.recompute.disabled = True
        try:
            if self.isolated:
                run = training_worker.TrainingRun(self.state.dataset, self._progress, **kwargs)
                try:
                    while not run.step(min(run.time_left(), 1.0)):
                        pass
                finally:
                    run.close()
                result = run.outcome()
            else:
                result = evaluate.cross_validate(
                    self.state.dataset, progress=self._progress, **kwargs
                )
        except Exception as exc:
            self._stopped(exc, job)
            raise
        finally:
            self.button.disabled = self.recompute.disabled = False
        self._apply(result, job)
        return False

    def _computed_before(self, label: str, keys: list[str]) -> CVResult | None:
        """The result of ``keys`` with the set-up ``label`` when the app holds every one
        as computed before (shipped or cached, with this panel's seed and folds), else None.

        The state's results belong to the data in use (:meth:`AppState.set_dataset`); a
        model trained in this session (not read from a store) goes to the training worker,
        as before (which finds it in the cache).
        """
        result = self.state.results.get(label)
        if (
            result is None
            or result.seed != 0
            or result.n_splits != evaluate.N_SPLITS
            or result.exact
            or not all(k in result.models and result.cached.get(k) for k in keys)
        ):
            return None
        return cvresult.select_models(result, keys)

    # -- training in the background (a kernel)

    def _start_background(self, loop, job: _Job, kwargs: dict) -> None:
        run = training_worker.TrainingRun(self.state.dataset, self._progress, **kwargs)
        self._run, self._job, self._loop = run, job, loop
        self.clear_error()  # the last run's message
        self.button.disabled = self.recompute.disabled = True
        self.stop_button.disabled = False
        self._fd = run.fileno()
        loop.add_reader(self._fd, self._pump)
        self._timer = loop.call_later(1.0, self._tick)

    def _pump(self) -> None:
        """The worker's pipe is readable: handle what it sent (on the kernel's loop)."""
        run = self._run
        if run is None:
            return
        self._loop.remove_reader(self._fd)  # before the run may close the pipe
        self._guarded(run.step)
        if run.finished:
            self._end()
        else:
            self._loop.add_reader(self._fd, self._pump)

    def _tick(self) -> None:
        """Once a second: the timeouts (a stalled worker is stopped and reported)."""
        run = self._run
        if run is None:
            return
        if self._guarded(run.check) is False:
            self._timer = self._loop.call_later(1.0, self._tick)
            return
        self._loop.remove_reader(self._fd)
        self._end()

    def stop(self) -> None:
        """The Stop button: end the training now; the models finished are kept."""
        run = self._run
        if run is None:
            return
        self._loop.remove_reader(self._fd)
        run.stop("Training stopped (Stop pressed)")
        self._end()

    def _guarded(self, fn):
        """``fn()``; an error of this panel's own code stops the run instead of escaping."""
        try:
            return fn()
        except Exception as exc:
            assert self._run is not None and self._job is not None
            self._run.stop("Training stopped")
            self._job.error = exc
            return True

    def _end(self) -> None:
        """The background run is over: show its result, or what it finished and why it stopped."""
        run, job = self._run, self._job
        assert run is not None and job is not None  # called while a run is under way
        self._run = None
        self._timer.cancel()
        self.button.disabled = self.recompute.disabled = False
        self.stop_button.disabled = True
        try:
            try:
                if job.error is not None:
                    raise job.error
                result = run.outcome()
            except Exception as exc:
                self._stopped(exc, job)
                raise
            self._apply(result, job)
        except Exception as exc:
            self.report_error(exc)
            # The run's own message: stays until the next training (not cleared by a
            # guarded callback that succeeds, such as the Stop button's own click).
            self.error._avp_owner = "training"
        else:
            self.clear_error()
        finally:
            release_memory()

    # -- the end of a training, either way

    def _stopped(self, exc: BaseException, job: _Job) -> None:
        """A training that failed or was stopped: keep and show the models it finished."""
        # The error line says why; the bar stays where the training stopped.
        self.progress_text.value = f"{self.progress_text.value} (stopped)".strip()
        partial = getattr(exc, "partial", None)
        missing = list(getattr(exc, "missing", job.keys))
        if partial is not None and job.dataset is self.state.dataset:
            self._apply(partial, job, missing=missing)
        if isinstance(exc, AVPDataError) and missing != job.keys:
            kept = ", ".join(model_name(k) for k in job.keys if k not in missing)
            lost = ", ".join(model_name(k) for k in missing)
            exc.args = (f"{exc.args[0] if exc.args else exc}. Kept: {kept}; not trained: {lost}",)

    def _apply(self, result: CVResult, job: _Job, missing: list[str] | None = None) -> None:
        """Show ``result`` and add it to the state (``missing``: models that did not finish)."""
        if job.dataset is not self.state.dataset:
            raise AVPDataError(
                "the data changed while training: the result was not kept; press Train again"
            )
        keys = [k for k in job.keys if k in result.models]
        seconds = time.perf_counter() - job.start
        if not missing:
            self.progress.value = self.progress.max
            # The time is said once, in the summary; the bar says what happened.
            pre = all(result.cached.get(k) for k in keys)
            self.progress_text.value = "looked up" if pre else "done"
        self.last = result
        summary = run_summary_html(result, keys, job.label, seconds)
        if missing:
            summary += f" Models not trained (stopped): {html.escape(', '.join(model_name(k) for k in missing))}."
        self.run_summary.value = summary
        self.state.requested = None
        self.state.add_result(job.label, merge_results(self.state.results.get(job.label), result))
        if RUN not in [v for _, v in self.result_select.options]:
            # the results compared equal (a set-up the app held already): no change was
            # announced, and the menu has no "this run" yet
            self._on_results()
        self.state.current = (job.label, keys[0])
        self.result_select.value = RUN
        self.show()

    def _on_dataset(self) -> None:
        """New data: nothing of the last run is current any more (its data are gone)."""
        self.last = None
        self.run_summary.value = ""
        self.progress.value = 0
        self.progress_text.value = ""
        self.clear_error()
        self._on_results()

    def _on_results(self) -> None:
        labels = list(self.state.results)
        current = self.result_select.value
        options = [(f"this run ({pretty_label(self._last_label())})", RUN)] if self.last else []
        options += [(f"all models so far · {pretty_label(k)}", k) for k in labels]
        self.result_select.options = options
        values = [v for _, v in options]
        if values:
            self.result_select.value = current if current in values else values[0]
        self.show()

    def _last_label(self) -> str:
        last = self.last
        assert last is not None  # called only once a run is shown
        return result_label(last.feature_set, last.scheme, last.include_armed, last.drop_columns)

    def show(self) -> None:
        if not self._drawn:
            return  # a lazy panel not shown yet
        label = self.result_select.value
        result = self.last if label == RUN else self.state.results.get(label)
        if result is None:
            self.metrics.value = "<i>Nothing trained yet: choose models and press Train.</i>"
            self.chart_box.children = []
            return
        # What the scheme did on these data, computed from the result's folds.
        cov = evaluate.fold_coverage(result.y, result.subset, result.fold)["text"]
        self.metrics.value = (
            metrics_table(result)
            + f"<br><small>{html.escape(cov)}</small>"
            + result_scenarios_html(result)
        )
        from avpviz import charts

        named = {model_name(k): result.summary[k] for k in result.models if k in result.summary}
        self.chart_box.children = [chart_widget(charts.metric_bars(named, metric="f1"))]
        imp = {k.upper(): evaluate.mean_importance(result, k) for k in result.models}
        if any(imp.values()):
            self.importance_box.children = [
                W.HTML(
                    "<b>What each model looks at</b> <small>(permutation importance on the "
                    "held-out folds: how much ROC AUC drops when one column is shuffled)</small>"
                ),
                chart_widget(charts.importance_bars(imp)),
            ]
        else:
            self.importance_box.children = [
                W.HTML("<small>No permutation importance in these results (precomputed "
                       "without it): press Recompute.</small>")
            ]  # fmt: skip

    def _preset_drop(self) -> None:
        """Fill Drop columns with what gives a standing car away (file header names)."""
        from avpviz.schema import COLUMNS

        header = {c.name: str(c.real_header).split(" (")[0] for c in COLUMNS}
        self.drop.value = ", ".join(header[c] for c in features.STANDING_CAR_COLUMNS)


RUN = "__this_run__"


def run_summary_html(result, keys: list[str], label: str, seconds: float) -> str:
    """What one press of Train did: what was trained now and how long it took, what was looked up.

    ``seconds`` [s] is the wall time of the press. A model looked up (shipped results
    or the cache) was not trained: its fit time is the one recorded when it was computed.
    """
    pre = [k for k in keys if result.cached.get(k)]
    fresh = [k for k in keys if k not in pre]

    def names(ks):
        return html.escape(", ".join(model_name(k) for k in ks))

    def fitted(ks):
        return sum(result.fit_seconds.get(k, 0.0) + result.predict_seconds.get(k, 0.0) for k in ks)

    parts = []
    if fresh:
        parts.append(f"trained now: {names(fresh)} in {seconds:.1f} s")
    if pre:
        parts.append(
            f"looked up{'' if fresh else f' in {seconds:.1f} s'}: {names(pre)}, computed "
            f"before with these settings (shipped results or the cache; training took "
            f"{fitted(pre):.1f} s then). Press <i>Recompute</i> to train {'them' if len(pre) > 1 else 'it'} again"
        )
    return (
        f"<b>This run</b> ({html.escape(pretty_label(label))}): " + "; ".join(parts) + ". "
        f"Threshold, Replay and Export now show {html.escape(model_name(keys[0]))}."
    )


@dataclasses.dataclass
class _Job:
    """One press of Train: what was asked, on which data, since when."""

    keys: list[str]
    label: str
    dataset: object
    start: float  # time.perf_counter() [s]
    error: BaseException | None = None  # an error of the panel's own code while running


def _running_loop():
    """The asyncio loop running in this thread (a kernel's), or None (tests, scripts)."""
    try:
        return asyncio.get_running_loop()
    except RuntimeError:
        return None


def models_error():
    return AVPDataError("choose at least one model (Ctrl-click or Shift-click for several)")
