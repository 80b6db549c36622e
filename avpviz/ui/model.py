"""Behaviour-model panel: parameters, convention, matrices, one-step estimates, free runs."""

from __future__ import annotations

import dataclasses
import html

import ipywidgets as W
import numpy as np
import pandas as pd

from avpviz import vehicle
from avpviz._imports import lazy_module
from avpviz.dataset import behaviour_note
from avpviz.errors import AVPDataError
from avpviz.ui.panel import Panel
from avpviz.ui.sensed import SensedSection
from avpviz.ui.style import STYLE, details_html
from avpviz.ui.tables import html_table
from avpviz.ui.vega import chart_widget

# Altair is imported when the first chart is drawn (a lazy panel: when it is shown).
charts = lazy_module("avpviz.charts")

#: One-step estimation methods offered, label -> vehicle.one_step_ahead method.
METHODS = {
    "exact zero-order hold": "zoh",
    "forward Euler": "euler",
    "paper's literal eq. 16 (derivative taken as next state)": "paper",
}


def estimate_range(frame: pd.DataFrame, params, method: str, convention: str, lo: int, hi: int):
    """Measured, one-step estimated (and true) v_y and r for samples lo..hi of a subset."""
    lo, hi = max(0, lo), min(len(frame), hi)
    start = max(0, lo - 1)  # one sample before, so the first shown sample has a prediction
    part = frame.iloc[start:hi]
    vy_hat, r_hat = vehicle.one_step_ahead(
        part["t"].to_numpy(),
        part["v_x"].to_numpy(),
        part["v_y"].to_numpy(),
        part["r"].to_numpy(),
        part["delta"].to_numpy(),
        params,
        convention=convention,
        method=method,
        run=part["run"].to_numpy(),
    )
    out = pd.DataFrame(
        {
            "index": np.arange(start, hi),
            "t": part["t"].to_numpy(),
            "v_y": part["v_y"].to_numpy(),
            "v_y_hat": vy_hat,
            "r": part["r"].to_numpy(),
            "r_hat": r_hat,
        }
    )
    for col in ("v_y_true", "r_true"):
        if col in part:
            out[col] = part[col].to_numpy()
    return out.iloc[lo - start :].reset_index(drop=True)


def moving_range(frame: pd.DataFrame, width: int = 200, v_min: float = 0.3) -> tuple[int, int]:
    """The first ``width`` samples on which the car drives (v_x > ``v_min`` [m/s] throughout).

    The panel opens there, so its first view shows the model on a moving car,
    not a parked one (where every lateral state is 0); ``(0, width)`` when the
    car never drives that long.
    """
    v = frame["v_x"].to_numpy(float) if "v_x" in frame else np.zeros(len(frame))
    n = len(v)
    width = max(1, min(width, n - 1))
    if n <= width:
        return 0, max(n - 1, 0)
    moving = np.nan_to_num(v, nan=0.0) > v_min
    # samples i..i+width-1 all moving <=> the count over that window equals width
    counts = np.convolve(moving.astype(np.int32), np.ones(width, np.int32), "valid")
    hits = np.flatnonzero(counts == width)
    lo = int(hits[0]) if hits.size else 0
    return lo, lo + width


#: The instance range of the paper's Fig. 4 [samples].
PAPER_RANGE = (5000, 5200)


def paper_range_note(frame: pd.DataFrame, name: str, opened: tuple[int, int]) -> str:
    """Plain text: does the car drive in the paper's range of this subset, and where the panel opened.

    Computed from the logged ``v_x`` [m/s] of ``frame`` over :data:`PAPER_RANGE`.
    """
    lo, hi = PAPER_RANGE
    where = f"The panel opened on samples {opened[0]}-{opened[1]}, where the car drives."
    if len(frame) <= hi:
        return f"The paper plots samples {lo}-{hi}; {name} has only {len(frame):,}. {where}"
    v = np.abs(frame["v_x"].to_numpy(float)[lo : hi + 1])
    mean = float(np.nanmean(v)) if np.isfinite(v).any() else 0.0
    if mean < 0.1:
        return (
            f"The paper plots samples {lo}-{hi}. In {name} the car stands still there "
            f"(mean speed {mean:.2g} m/s), so every lateral state is 0. {where}"
        )
    return f"The paper plots samples {lo}-{hi}; in {name} the car drives there (mean speed {mean:.2f} m/s)."


#: Length of the free run [samples]: at least this many from the range's start (about
#: 10 s at 600 Hz), so a growing mode has time to show; the range itself when longer.
FREE_RUN_SAMPLES = 6000


def free_run_range(frame: pd.DataFrame, params, lo: int, hi: int, delay: float = 0.0):
    """Measured v_y and r beside both conventions' free runs, from the first measured state.

    The window starts at ``lo`` and spans at least :data:`FREE_RUN_SAMPLES`
    samples, but stops at the end of the run ``lo`` is in; the free run starts
    from the measured ``[v_y, r]`` at ``lo``.
    """
    lo = min(max(0, int(lo)), max(len(frame) - 1, 0))
    hi = min(len(frame), max(int(hi), lo + FREE_RUN_SAMPLES))
    part = frame.iloc[lo:hi]
    # One run only: the free run starts from the first measured state of the run it
    # is in, and the chart does not draw across the gap to the next run.
    same = part["run"].to_numpy() == part["run"].to_numpy()[0] if len(part) else []
    part = part[np.cumprod(same).astype(bool)] if len(part) else part
    t, run = part["t"].to_numpy(), part["run"].to_numpy()
    x0 = part[["v_y", "r"]].to_numpy(dtype=float)
    out = {
        "t": t,
        "v_x": part["v_x"].to_numpy(),
        "v_y": part["v_y"].to_numpy(),
        "r": part["r"].to_numpy(),
    }
    for conv in vehicle.CONVENTIONS:
        vy, r = vehicle.free_run(
            t,
            part["v_x"].to_numpy(),
            part["delta"].to_numpy(),
            params,
            convention=conv,
            run=run,
            delay=delay,
            x0_per_run=x0,
        )
        out[f"v_y_{conv}"], out[f"r_{conv}"] = vy, r
    return pd.DataFrame(out), run


def _rmse(a, b) -> float:
    e = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")


def _signal_frame(est: pd.DataFrame, signal: str) -> pd.DataFrame:
    frame = pd.DataFrame(
        {"index": est["index"], "measured": est[signal], "estimated": est[f"{signal}_hat"]}
    )
    if f"{signal}_true" in est:
        frame["true"] = est[f"{signal}_true"]
    return frame


class ModelPanel(Panel):
    """The paper's behaviour model, checked against the data.

    CSS classes: ``avp-convention`` (paper/textbook), ``avp-params``,
    ``avp-matrices``, ``avp-range``, ``avp-error``, and the sensed-log section
    ``avp-sensed`` (:class:`avpviz.ui.sensed.SensedSection`).

    Lazy (``lazy=True``): the estimates, free runs and their charts are drawn
    when the panel is first shown.
    """

    page_name = "model"

    def __init__(self, state, **kwargs):
        super().__init__(state, **kwargs)
        self.convention = W.ToggleButtons(
            options=[("paper (eq. 15, + in D)", "paper"), ("textbook (Rajamani)", "textbook")],
            value="paper",
            description="Matrices",
            style={"button_width": "auto"},
        )
        self.convention.add_class("avp-convention")
        self.fields = {}
        for f in dataclasses.fields(vehicle.VehicleParams):
            box = W.FloatText(
                value=getattr(state.params, f.name),
                description=f"{f.name} [{vehicle.PARAM_UNITS[f.name]}]",
                layout=W.Layout(width="250px"),
                style={"description_width": "130px"},
            )
            box.observe(self.guard(self._on_param), names="value")
            self.fields[f.name] = box
        self.preset = W.Dropdown(
            options=[
                ("paper Table II (Cf = Cr = 1)", "paper"),
                ("physical (Cf = Cr = 65 N/rad)", "physical"),
            ],
            description="Preset",
        )
        self.preset.add_class("avp-preset")
        self.preset.observe(self.guard(self._on_preset), names="value")
        params_box = W.GridBox(
            list(self.fields.values()),
            layout=W.Layout(grid_template_columns="repeat(4, 260px)"),
        )
        params_box.add_class("avp-params")
        self.matrices = W.HTML()
        self.matrices.add_class("avp-matrices")
        self.subset = W.Dropdown(description="Subset")
        self.method = W.Dropdown(
            options=list(METHODS),
            description="Estimate",
            style={"description_width": "70px"},
            layout=W.Layout(width="420px"),
        )
        self.method.add_class("avp-method")
        self.range = W.IntRangeSlider(
            value=(5000, 5200),
            min=0,
            max=10000,
            step=10,
            description="Instances",
            continuous_update=False,
            layout=W.Layout(width="600px"),
        )
        self.range.add_class("avp-range")
        self.paper_range = W.HTML()
        self.paper_range.add_class("avp-paper-range")
        self._range_of = None  # the subset the range was last placed on
        self.delay = W.BoundedFloatText(
            value=0.0,
            min=0.0,
            max=1.0,
            step=0.01,
            description="Command delay [s]",
            style={"description_width": "130px"},
            layout=W.Layout(width="250px"),
        )
        self.delay.add_class("avp-delay")
        self.chart_box = W.VBox()
        self.residual = W.HTML()
        self.residual.add_class("avp-residual")
        self.free_box = W.VBox()
        self.free_box.add_class("avp-free-run")
        self.free_text = W.HTML()
        self.free_text.add_class("avp-free-text")
        self.spikes = W.HTML()
        self.spikes.add_class("avp-spikes")
        self.sensed = SensedSection(state)
        self.behaviour_note = W.HTML()
        self.behaviour_note.add_class("avp-behaviour-note")

        self.convention.observe(self.guard(lambda _c: self._refresh_all()), names="value")
        for w in (self.subset, self.method, self.range, self.delay):
            w.observe(self.guard(lambda _c: self._on_control()), names="value")
        state.observe(self.guard(lambda _c: self._on_dataset()), names="dataset")
        state.observe(self.guard(lambda _c: self._refresh_all()), names="params")
        state.observe(self.guard(lambda _c: self._range_from_state()), names="model_range")

        self.children = [
            STYLE,
            W.HBox([self.preset]),
            params_box,
            self.error,
            self.convention,
            self.matrices,
            W.HBox([self.subset, self.method]),
            self.range,
            self.paper_range,
            self.residual,
            self.behaviour_note,
            self.spikes,
            *self._gate(),
            self.chart_box,
            W.HTML(
                "<b>Free run</b>: the model integrated on its own from the first measured "
                "state, driven by the logged speed and steering; nothing measured is fed back."
            ),
            self.delay,
            self.free_text,
            self.free_box,
            self.sensed,
        ]
        self.show_matrices()
        self._on_dataset()
        self._finish()

    def _draw(self) -> None:
        self.show_estimates()

    # ------------------------------------------------------------------ parameters

    def _on_param(self, _change) -> None:
        values = {name: box.value for name, box in self.fields.items()}
        try:
            params = vehicle.VehicleParams(**values)
        except AVPDataError as exc:
            self.show_error(f"{exc} (the model keeps the previous value)")
            return
        self.clear_error()
        self.state.params = params

    def _on_preset(self, change) -> None:
        params = vehicle.QCAR_PAPER if change["new"] == "paper" else vehicle.QCAR_PHYSICAL
        for name, box in self.fields.items():
            box.value = getattr(params, name)
        self.state.params = params

    def _refresh_all(self) -> None:
        self.show_matrices()
        self.show_estimates()

    # ------------------------------------------------------------------ views

    def show_matrices(self) -> None:
        params = self.state.params
        rows = []
        for convention in ("paper", "textbook"):
            rep = vehicle.model_report(params, convention=convention)
            A, B = np.asarray(rep["A"]), np.asarray(rep["B"])
            eig = ", ".join(
                f"{re:+.3f}" + (f"{im:+.3f}j" if abs(im) > 1e-12 else "")
                for re, im in rep["eigenvalues"]
            )
            badge = (
                '<span class="avp-badge-ok">stable</span>'
                if rep["stable"]
                else '<span class="avp-badge-bad">unstable</span>'
            )
            rows.append((convention, A, B, eig, badge))
        chosen = self.convention.value
        parts = []
        for convention, A, B, eig, badge in rows:
            weight = "bold" if convention == chosen else "normal"
            parts.append(
                f'<div style="font-weight:{weight}">{convention}: '
                f"A = [[{A[0, 0]:.4f}, {A[0, 1]:.4f}], [{A[1, 0]:.4f}, {A[1, 1]:.4f}]], "
                f"B = [{B[0]:.4f}, {B[1]:.4f}], eigenvalues {eig} 1/s {badge}</div>"
            )
        parts.append(
            f"<small>At v_x = {params.v_nominal:g} m/s. Only the yaw rate's steady state can "
            "agree; the eigenvalues and the free run below tell the models apart.</small>"
        )
        parts.append(
            details_html(
                "How avpviz reads the paper's matrices (for reviewers)",
                self._matrix_notes(params),
            )
        )
        self.matrices.value = "".join(parts)

    @staticmethod
    def _matrix_notes(params) -> str:
        gains = {c: vehicle.model_report(params, convention=c) for c in ("paper", "textbook")}
        g_r = {c: g["yaw_rate_gain"] for c, g in gains.items()}
        g_v = {c: g["lateral_velocity_gain"] for c, g in gains.items()}

        def fmt(v, unit):
            return "none" if v is None else f"{v:+.3f} {unit}"

        return (
            "The paper prints "
            "[[0.7407, 0], [0, 1.1598]] and [-0.3703, -3.6244]: the -v_x coupling is dropped, "
            "and avpviz's 'paper' matrices put a + inside D (eq. 15 prints a minus, which gives "
            "D = 0 for Table II's lf = lr, Cf = Cr; the printed 1.1598 needs the plus). With "
            "Table II's parameters they give 1.1610 / -3.6281; the printed 1.1598 / -3.6244 "
            "follow from Iz = 0.044145 kg m^2 in the paper's arithmetic, not the listed 0.0441. "
            "For the parameters above, steady-state yaw-rate gains: paper "
            f"{fmt(g_r['paper'], '1/s')}, textbook {fmt(g_r['textbook'], '1/s')}; "
            f"lateral-velocity gains: paper {fmt(g_v['paper'], 'm/s/rad')}, textbook "
            f"{fmt(g_v['textbook'], 'm/s/rad')}."
        )

    def _on_dataset(self) -> None:
        names = self.state.dataset.names
        normal = [s.name for s in self.state.dataset if s.label == 0]
        with self._quietly():  # one redraw below, not one per widget change
            self.subset.options = names
            if names:
                self.subset.value = normal[0] if normal else names[0]
            self._fit_range(reset=True)
        self.show_estimates()

    def _on_control(self) -> None:
        if self._quiet:
            return
        with self._quietly():
            self._fit_range(reset=self.subset.value != self._range_of)
        if self.subset.value:  # the share link carries the view
            lo, hi = self.range.value
            self.state.model_range = f"{self.subset.value}:{lo}-{hi}"
        self.show_estimates()

    def _range_from_state(self) -> None:
        """A link set ``subset:lo-hi``: show it (a subset not loaded here is refused)."""
        view = self.state.model_range
        if not view or view == f"{self.subset.value}:{self.range.value[0]}-{self.range.value[1]}":
            return
        name, _, span = view.rpartition(":")
        if name not in self.state.dataset.names:
            raise AVPDataError(f"the link's range names {name!r}, which is not loaded here")
        lo, hi = (int(x) for x in span.split("-"))
        with self._quietly():
            self.subset.value = name
            self._fit_range(reset=True)
            top = self.range.max
            self.range.value = (min(lo, top), min(max(lo, hi), top))
        self.show_estimates()

    def _fit_range(self, reset: bool = False) -> None:
        """Let the instance range span the chosen subset; on a new subset, start where it drives."""
        if self.subset.value:
            top = max(self.state.dataset[self.subset.value].rows - 1, 1)
            if self.range.max != top:
                self.range.max = top
            if reset:
                frame = self.state.dataset[self.subset.value].frame
                self.range.value = moving_range(frame)
                self._range_of = self.subset.value
                note = paper_range_note(frame, self.subset.value, self.range.value)
                self.paper_range.value = f"<small>{html.escape(note)}</small>"
        else:
            self.paper_range.value = ""

    def show_estimates(self) -> None:
        if not self._drawn:
            return  # a lazy panel not shown yet
        if not self.subset.value:
            self.chart_box.children = []
            self.residual.value = "No data loaded."
            return
        frame = self.state.dataset[self.subset.value].frame
        lo, hi = self.range.value
        method, convention = METHODS[self.method.value], self.convention.value
        est = estimate_range(frame, self.state.params, method, convention, lo, hi + 1)
        self.chart_box.children = [
            chart_widget(charts.dynamics_chart(_signal_frame(est, "v_y"), signal="v_y")),
            chart_widget(charts.dynamics_chart(_signal_frame(est, "r"), signal="r")),
        ]
        free, free_run_ids = free_run_range(
            frame, self.state.params, lo, hi + 1, delay=float(self.delay.value)
        )
        shown = frame.iloc[max(0, lo) : hi + 1]
        rows = []
        errors: dict[str, dict[str, float]] = {}
        for sig, unit in (("v_y", "m/s"), ("r", "rad/s")):
            rmse = _rmse(est[f"{sig}_hat"], est[sig])
            base = vehicle.previous_sample_rmse(shown[sig].to_numpy(), shown["run"].to_numpy())
            zero = vehicle.zero_rmse(est[sig].to_numpy())
            errors[sig] = {"model": rmse, "previous": base, "zero": zero}
            row = [f"{sig} [{unit}]", f"{rmse:.4g}", f"{base:.4g}", f"{zero:.4g}"]
            for conv in vehicle.CONVENTIONS:
                row.append(f"{_rmse(free[f'{sig}_{conv}'], free[sig]):.4g}")
            row.append(
                f"{_rmse(est[f'{sig}_hat'], est[f'{sig}_true']):.4g}"
                if f"{sig}_true" in est
                else "-"
            )
            rows.append(row)
        n_free = len(free)
        free_span = float(free["t"].iloc[-1] - free["t"].iloc[0]) if n_free else 0.0
        self.residual.value = html_table(
            rows,
            [
                "signal",
                "one-step RMSE",
                "previous-sample RMSE",
                "zero-predictor RMSE",
                "free run RMSE, paper",
                "free run RMSE, textbook",
                "one-step RMSE vs true (simulated)",
            ],
        ) + (
            f"<small>{html.escape(self.subset.value)}, samples {lo}-{hi}. One step: each "
            f"sample estimated from the measured state at the previous one "
            f"({html.escape(self.method.value)}, {convention} matrices). Previous sample: the "
            "baseline that predicts each sample by the one before; a model that does not beat "
            f"it adds nothing at this step. Zero predictor: every sample predicted as 0 "
            "(v_y = 0, r = 0). Free run: samples "
            f"{lo}-{lo + n_free - 1} "
            f"({free_span:.1f} s, one run), command delay {self.delay.value:g} s.</small>"
        )
        self.behaviour_note.value = (
            f"<div class='avp-help'>{html.escape(behaviour_note(shown, errors, convention))}</div>"
        )
        self._show_free_run(free, free_run_ids)
        self._show_spikes(shown)

    def _show_free_run(self, free: pd.DataFrame, run: np.ndarray) -> None:
        charts_ = []
        notes = []
        for sig in ("v_y", "r"):
            measured = free[sig].to_numpy(dtype=float)
            scale = float(np.nanmax(np.abs(measured))) if np.isfinite(measured).any() else 1.0
            limit = 3.0 * max(scale, 1e-3)
            frame = pd.DataFrame(
                {
                    "t": free["t"],
                    "measured": measured,
                    **{c: free[f"{sig}_{c}"] for c in vehicle.CONVENTIONS},
                }
            )
            for conv in vehicle.CONVENTIONS:
                v = np.abs(free[f"{sig}_{conv}"].to_numpy(dtype=float))
                peak = float(np.nanmax(v)) if np.isfinite(v).any() else float("nan")
                clip = " (clipped in the chart)" if not np.isfinite(peak) or peak > limit else ""
                notes.append(f"{conv} peak |{sig}| {peak:.3g}{clip}")
            notes.append(f"measured peak |{sig}| {scale:.3g}")
            charts_.append(chart_widget(charts.free_run_chart(frame, signal=sig, limit=limit)))
        rep = vehicle.model_report(self.state.params, convention="paper")
        growth = max(re for re, _im in rep["eigenvalues"])
        span = float(free["t"].iloc[-1] - free["t"].iloc[0]) if len(free) else 0.0
        vx = free["v_x"].to_numpy(dtype=float)
        moving = float(np.mean(vx > 0.1)) if vx.size else 0.0
        grow = (
            f"The paper model's fastest mode grows at {growth:+.3f} 1/s at "
            f"{self.state.params.v_nominal:g} m/s (faster when slower, since A scales with "
            f"1 / v_x); the car moves on {moving:.0%} of this {span:.1f} s window. "
            + (
                "With Cf = Cr = 1 N/rad both models are slow; the physical preset (65 N/rad) "
                "shows the paper model leaving any range and the textbook model settling. "
                if self.state.params.Cf < 10
                else ""
            )
        )
        if any("paper peak" in n and "clipped" in n for n in notes):
            grow += (
                "The paper model's free run leaves the chart (drawn clipped at 3 x the "
                "measured peak): it grows without bound, it does not settle. "
            )
        self.free_text.value = (
            f"<small>Window: one run, {span:.1f} s from the first sample of the range, started "
            "from the measured state there; below 0.1 m/s the state is held (the dynamic model "
            f"is singular at rest). {grow}" + "; ".join(notes) + ".</small>"
        )
        self.free_box.children = charts_

    def _show_spikes(self, shown: pd.DataFrame) -> None:
        info = vehicle.yaw_rate_steps(
            shown["psi"].to_numpy(), shown["r"].to_numpy(), shown["run"].to_numpy()
        )
        if not np.isfinite(info["share"]):
            self.spikes.value = ""
            return
        self.spikes.value = (
            f"<small>Yaw-rate spikes: on {info['share']:.1%} of these rows the logged yaw rate "
            f"is {vehicle.YAW_RATE_FACTOR} x the step of the logged yaw angle from the previous "
            f"sample, so the largest step here, {info['max_step']:.3g} rad, reads as "
            f"{vehicle.YAW_RATE_FACTOR * info['max_step']:.3g} rad/s (largest |r| here: "
            f"{info['max_abs_r']:.3g} rad/s).</small>"
        )
