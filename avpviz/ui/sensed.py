"""Sensed-log section of the Behaviour panel: bring a car's own log, fit, judge the models.

Class ``avp-sensed``. Upload one or more CSV files (a gyroscope's yaw rate, the
speed, the steering; each file with its own clock), check the mapping
(``ROLE=COLUMN[:UNIT]`` lines, guessed from the headers, the same syntax as
``avpviz fit --map``), fit, and read the held-out table (``avp-sensed-table``),
the sentence and the chart of free runs (``avp-sensed-chart``). All numbers come
from :func:`avpviz.fit.fit_sensed`; bad input shows one line and changes nothing.
"""

from __future__ import annotations

import dataclasses
import html
import logging
from typing import TYPE_CHECKING

import ipywidgets as W
import pandas as pd

from avpviz import sensed, vehicle
from avpviz._imports import lazy_module
from avpviz.errors import AVPDataError
from avpviz.ui.panel import clear_error, error_line, log_error, one_line, show_error
from avpviz.ui.tables import html_table
from avpviz.ui.upload import Uploader
from avpviz.ui.vega import chart_widget

if TYPE_CHECKING:
    from avpviz.fit import FitResult

# scipy.optimize and altair wait for the first fit (the page start imports neither).
charts = lazy_module("avpviz.charts")
fit = lazy_module("avpviz.fit")
log = logging.getLogger(__name__)

_COLUMNS = {
    "free_rmse_r": "free run RMSE r [rad/s]",
    "free_corr_r": "free run corr r",
    "step_rmse_r": "one-step RMSE r [rad/s]",
    "step_corr_r": "one-step corr r",
    "free_rmse_v_y": "free run RMSE v_y [m/s]",
    "free_corr_v_y": "free run corr v_y",
    "step_rmse_v_y": "one-step RMSE v_y [m/s]",
    "step_corr_v_y": "one-step corr v_y",
}


def table_html(res: FitResult) -> str:
    """The held-out table (class ``avp-sensed-table``), best free-run RMSE in bold."""
    cols = [c for c in _COLUMNS if c in res.table.columns]
    rows = [[m, *(f"{res.table.loc[m, c]:.4g}" for c in cols)] for m in res.table.index]
    best = list(res.table.index).index(res.table["free_rmse_r"].idxmin())
    return html_table(rows, ["model", *(_COLUMNS[c] for c in cols)], css="avp-table avp-sensed-table",
                      bold={(best, 1)})  # fmt: skip


def summary_html(res: FitResult) -> str:
    """Log, problems, fitted parameters and the sentence, as HTML."""
    problems = "".join(f"<li><b>{html.escape(p)}</b></li>" for p in res.problems) or (
        f"<li>yaw rate unit and sign look right (gain {res.kinematic_gain:.2f} against "
        "v tan(delta)/L)</li>"
    )
    return (
        f"<div class='avp-sensed-summary'><small>{html.escape(res.log)}</small>"
        f"<ul>{problems}</ul>"
        f"<div class='avp-sensed-params'>Fitted on {res.train_span[0]:.0f}-"
        f"{res.train_span[1]:.0f} s (textbook model, {res.window:g} s free-run windows): "
        f"{html.escape(res.describe_params())}; cross-correlation alone gave "
        f"{res.delay_xcorr:.3f} s.</div>"
        f"<p class='avp-sensed-sentence'>{html.escape(res.sentence)}</p></div>"
    )


class SensedSection(W.VBox):
    """Upload, map, fit and judge a sensed log (class ``avp-sensed``).

    Parameters
    ----------
    state : AppState
        Its ``params`` give the mass, inertia and lengths (and the fit's start).
    """

    def __init__(self, state, **kwargs):
        super().__init__(**kwargs)
        self.add_class("avp-sensed")
        self.state = state
        self.tables: list[pd.DataFrame] = []
        self.result: FitResult | None = None
        self.error = error_line()
        self.upload = Uploader()
        self.upload.add_class("avp-sensed-upload")
        self.upload.on_file(self._on_file)
        self.example = W.Button(description="Simulated example", tooltip="two files, known truth")
        self.example.add_class("avp-sensed-example")
        self.clear = W.Button(description="Clear files")
        self.files = W.HTML()
        self.files.add_class("avp-sensed-files")
        self.maps = W.Textarea(
            placeholder="time=stamp\nspeed=speed\nsteering=steering\nyaw_rate=gz:deg/s",
            description="Mapping",
            layout=W.Layout(width="520px", height="110px"),
        )
        self.maps.add_class("avp-sensed-map")
        self.rate = W.BoundedFloatText(value=100.0, min=1.0, max=1000.0, description="Grid [Hz]")
        self.window = W.BoundedFloatText(value=4.0, min=0.2, max=60.0, description="Window [s]")
        self.gain = W.Checkbox(value=False, description="fit a steering gain")
        self.fit_button = W.Button(description="Fit", button_style="primary")
        self.fit_button.add_class("avp-sensed-fit")
        self.summary = W.HTML()
        self.table = W.HTML()
        self.chart_box = W.VBox()
        self.chart_box.add_class("avp-sensed-chart")
        self.example.on_click(lambda _b: self._guarded(self.load_example))
        self.clear.on_click(lambda _b: self._guarded(self.clear_files))
        self.fit_button.on_click(lambda _b: self._guarded(self.run_fit))
        self.children = [
            W.HTML(
                "<b>Your own log</b>: a car's sensed log (a gyroscope's yaw rate, speed, "
                "steering; one or more CSV files, each on its own clock). One line per role: "
                "<code>ROLE=COLUMN[:UNIT]</code>, roles time, speed, steering, yaw_rate, "
                "lateral_speed; units s/ms/us/ns, m/s/km/h, rad/deg, rad/s/deg/s; "
                "<code>-COLUMN</code> flips a sign, <code>time=s+ns</code> reads a ROS stamp."
            ),
            W.HBox([self.upload, self.example, self.clear]),
            self.files,
            self.maps,
            W.HBox([self.rate, self.window, self.gain, self.fit_button]),
            self.error,
            self.summary,
            self.table,
            self.chart_box,
        ]

    # ------------------------------------------------------------------ actions

    def _guarded(self, fn) -> None:
        """Run an action; any error becomes one line (an internal one is logged too)."""
        try:
            fn()
        except Exception as exc:  # the UI never shows a traceback
            internal = not isinstance(exc, AVPDataError)
            incident = log_error(exc, "sensed-log action failed") if internal else None
            show_error(self.error, one_line(exc, incident))
        else:
            clear_error(self.error)

    def _on_file(self, name: str, data: bytes | None, refused: str | None) -> None:
        def add():
            if refused:
                raise AVPDataError(refused)
            self.add_file(name, data or b"")

        self._guarded(add)

    def add_file(self, name: str, data: bytes) -> None:
        """Read one file and add it (a file of the same name is replaced)."""
        table = sensed.read_table(data, name)  # raises before anything changes
        self.tables = [t for t in self.tables if t.attrs["name"] != name] + [table]
        self._show_files(guess=True)

    def load_example(self) -> None:
        """Two simulated files (textbook model, Cf 40 / Cr 60 N/rad, 0.12 s delay, deg/s)."""
        truth = _truth(self.state.params)
        files = sensed.simulate_sensed(truth, duration=120, seed=0, yaw_unit="deg/s")
        self.tables = []
        for name, frame in files.items():  # named as simulated in every sentence
            data = frame.to_csv(index=False).encode()
            self.tables.append(sensed.read_table(data, f"simulated-{name}"))
        self._show_files(guess=True, note=(
            f"simulated example: textbook model, Cf {truth.Cf:g}, Cr {truth.Cr:g} N/rad, delay "
            "0.12 s, gyroscope in deg/s at ~30 Hz, commands at ~33 Hz"))  # fmt: skip

    def clear_files(self) -> None:
        self.tables = []
        self.maps.value = ""
        self._show_files(guess=False)

    def _show_files(self, guess: bool, note: str = "") -> None:
        rows = [[t.attrs["name"], f"{len(t):,}", ", ".join(map(str, t.columns))]
                for t in self.tables]  # fmt: skip
        self.files.value = (
            html_table(rows, ["file", "rows", "columns"]) if rows else "<small>No files.</small>"
        ) + (f"<small>{html.escape(note)}</small>" if note else "")
        if guess and self.tables:
            maps = sensed.guess_maps([(t.attrs["name"], list(t.columns)) for t in self.tables])
            self.maps.value = "\n".join(_spec(m) for m in maps)

    def run_fit(self) -> None:
        """Join, fit and show; on bad input nothing shown before changes."""
        if not self.tables:
            raise AVPDataError("upload a sensed log first (or load the simulated example)")
        lines = [s.strip() for s in self.maps.value.replace(";", "\n").splitlines() if s.strip()]
        maps = [sensed.parse_map(s) for s in lines]
        joined = sensed.join(self.tables, maps, rate=float(self.rate.value))
        params = self.state.params
        if params.Cf < 5 or params.Cr < 5:  # the paper's 1 N/rad: start from the physical value
            params = _truth(params, vehicle.QCAR_PHYSICAL.Cf, vehicle.QCAR_PHYSICAL.Cr)
        res = fit.fit_sensed(joined, params, window=float(self.window.value),
                             steering_gain=bool(self.gain.value))  # fmt: skip
        chart = charts.sensed_free_run_chart(
            res.free_runs, models=["textbook (fitted)", "paper (eq. 15)", "kinematic"],
            title="Held-out free runs over the measured yaw rate",
        )  # fmt: skip
        self.result = res
        self.summary.value = summary_html(res)
        self.table.value = table_html(res) + (
            f"<small>Held out {res.test_span[0]:.0f}-{res.test_span[1]:.0f} s. Free run: each "
            f"{res.window:g} s window from the measured yaw rate at its start; one step: each "
            "sensor sample from the one before. 'previous' holds the window's first measured "
            "value (free run) or takes the sample before (one step). The paper's model is eq. 15 "
            "with Cf = Cr = 1 "
            "N/rad; every model gets the fitted delay and steering offset. The chart clips at 3 x "
            "the largest measured |r| (a diverging run would flatten the others).</small>"
        )
        self.chart_box.children = [chart_widget(chart)]


def _truth(p: vehicle.VehicleParams, cf: float = 40.0, cr: float = 60.0) -> vehicle.VehicleParams:
    return dataclasses.replace(p, Cf=cf, Cr=cr)


def _spec(m: sensed.RoleMap) -> str:
    col = m.column + (f"+{m.ns_column}" if m.ns_column else "")
    return f"{m.role}={'-' if m.sign < 0 else ''}{col}:{m.unit}"
