"""Fit the behaviour model to a sensed log, and judge it on the part it was not fitted on.

:func:`fit_sensed` takes a :class:`avpviz.sensed.SensedLog` (speed, steering,
a gyroscope's yaw rate, optionally a lateral speed, on one grid) and:

1. **Checks the yaw rate** against the kinematic bicycle model
   ``r = v tan(delta) / L`` over the moving stretches of the fitting part, at
   the lag of best cross-correlation: a gain near 57.3 says the yaw rate is in
   deg/s ("yaw rate looks like deg/s"), a negative gain that its sign is
   flipped ("yaw rate sign looks flipped"), a gain below 0.1 or no correlation
   that the mapping is wrong. Found problems are corrected and reported
   (``correct=True``) or raised (``correct=False``); a log that cannot be
   corrected is refused with one line.
2. **Fits** the command delay (the cross-correlation lag, then refined), the
   axle cornering stiffnesses ``Cf``, ``Cr``, a steering offset and,
   optionally, a steering gain (``delta_eff = gain delta + offset``), by
   :func:`scipy.optimize.least_squares` on the textbook model's free-run
   prediction over windows of ``window`` seconds (each from the measured yaw
   rate at its start), on the first ``train`` share of the log. Mass, inertia
   and lengths are given (``params``). Uncertainties are from the Jacobian,
   inflated for the residuals' autocorrelation.
3. **Judges** on the rest of the log: free-run and one-step RMSE and
   correlation of the yaw rate (and lateral speed where sensed) for the fitted
   textbook model, the paper's model (eq. 15 with the paper's Cf = Cr = 1 N/rad),
   the kinematic model, the previous sample and zero, and one computed sentence.

Layer: after :mod:`avpviz.sensed`, before :mod:`avpviz.features`; numpy,
pandas and scipy only.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from avpviz import _expm, vehicle
from avpviz.errors import AVPDataError
from avpviz.sensed import SensedLog

__all__ = [
    "MODELS",
    "FitResult",
    "check_yaw_rate",
    "fit_sensed",
    "format_fit",
    "xcorr_delay",
]

#: Models judged on the held-out part, in table order.
MODELS: tuple[str, ...] = ("textbook (fitted)", "paper (eq. 15)", "kinematic", "previous", "zero")

_DEG = 180.0 / math.pi


# --------------------------------------------------------------------------- checks


def _kinematic(v: np.ndarray, delta: np.ndarray, L: float) -> np.ndarray:
    return v * np.tan(np.clip(delta, -1.4, 1.4)) / L


def _shift(x: np.ndarray, lag: int) -> np.ndarray:
    """``x`` delayed by ``lag`` samples (NaN in front)."""
    if lag <= 0:
        return x.copy()
    out = np.full_like(x, np.nan)
    out[lag:] = x[:-lag]
    return out


def xcorr_delay(
    r: np.ndarray, r_kin: np.ndarray, ok: np.ndarray, rate: float, max_delay: float
) -> tuple[float, float, float]:
    """Lag of best ``|correlation|`` between ``r`` and the delayed kinematic yaw rate.

    Parameters
    ----------
    r, r_kin : ndarray, shape (n,)
        Measured and kinematic yaw rate [rad/s] on a grid of ``rate`` Hz.
    ok : ndarray of bool, shape (n,)
        Samples to use (moving, finite).
    rate : float
        Grid rate [Hz].
    max_delay : float
        Largest lag tried [s].

    Returns
    -------
    delay : float
        Lag [s] (a multiple of ``1 / rate``).
    corr : float
        Correlation at that lag (its sign kept).
    gain : float
        Least-squares gain of ``r`` on the delayed ``r_kin`` at that lag.
    """
    best = (0.0, 0.0, 0.0)
    for lag in range(int(round(max_delay * rate)) + 1):
        k = _shift(r_kin, lag)
        sel = ok & _shift(ok.astype(float), lag).astype(bool) & np.isfinite(k)
        sel &= np.isfinite(r)
        if sel.sum() < 20:
            continue
        a, b = r[sel], k[sel]
        sa, sb = a.std(), b.std()
        if sa == 0 or sb == 0:
            continue
        c = float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb))
        if abs(c) > abs(best[1]):
            best = (lag / rate, c, float(np.dot(a, b) / np.dot(b, b)))
    return best


def check_yaw_rate(gain: float, corr: float) -> list[tuple[str, float]]:
    """Problems of a yaw rate read from its gain on ``v tan(delta) / L``.

    Parameters
    ----------
    gain : float
        Least-squares gain of the measured yaw rate on the kinematic yaw rate
        (at the best lag), over moving stretches [1].
    corr : float
        Their correlation.

    Returns
    -------
    list of (message, factor)
        Each problem found and the factor that corrects the yaw rate
        (``pi/180`` for deg/s, ``-1`` for a flipped sign).

    Raises
    ------
    AVPDataError
        When the yaw rate cannot be read at all: no correlation (below 0.3)
        or a gain below 0.1 after correction (steering in deg read as rad, or a
        wrong column).
    """
    if not (abs(corr) >= 0.3):
        raise AVPDataError(
            f"the yaw rate does not follow v tan(delta)/L (correlation {corr:.2f} at the best "
            "lag): check which columns are mapped to yaw_rate, speed and steering"
        )
    problems = []
    g = gain
    if abs(g) > math.sqrt(_DEG):  # 7.57: halfway (geometrically) between 1 and 57.3
        problems.append(
            (
                f"yaw rate looks like deg/s (gain {abs(g):.1f} against v tan(delta)/L; 57.3 is deg/s)",
                1 / _DEG,
            )  # fmt: skip
        )
        g /= _DEG
    if g < 0:
        problems.append(
            (f"yaw rate sign looks flipped (gain {g:.2f} against v tan(delta)/L)", -1.0)
        )
        g = -g
    if g < 0.1:
        raise AVPDataError(
            f"the yaw rate is only {g:.3f} x v tan(delta)/L: is the steering in deg "
            "(map steering=COLUMN:deg), the speed in km/h or the yaw rate another axis?"
        )
    return problems


# --------------------------------------------------------------------------- windows


@dataclass(frozen=True)
class _Windows:
    """Index matrix (nw, W) of windows where the car moves and every value is finite."""

    idx: np.ndarray

    @classmethod
    def build(cls, ok: np.ndarray, lo: int, hi: int, width: int) -> _Windows:
        starts = np.arange(lo, hi - width + 1, width)
        if starts.size == 0:
            return cls(np.zeros((0, width), dtype=np.int64))
        idx = starts[:, None] + np.arange(width)[None, :]
        keep = ok[idx].all(axis=1)
        return cls(idx[keep])


@dataclass(frozen=True)
class _Points:
    """Measured samples inside windows: window row, left grid column, fraction, value.

    A prediction on the grid (nw, W) is read at the sample's own time by linear
    interpolation between its two grid neighbours (:meth:`at`).
    """

    w: np.ndarray
    j: np.ndarray
    f: np.ndarray
    x: np.ndarray

    @classmethod
    def build(cls, win: np.ndarray, n: int, rate: float, samples: pd.DataFrame | None,
              first: int) -> _Points:  # fmt: skip
        empty = np.zeros(0, dtype=np.int64)
        if samples is None or win.shape[0] == 0:
            return cls(empty, empty, np.zeros(0), np.zeros(0))
        nw, width = win.shape
        row = np.full(n, -1)
        col = np.full(n, -1)
        row[win] = np.arange(nw)[:, None]
        col[win] = np.arange(width)[None, :]
        pos = samples["t"].to_numpy(float) * rate
        x = samples["x"].to_numpy(float)
        k = np.floor(pos).astype(np.int64)
        keep = (k >= 0) & (k + 1 < n) & np.isfinite(x)
        k, pos, x = k[keep], pos[keep], x[keep]
        keep = (row[k] >= 0) & (row[k] == row[k + 1]) & (col[k] >= first)
        k, pos, x = k[keep], pos[keep], x[keep]
        return cls(row[k], col[k], pos - k, x)

    def at(self, grid_pred: np.ndarray) -> np.ndarray:
        """``grid_pred`` (nw, W) read at the samples' times."""
        return (1 - self.f) * grid_pred[self.w, self.j] + self.f * grid_pred[self.w, self.j + 1]


def _vy_ratio(params: vehicle.VehicleParams, v: np.ndarray, convention: str) -> np.ndarray:
    """``v_y_ss / r_ss`` of the model at speeds ``v`` (quasi-steady lateral speed)."""
    vy, r = vehicle.steady_state(params, v, 1.0, convention)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(r != 0, vy / r, 0.0)


def _window_run(
    params: vehicle.VehicleParams,
    convention: str,
    win: np.ndarray,
    v: np.ndarray,
    u: np.ndarray,
    r: np.ndarray,
    vy: np.ndarray | None,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Free runs of ``[v_y, r]`` over every window at once, shape (nw, W) each."""
    nw, width = win.shape
    out_r = np.empty((nw, width))
    out_vy = np.empty((nw, width))
    if nw == 0:
        return out_vy, out_r
    vs = v[win[:, :-1]].ravel()
    A, B = vehicle.state_space(params, vs, convention)
    Ad, Bd = _expm.zoh(A, B, np.full(vs.size, dt))
    Ad = Ad.reshape(nw, width - 1, 2, 2)
    Bd = Bd.reshape(nw, width - 1, 2)
    uu = u[win[:, :-1]]
    xr = r[win[:, 0]].copy()
    xv = (
        vy[win[:, 0]].copy() if vy is not None else _vy_ratio(params, v[win[:, 0]], convention) * xr
    )
    out_r[:, 0], out_vy[:, 0] = xr, xv
    for j in range(width - 1):
        a = Ad[:, j]
        xv, xr = (
            a[:, 0, 0] * xv + a[:, 0, 1] * xr + Bd[:, j, 0] * uu[:, j],
            a[:, 1, 0] * xv + a[:, 1, 1] * xr + Bd[:, j, 1] * uu[:, j],
        )
        out_r[:, j + 1], out_vy[:, j + 1] = xr, xv
    return out_vy, out_r


def _steer(t: np.ndarray, delta: np.ndarray, delay: float, gain: float, offset: float):
    """Effective steering ``gain delta(t - delay) + offset`` [rad] (first value before the start)."""
    return gain * np.interp(t - delay, t, delta) + offset


# --------------------------------------------------------------------------- result


@dataclass(frozen=True)
class FitResult:
    """What :func:`fit_sensed` found.

    Attributes
    ----------
    params : VehicleParams
        The given vehicle with the fitted ``Cf``, ``Cr`` [N/rad].
    delay : float
        Fitted command delay [s].
    delay_xcorr : float
        The cross-correlation's delay before refinement [s].
    steering_gain, steering_offset : float
        ``delta_eff = gain delta + offset`` (gain 1 when not fitted) [1], [rad].
    stderr : dict
        Standard error of each fitted quantity (``Cf``, ``Cr`` [N/rad],
        ``delay`` [s], ``steering_offset`` [rad], ``steering_gain``).
    problems : list of str
        Unit and sign problems found (and corrected) in the yaw rate.
    kinematic_gain : float
        Gain of the (corrected) yaw rate on ``v tan(delta)/L`` at the xcorr lag.
    table : pandas.DataFrame
        Held-out metrics per model (index :data:`MODELS`): ``free_rmse_r``,
        ``free_corr_r``, ``step_rmse_r``, ``step_corr_r`` [rad/s], and the
        ``_v_y`` columns [m/s] where a lateral speed was sensed.
    sentence : str
        Which model beats which, computed from ``table``.
    free_runs : pandas.DataFrame
        Held-out ``t`` [s], measured ``r`` and each model's free-run yaw rate
        (``window`` s windows, each from the measured state), with ``window``.
    log : str
        The sensed log's description (files, grid rate, mapping).
    train_span, test_span : (float, float)
        Fitting and judging time spans [s].
    window : float
        Free-run window [s].
    cost : float
        Final RMS of the fit's residuals [rad/s].
    nfev : int
        Residual evaluations used.
    """

    params: vehicle.VehicleParams
    delay: float
    delay_xcorr: float
    steering_gain: float
    steering_offset: float
    stderr: dict[str, float]
    problems: list[str]
    kinematic_gain: float
    table: pd.DataFrame
    sentence: str
    free_runs: pd.DataFrame
    log: str
    train_span: tuple[float, float]
    test_span: tuple[float, float]
    window: float
    cost: float
    nfev: int

    def to_dict(self) -> dict:
        """JSON-serialisable summary (no free runs)."""
        return {
            "params": self.params.to_dict(),
            "delay": self.delay,
            "delay_xcorr": self.delay_xcorr,
            "steering_gain": self.steering_gain,
            "steering_offset": self.steering_offset,
            "stderr": dict(self.stderr),
            "problems": list(self.problems),
            "kinematic_gain": self.kinematic_gain,
            "table": {m: self.table.loc[m].to_dict() for m in self.table.index},
            "sentence": self.sentence,
            "log": self.log,
            "train_span": list(self.train_span),
            "test_span": list(self.test_span),
            "window": self.window,
            "rms_residual": self.cost,
            "nfev": self.nfev,
            "units": {
                "Cf": "N/rad",
                "Cr": "N/rad",
                "delay": "s",
                "steering_offset": "rad",
                "rmse_r": "rad/s",
                "rmse_v_y": "m/s",
            },  # fmt: skip
        }

    def describe_params(self) -> str:
        """``Cf 41.2 +/- 1.3 N/rad, Cr ...`` (the fitted vehicle, one line)."""
        s = self.stderr
        parts = [
            f"Cf {self.params.Cf:.1f} +/- {s['Cf']:.1f} N/rad",
            f"Cr {self.params.Cr:.1f} +/- {s['Cr']:.1f} N/rad",
            f"delay {self.delay:.4f} +/- {s['delay']:.4f} s",
            f"steering offset {self.steering_offset:+.4f} +/- {s['steering_offset']:.4f} rad",
        ]
        if "steering_gain" in s:
            parts.append(f"steering gain {self.steering_gain:.3f} +/- {s['steering_gain']:.3f}")
        return ", ".join(parts)


# --------------------------------------------------------------------------- fitting


def _check_args(params, train, window, max_delay, v_min) -> None:
    if not isinstance(params, vehicle.VehicleParams):
        raise AVPDataError(f"params must be a VehicleParams, got {type(params).__name__}")
    for name, value, lo, hi in (
        ("train", train, 0.1, 0.95),
        ("window", window, 0.2, 60.0),
        ("max_delay", max_delay, 0.0, 2.0),
        ("v_min", v_min, vehicle.V_X_SINGULAR, 10.0),
    ):
        if not (isinstance(value, int | float) and lo <= value <= hi):
            raise AVPDataError(f"{name} must be a number in [{lo:g}, {hi:g}], got {value!r}")


def _residual_fn(t, v, delta, r, vy, win, pts, params, dt, fit_gain, scale):
    def residuals(theta: np.ndarray) -> np.ndarray:
        p = dataclasses.replace(params, Cf=math.exp(theta[0]), Cr=math.exp(theta[1]))
        gain = math.exp(theta[4]) if fit_gain else 1.0
        u = _steer(t, delta, theta[2], gain, theta[3])
        pvy, pr = _window_run(p, "textbook", win, v, u, r, vy, dt)
        res = [(pts[0].at(pr) - pts[0].x) / scale[0]]
        if vy is not None:
            res.append((pts[1].at(pvy) - pts[1].x) / scale[1])
        return np.concatenate(res)

    return residuals


_NAMES = ("Cf", "Cr", "delay", "steering offset", "steering gain")


def _bound_notes(theta, lo, hi, fit_gain: bool) -> list[str]:
    """A fitted value at its bound: the log cannot tell it (say so, do not hide it)."""
    notes = []
    for i, name in enumerate(_NAMES[: len(theta)]):
        if name == "delay" and hi[i] < 1e-6:
            continue  # max_delay 0: the delay was held at 0 on purpose
        at = "upper" if theta[i] >= hi[i] - 1e-6 else "lower" if theta[i] <= lo[i] + 1e-6 else ""
        if at:
            value = math.exp(theta[i]) if i in (0, 1, 4) else theta[i]
            hint = "" if fit_gain else "; a steering gain (steering_gain) may be what is missing"
            notes.append(
                f"fit: {name} ran to its {at} bound ({value:.4g}): the log does not pin it "
                f"down{hint}"
            )
    return notes


def _spread_notes(p: vehicle.VehicleParams, stderr: dict, fit_gain: bool) -> list[str]:
    """A stiffness known to worse than 25 %: say so."""
    notes = []
    for name, value in (("Cf", p.Cf), ("Cr", p.Cr)):
        rel = stderr[name] / value
        if not rel <= 0.25:
            hint = "" if fit_gain else "; a steering gain (steering_gain) may be what is missing"
            notes.append(
                f"fit: {name} is poorly pinned down ({value:.3g} +/- {stderr[name]:.2g} N/rad, "
                f"{rel:.0%}){hint}"
            )
    return notes


def _autocorr_inflation(res: np.ndarray, w: np.ndarray) -> float:
    """sqrt(n / n_eff) from the lag-1 autocorrelation of the residuals within windows."""
    same = w[1:] == w[:-1]
    a, b = res[:-1][same], res[1:][same]
    denom = float(np.sqrt(np.dot(a, a) * np.dot(b, b)))
    rho = float(np.dot(a, b) / denom) if denom > 0 else 0.0
    rho = min(max(rho, 0.0), 0.999)
    return math.sqrt((1 + rho) / (1 - rho))


def _stderr(sol, theta: np.ndarray, fit_gain: bool, w: np.ndarray) -> dict[str, float]:
    J = sol.jac
    m, p = J.shape
    s2 = 2 * sol.cost / max(m - p, 1)
    try:
        cov = np.linalg.inv(J.T @ J) * s2
    except np.linalg.LinAlgError:
        cov = np.full((p, p), np.inf)
    infl = _autocorr_inflation(sol.fun[: w.size], w)
    sd = np.sqrt(np.abs(np.diag(cov))) * infl
    out = {
        "Cf": math.exp(theta[0]) * sd[0],
        "Cr": math.exp(theta[1]) * sd[1],
        "delay": sd[2],
        "steering_offset": sd[3],
    }
    if fit_gain:
        out["steering_gain"] = math.exp(theta[4]) * sd[4]
    return {k: float(v) for k, v in out.items()}


def fit_sensed(  # long: one fit read in order (check, delay, least squares, judge); 32 lines are its docstring
    log: SensedLog,
    params: vehicle.VehicleParams = vehicle.QCAR_PHYSICAL,
    train: float = 0.7,
    window: float = 4.0,
    max_delay: float = 0.5,
    v_min: float = 0.3,
    steering_gain: bool = False,
    correct: bool = True,
) -> FitResult:
    """Fit delay, tyre stiffnesses and steering correction; judge on the held-out part.

    Parameters
    ----------
    log : SensedLog
        From :func:`avpviz.sensed.join` / :func:`avpviz.sensed.load_sensed`.
    params : VehicleParams
        Mass, inertia and lengths (given); ``Cf``, ``Cr`` are the fit's start.
    train : float, default 0.7
        Share of the log (from its start) fitted on; the rest is judged.
    window : float, default 4
        Free-run window [s].
    max_delay : float, default 0.5
        Largest command delay tried [s].
    v_min : float, default 0.3
        Speed [m/s] below which samples are left out (the model is singular at 0).
    steering_gain : bool, default False
        Also fit a steering gain (needs a log with varied speeds).
    correct : bool, default True
        Correct a yaw rate that looks like deg/s or sign-flipped (and report
        it) instead of refusing the log.

    Returns
    -------
    FitResult

    Raises
    ------
    AVPDataError
        Bad arguments, too little moving data, a yaw rate that does not follow
        the steering, or (``correct=False``) a unit or sign problem.
    """
    if not isinstance(log, SensedLog):
        raise AVPDataError(f"fit_sensed needs a SensedLog, got {type(log).__name__}")
    _check_args(params, train, window, max_delay, v_min)
    f = log.frame
    t, v, delta = (f[c].to_numpy(float) for c in ("t", "v_x", "delta"))
    r = f["r"].to_numpy(float).copy()
    vy = f["v_y"].to_numpy(float).copy() if log.has_lateral_speed else None
    n, dt, L = len(t), 1.0 / log.rate, params.wheelbase
    n_fit = int(n * train)
    width = int(round(window * log.rate))
    if width < 5:
        raise AVPDataError(f"a {window:g} s window is under 5 samples at {log.rate:g} Hz")
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(v) & np.isfinite(delta) & np.isfinite(r) & (v >= v_min)
    if vy is not None:
        ok &= np.isfinite(vy)
    train_ok = ok.copy()
    train_ok[n_fit:] = False
    if train_ok.sum() < 5 * log.rate:
        raise AVPDataError(
            f"the fitting part has {train_ok.sum() / log.rate:.1f} s of moving samples "
            f"(v >= {v_min:g} m/s, every role present): at least 5 s needed"
        )
    d_x, corr, kgain = xcorr_delay(r, _kinematic(v, delta, L), train_ok, log.rate, max_delay)
    found = check_yaw_rate(kgain, corr)
    if found and not correct:
        raise AVPDataError("; ".join(msg for msg, _ in found) + ": fix the mapping")
    problems = []
    r_factor = 1.0
    for msg, factor in found:
        r *= factor
        r_factor *= factor
        kgain *= factor
        problems.append(msg + (": converted to rad/s" if factor != -1 else ": flipped back"))
    win = _Windows.build(ok, 0, n_fit, width).idx
    if win.shape[0] < 2:
        raise AVPDataError(
            f"fewer than two {window:g} s windows of moving data in the fitting part: "
            "a longer log or a shorter window is needed"
        )
    burn = min(max(1, int(round(0.1 * log.rate))), width - 2)
    pts = [_Points.build(win, n, log.rate, _samples(log, "r", r_factor), burn)]
    if vy is not None:
        pts.append(_Points.build(win, n, log.rate, _samples(log, "v_y", 1.0), burn))
    if any(p.x.size < 20 for p in pts):
        raise AVPDataError("fewer than 20 measured samples inside the fitting windows")
    scale = (
        float(np.std(pts[0].x)) or 1.0,
        float(np.std(pts[1].x)) or 1.0 if vy is not None else 1.0,
    )
    fun = _residual_fn(t, v, delta, r, vy, win, pts, params, dt, steering_gain, scale)
    theta0 = [math.log(params.Cf), math.log(params.Cr), d_x, 0.0] + ([0.0] if steering_gain else [])
    lo = [math.log(0.5), math.log(0.5), 0.0, -0.3] + ([math.log(0.2)] if steering_gain else [])
    hi = [math.log(1e5), math.log(1e5), max_delay + 1e-9, 0.3] + (
        [math.log(5.0)] if steering_gain else []
    )
    theta0[2] = min(max(theta0[2], 0.0), max_delay)
    sol = least_squares(fun, np.asarray(theta0), bounds=(lo, hi), x_scale=[1, 1, 0.05, 0.02] +
                        ([0.2] if steering_gain else []), diff_step=1e-4)  # fmt: skip
    th = sol.x
    fitted = dataclasses.replace(params, Cf=math.exp(th[0]), Cr=math.exp(th[1]))
    gain = math.exp(th[4]) if steering_gain else 1.0
    stderr = _stderr(sol, th, steering_gain, pts[0].w)
    problems += _bound_notes(th, lo, hi, steering_gain) or _spread_notes(fitted, stderr,
                                                                         steering_gain)  # fmt: skip
    u = _steer(t, delta, th[2], gain, th[3])
    table, runs = _judge((t, v, u, r, vy, ok), log, r_factor, n_fit, width, burn, fitted, params)
    return FitResult(
        params=fitted,
        delay=min(float(th[2]), max_delay),
        delay_xcorr=float(d_x),
        steering_gain=gain,
        steering_offset=float(th[3]),
        stderr=stderr,
        problems=problems,
        kinematic_gain=float(kgain),
        table=table,
        sentence=_sentence(table, log, float(t[n_fit]), float(t[-1])),
        free_runs=runs,
        log=log.describe(),
        train_span=(0.0, float(t[n_fit - 1])),
        test_span=(float(t[n_fit]), float(t[-1])),
        window=float(window),
        cost=float(np.sqrt(2 * sol.cost / sol.fun.size)) * scale[0],
        nfev=int(sol.nfev),
    )


# --------------------------------------------------------------------------- judging


def _samples(log: SensedLog, key: str, factor: float) -> pd.DataFrame | None:
    s = log.samples.get(key)
    if s is None:
        return None
    return pd.DataFrame({"t": s["t"].to_numpy(), "x": s["x"].to_numpy() * factor})


def _metrics(pred: np.ndarray, meas: np.ndarray) -> tuple[float, float]:
    """RMSE and correlation; a prediction that overflowed where a value was measured is inf."""
    if np.any(np.isfinite(meas) & ~np.isfinite(pred) & ~np.isnan(pred)):
        return math.inf, math.nan
    ok = np.isfinite(pred) & np.isfinite(meas)
    if ok.sum() < 3:
        return math.nan, math.nan
    p, m = pred[ok], meas[ok]
    rmse = float(np.sqrt(np.mean((p - m) ** 2)))
    corr = float(np.corrcoef(p, m)[0, 1]) if p.std() > 0 and m.std() > 0 else math.nan
    return rmse, corr


def _step_preds(series, p, conv, st, sx, rate, given, what):
    """One-step predictions at a measured role's own samples (sample i+1 from sample i)."""
    t, v, u, r, vy, ok = series
    k = np.clip(np.floor(st * rate).astype(np.int64), 0, len(t) - 1)
    good = ok[k]
    gap = np.r_[np.inf, np.diff(st)]
    run = np.cumsum(~(good & np.r_[False, good[:-1]] & (gap <= 0.5)))
    vs, us = np.interp(st, t, v), u[k]
    good = good & np.isfinite(vs) & np.isfinite(us)
    vs, us = np.where(good, vs, 1.0), np.where(good, us, 0.0)
    if what == "r":
        rs = sx
        vys = np.nan_to_num(np.interp(st, t, vy)) if vy is not None else None
    else:
        rs, vys = np.nan_to_num(np.interp(st, t, r)), sx
    if p is None:  # kinematic
        pred = _kinematic(vs, us, given.wheelbase) * (1.0 if what == "r" else given.lr)
        pred = np.r_[np.nan, pred[:-1]]
    else:
        if vys is None:
            vys = _vy_ratio(p, np.maximum(vs, vehicle.V_X_SINGULAR), conv) * rs
        pvy, pr = vehicle.one_step_ahead(
            st, np.maximum(vs, vehicle.V_X_SINGULAR), vys, rs, us, p, convention=conv,
            method="zoh", run=run,
        )  # fmt: skip
        pred = pr if what == "r" else pvy
    pred[np.r_[True, run[1:] != run[:-1]] | ~good] = np.nan
    return pred


def _judge(series, log, r_factor, n_fit, width, burn, fitted, given):
    """Held-out table and free runs of every model, at the sensors' own samples."""
    t, v, u, r, vy, ok = series
    n, rate, dt = len(t), log.rate, 1.0 / log.rate
    paper = dataclasses.replace(given, Cf=1.0, Cr=1.0)
    win = _Windows.build(ok, n_fit, n, width).idx
    if win.shape[0] == 0:
        raise AVPDataError(f"the held-out part has no {width * dt:g} s window of moving data")
    sets = {"r": _samples(log, "r", r_factor)}
    if vy is not None:
        sets["v_y"] = _samples(log, "v_y", 1.0)
    pts = {k: _Points.build(win, n, rate, s, 1) for k, s in sets.items()}
    test = {}
    for k, s in sets.items():
        st = s["t"].to_numpy(float)
        keep = st >= t[n_fit]
        test[k] = (st[keep], s["x"].to_numpy(float)[keep])
    r_kin = _kinematic(v, u, given.wheelbase)
    runs = {"t": t[win].ravel(), "r": r[win].ravel()}
    rows = {}
    for name in MODELS:
        p, conv = {
            "textbook (fitted)": (fitted, "textbook"),
            "paper (eq. 15)": (paper, "paper"),
        }.get(name, (None, ""))
        if p is not None:
            fvy, fr = _window_run(p, conv, win, v, u, r, vy, dt)
        elif name == "kinematic":
            fr = r_kin[win]
            fvy = given.lr * fr
        elif name == "previous":
            fr = np.repeat(r[win[:, :1]], width, axis=1)
            fvy = np.repeat(vy[win[:, :1]], width, axis=1) if vy is not None else fr
        else:
            fr, fvy = np.zeros(win.shape), np.zeros(win.shape)
        row = {}
        for key, grid_pred in (("r", fr), ("v_y", fvy)):
            if key not in pts:
                continue
            row[f"free_rmse_{key}"], row[f"free_corr_{key}"] = _metrics(
                pts[key].at(grid_pred), pts[key].x
            )
            st, sx = test[key]
            if name == "previous":
                step = np.r_[np.nan, sx[:-1]]
                step[np.r_[True, np.diff(st) > 0.5]] = np.nan
            elif name == "zero":
                step = np.zeros_like(sx)
            else:
                step = _step_preds(series, p, conv, st, sx, rate, given, key)
            row[f"step_rmse_{key}"], row[f"step_corr_{key}"] = _metrics(step, sx)
        rows[name] = row
        runs[name] = fr.ravel()
    table = pd.DataFrame.from_dict(rows, orient="index")
    frame = pd.DataFrame(runs)
    frame["window"] = np.repeat(np.arange(win.shape[0]), width)
    return table, frame


def _sentence(table: pd.DataFrame, log: SensedLog, t0: float, t1: float) -> str:
    """Which model beats which on the held-out part, computed from the table."""
    order = table["free_rmse_r"].sort_values(na_position="last")
    best = order.index[0]
    b = order.iloc[0]
    others = [f"{m} {x:.3g}" + (f" ({x / b:.1f}x)" if b > 0 and np.isfinite(x) else "")
              for m, x in order.iloc[1:].items()]  # fmt: skip
    step = table["step_rmse_r"].sort_values(na_position="last")
    return (
        f"On the held-out {t1 - t0:.0f} s ({t0:.0f}-{t1:.0f} s of {', '.join(log.files)}), "
        f"{best} predicts the yaw rate best in free run (RMSE {b:.3g} rad/s, correlation "
        f"{table.loc[best, 'free_corr_r']:.2f}); then {', '.join(others)} rad/s. One step ahead, "
        f"{step.index[0]} is best ({step.iloc[0]:.3g} rad/s) and the previous sample scores "
        f"{table.loc['previous', 'step_rmse_r']:.3g} rad/s."
    )


def format_fit(res: FitResult) -> str:
    """Text of a fit for the CLI: log, problems, parameters, the held-out table, the sentence."""
    lines = [res.log]
    lines += [f"PROBLEM: {p}" for p in res.problems] or ["yaw rate: unit and sign look right "
              f"(gain {res.kinematic_gain:.2f} against v tan(delta)/L)"]  # fmt: skip
    lines.append(
        f"fitted on {res.train_span[0]:.0f}-{res.train_span[1]:.0f} s ({res.nfev} evaluations, "
        f"residual RMS {res.cost:.3g} rad/s): {res.describe_params()}"
    )
    lines.append(f"  delay by cross-correlation alone: {res.delay_xcorr:.3f} s")
    p = res.params
    lines.append(f"  given: m {p.m:g} kg, Iz {p.Iz:g} kg m^2, lf {p.lf:g} m, lr {p.lr:g} m")
    lines.append(
        f"held out {res.test_span[0]:.0f}-{res.test_span[1]:.0f} s, free runs over "
        f"{res.window:g} s windows from the measured state ('previous' holds the window's first "
        "value; one step: each sensor sample from the one before):"
    )
    cols = [c for c in res.table.columns]
    head = f"  {'model':<20}" + "".join(f"{c:>15}" for c in cols)
    lines.append(head)
    for m, row in res.table.iterrows():
        lines.append(f"  {m:<20}" + "".join(f"{row[c]:>15.4g}" for c in cols))
    lines.append(res.sentence)
    return "\n".join(lines)
