"""Replay panel: one run's score over time, the alarms, the laser, detection delays."""

from __future__ import annotations

import asyncio
import html

import ipywidgets as W
import numpy as np

from avpviz import threshold as th
from avpviz._imports import lazy_module
from avpviz.errors import AVPDataError
from avpviz.ui.chooser import ModelChooser
from avpviz.ui.panel import Panel, error_line
from avpviz.ui.style import STYLE
from avpviz.ui.tables import html_table
from avpviz.ui.vega import chart_widget

# Altair is imported when the first chart is drawn (a lazy panel: when it is shown).
charts = lazy_module("avpviz.charts")

#: Pause [s] after the last threshold change before the replay chart follows it.
DEBOUNCE_S = 0.3


def _laser(result, mask):
    """The laser truth of the selected rows, or None where it is unknown (-1: real files)."""
    if result.laser is None:
        return None
    laser = result.laser[mask]
    return None if np.any(laser < 0) else laser


def run_options(result) -> list[tuple[str, int]]:
    """Dropdown options: runs that were scored, with subset and length."""
    options = []
    for run in np.unique(result.run):
        mask = result.run == run
        subset = str(result.subset[mask][0])
        t = result.t[mask]
        options.append((f"run {int(run)} · {subset} · {t[-1] - t[0]:.1f} s", int(run)))
    return options


class ReplayPanel(Panel):
    """Play a run back with its attack score, the threshold and the alarms.

    CSS classes: ``avp-replay-model``, ``avp-run``, ``avp-play``,
    ``avp-kofn``, ``avp-events``, ``avp-error``.

    Lazy (``lazy=True``): the run's chart and event table are drawn when the
    panel is first shown.
    """

    page_name = "replay"

    def __init__(self, state, **kwargs):
        super().__init__(state, **kwargs)
        self.chooser = ModelChooser(state, "avp-replay-model")
        self.model = self.chooser.dropdown
        self.kofn_error = error_line()
        self.run = W.Dropdown(description="Run", layout=W.Layout(width="560px"))
        self.run.add_class("avp-run")
        self.play = W.Play(value=0, min=0, max=100, step=1, interval=100, description="Play")
        self.play.add_class("avp-play")
        self.cursor = W.IntSlider(value=0, min=0, max=100, description="Step", readout=False)
        W.jslink((self.play, "value"), (self.cursor, "value"))
        self.k = W.BoundedIntText(
            value=state.kofn[0], min=1, max=100, description="k", layout=W.Layout(width="130px")
        )
        self.n = W.BoundedIntText(
            value=state.kofn[1], min=1, max=100, description="of n", layout=W.Layout(width="130px")
        )
        kofn = W.HBox(
            [self.k, self.n, W.HTML("<small>alarm when k of the last n samples exceed T</small>")]
        )
        kofn.add_class("avp-kofn")
        self.redraw = W.Button(description="Redraw at current T", icon="refresh")
        self.redraw.add_class("avp-redraw")
        self.events = W.HTML()
        self.events.add_class("avp-events")
        self.chart_box = W.VBox()
        self._chart = None
        self._shown = None
        self._t = np.zeros(1)

        self.model.observe(self.guard(lambda _c: self._on_model()), names="value")
        self.run.observe(self.guard(lambda _c: self._quiet or self.show_run()), names="value")
        self.cursor.observe(self.guard(self._on_cursor), names="value")
        self.redraw.on_click(self.guard(lambda _b: self.show_run(), self.kofn_error))
        for w in (self.k, self.n):
            w.observe(self.guard(lambda _c: self._on_kofn(), self.kofn_error), names="value")
        state.observe(self.guard(self._kofn_from_state), names="kofn")
        state.observe(self.guard(self._on_threshold), names="threshold")
        # a link set T: rebuild (a chart takes its params from its spec when drawn)
        state.observe(self.guard(lambda _c: self.show_run()), names="url_applied")
        state.observe(self.guard(lambda _c: self._rebuild_if_retrained()), names="results")

        self.children = [
            STYLE,
            self.chooser,
            self.run,
            W.HBox([self.play, self.cursor]),
            kofn,
            self.kofn_error,
            self.error,
            *self._gate(),
            self.chart_box,
            self.events,
        ]
        self._on_model()
        self._finish()

    def _draw(self) -> None:
        self.show_run()

    def _on_kofn(self) -> None:
        if self._quiet:
            return
        self.show_run()  # says so when k > n
        if self.k.value <= self.n.value:
            self.state.kofn = (int(self.k.value), int(self.n.value))

    def _kofn_from_state(self, change) -> None:
        k, n = change["new"]
        if (self.k.value, self.n.value) != (k, n):
            with self._quietly():
                self.n.value = max(n, self.n.value)
                self.k.value = k
                self.n.value = n
            self.show_run()

    def _scores_now(self):
        choice = self.state.current
        if not choice or choice[0] not in self.state.results:
            return None
        return self.state.results[choice[0]].scores.get(choice[1])

    def _rebuild_if_retrained(self) -> None:
        """Same model chosen, new scores (Recompute): redraw the run."""
        if self._scores_now() is not self._shown:
            self._on_model()

    def _on_model(self) -> None:
        self._shown = self._scores_now()
        if not self.model.value or self.model.value[0] not in self.state.results:
            with self._quietly():
                self.run.options = []
            self.chart_box.children = []
            self._chart = None
            self.events.value = "Train a model first (panel 3)."
            return
        label, _key = self.model.value
        result = self.state.results[label]
        options = run_options(result)
        current = self.run.value
        runs = [v for _, v in options]
        # Default: the first run with a laser episode, where there is something to see.
        if result.laser is not None:
            laser_runs = [r for r in runs if np.any(result.laser[result.run == r] == 1)]
        else:
            laser_runs = [r for r in runs if np.any(result.y[result.run == r] == 1)]
        default = laser_runs[0] if laser_runs else runs[0]
        with self._quietly():  # one chart below, not one per widget change
            self.run.options = options
            self.run.value = current if current in runs else default
        self.show_run()

    def show_run(self) -> None:
        if not self._drawn:
            return  # a lazy panel not shown yet
        if not self.model.value or self.run.value is None:
            return
        label, key = self.model.value
        result = self.state.results[label]
        mask = (result.run == self.run.value) & np.isfinite(result.scores[key])
        t = result.t[mask]
        score = result.scores[key][mask]
        laser = _laser(result, mask)
        T = self.state.threshold
        k, n = int(self.k.value), int(self.n.value)
        if k > n:
            raise AVPDataError(
                f"k must not exceed n: an alarm needs k of the last n samples (k = {k}, n = {n})"
            )
        intervals = None
        if laser is not None:
            intervals = [(t[a], t[b]) for a, b in th.episodes(laser, t)]
        # Plain alarms (1 of 1) are drawn in Vega from the threshold param, so they follow
        # the slider; a k-of-n filter is computed here and redrawn on demand.
        alarms = None if (k, n) == (1, 1) else th.k_of_n(score > T, k, n)
        self._t = t
        self.play.max = self.cursor.max = max(len(t) - 1, 1)
        step = max(1, len(t) // 200)  # about 200 frames per run
        self.play.step = self.cursor.step = step
        self._chart = chart_widget(
            charts.replay_chart(
                t, score, alarms, laser_intervals=intervals, threshold=T, cursor=float(t[0])
            )
        )
        self.chart_box.children = [self._chart]
        self.show_events(result, key)

    def show_events(self, result, key) -> None:
        mask = np.isfinite(result.scores[key])
        sel = mask & (result.run == self.run.value)
        laser = _laser(result, sel)
        ev = th.event_metrics(
            result.t[sel],
            result.y[sel],
            result.scores[key][sel],
            self.state.threshold,
            laser=laser,
            run=result.run[sel],
            k=int(self.k.value),
            n=int(self.n.value),
        )
        if ev["episodes"] is None:
            self.events.value = (
                "<small>No per-row laser ground truth in this data (the real files label "
                "whole files), so no detection delays.</small>"
            )
            return
        rows = [
            [
                i + 1,
                f"{e['t_on']:.2f}",
                f"{e['t_off']:.2f}",
                "yes" if e["detected"] else "missed",
                f"{e['delay_s']:.3f}" if e["detected"] else "-",
            ]
            for i, e in enumerate(ev["per_episode"])
        ]
        if ev["normal_duration_min"] > 0:
            seconds = 60 * ev["normal_duration_min"]
            false_alarms = (
                f"False alarms in this run: {ev['false_alarm_onsets']} alarm onsets in "
                f"{seconds:.1f} s of normal driving ({ev['false_alarms_per_min']:.2f} per minute"
                + ("; from under a minute of driving, so a rough figure" if seconds < 60 else "")
                + "). "
            )
        else:
            false_alarms = "No normal driving in this run (attack file), so no false-alarm rate. "
        false_alarms += self._pooled_false_alarms(result, key)
        header = ["episode", "laser on [s]", "laser off [s]", "detected", "delay [s]"]
        table = html_table(rows, header) if rows else "No laser episode in this run. "
        self.events.value = (
            table
            + html.escape(false_alarms)
            + "<br><small>An alarm onset is the alarm switching on after being off; a run "
            "of flagged samples counts once. Per minute of normal driving: rows labelled "
            "normal (and laser off, where the laser truth is known).</small>"
        )

    def _pooled_false_alarms(self, result, key) -> str:
        """False alarms per minute over all normal runs together (one pooled figure)."""
        mask = np.isfinite(result.scores[key]) & (result.y == 0)
        if not mask.any():
            return ""
        ev = th.event_metrics(
            result.t[mask],
            result.y[mask],
            result.scores[key][mask],
            self.state.threshold,
            run=result.run[mask],
            k=int(self.k.value),
            n=int(self.n.value),
        )
        minutes = ev["normal_duration_min"]
        if minutes <= 0:
            return ""
        n_runs = len(np.unique(result.run[mask]))
        return (
            f"All {n_runs} normal runs pooled: {ev['false_alarm_onsets']} alarm onsets in "
            f"{minutes:.1f} min ({ev['false_alarms_per_min']:.2f} per minute)."
        )

    def _on_cursor(self, change) -> None:
        if self._chart is not None and len(self._t):
            i = min(int(change["new"]), len(self._t) - 1)
            self._chart.params.cursor = float(self._t[i])

    def _on_threshold(self, change) -> None:
        # Off the slider's hot path: the replay chart follows T once dragging pauses
        # (its alarm ticks are recomputed in Vega over up to 2,000 points).
        self._pending_threshold = change["new"]
        handle = getattr(self, "_debounce", None)
        if handle is not None:
            handle.cancel()
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:  # no event loop (plain Python, tests): update now
            self._apply_threshold()
            return
        self._debounce = loop.call_later(DEBOUNCE_S, self._apply_threshold)

    def _apply_threshold(self) -> None:
        self._debounce = None  # type: ignore[assignment]  # no timer pending
        if self._chart is not None:
            self.guard(self._follow_threshold)()

    def _follow_threshold(self) -> None:
        self._chart.params.threshold = self._pending_threshold
        if self.model.value and self.model.value[0] in self.state.results:
            label, key = self.model.value
            self.show_events(self.state.results[label], key)
