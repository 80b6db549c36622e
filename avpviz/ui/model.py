"""Behaviour-model panel: parameters, convention, matrices, estimated vs measured states."""

from __future__ import annotations

import dataclasses
import html

import ipywidgets as W
import numpy as np
import pandas as pd

from avpviz import charts, vehicle
from avpviz.errors import AVPDataError
from avpviz.ui.common import STYLE, Panel, chart_widget, html_table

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
    ``avp-matrices``, ``avp-range``, ``avp-error``.
    """

    title = "2 · Behaviour model"

    def __init__(self, state, **kwargs):
        super().__init__(state, **kwargs)
        self.convention = W.ToggleButtons(
            options=[("paper (eq. 15 as printed)", "paper"), ("textbook (Rajamani)", "textbook")],
            value="paper",
            description="Matrices",
        )
        self.convention.add_class("avp-convention")
        self.fields = {}
        for f in dataclasses.fields(vehicle.VehicleParams):
            box = W.FloatText(
                value=getattr(state.params, f.name),
                description=f"{f.name} [{vehicle.PARAM_UNITS[f.name]}]",
                layout=W.Layout(width="210px"),
                style={"description_width": "90px"},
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
        self.preset.observe(self.guard(self._on_preset), names="value")
        params_box = W.GridBox(
            list(self.fields.values()),
            layout=W.Layout(grid_template_columns="repeat(4, 220px)"),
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
        self.chart_box = W.VBox()
        self.residual = W.HTML()

        self.convention.observe(self.guard(lambda _c: self._refresh_all()), names="value")
        for w in (self.subset, self.method, self.range):
            w.observe(self.guard(lambda _c: self._on_control()), names="value")
        state.observe(self.guard(lambda _c: self._on_dataset()), names="dataset")
        state.observe(self.guard(lambda _c: self._refresh_all()), names="params")

        self.children = [
            STYLE,
            W.HBox([self.preset]),
            params_box,
            self.error,
            self.convention,
            self.matrices,
            W.HBox([self.subset, self.method]),
            self.range,
            self.residual,
            self.chart_box,
        ]
        self.show_matrices()
        self._on_dataset()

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
            f"<small>At v_x = {params.v_nominal:g} m/s. The paper prints "
            "[[0.7407, 0], [0, 1.1598]] and [-0.3703, -3.6244]: unstable, with the -v_x coupling "
            "dropped and a sign flipped inside D. Both conventions share the steady state, so only "
            "eigenvalues or a step response tell them apart.</small>"
        )
        self.matrices.value = "".join(parts)

    def _on_dataset(self) -> None:
        names = self.state.dataset.names
        normal = [s.name for s in self.state.dataset if s.label == 0]
        with self._quietly():  # one redraw below, not one per widget change
            self.subset.options = names
            if names:
                self.subset.value = normal[0] if normal else names[0]
            self._fit_range()
        self.show_estimates()

    def _on_control(self) -> None:
        if self._quiet:
            return
        with self._quietly():
            self._fit_range()
        self.show_estimates()

    def _fit_range(self) -> None:
        """Let the instance range span the chosen subset."""
        if self.subset.value:
            top = max(self.state.dataset[self.subset.value].rows - 1, 1)
            if self.range.max != top:
                self.range.max = top

    def show_estimates(self) -> None:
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
        rows = []
        for sig, unit in (("v_y", "m/s"), ("r", "rad/s")):
            err = (est[f"{sig}_hat"] - est[sig]).to_numpy()
            err = err[np.isfinite(err)]
            rmse = float(np.sqrt(np.mean(err**2))) if err.size else float("nan")
            row = [f"{sig} [{unit}]", f"{rmse:.4g}"]
            if f"{sig}_true" in est:
                e_true = (est[f"{sig}_hat"] - est[f"{sig}_true"]).to_numpy()
                e_true = e_true[np.isfinite(e_true)]
                row.append(f"{np.sqrt(np.mean(e_true**2)):.4g}" if e_true.size else "-")
            else:
                row.append("-")
            rows.append(row)
        self.residual.value = (
            html_table(rows, ["signal", "RMSE vs measured", "RMSE vs true (simulated)"])
            + f"<small>{html.escape(self.subset.value)}, samples {lo}-{hi}: one-step-ahead "
            "estimates from the measured state at the previous sample.</small>"
        )
