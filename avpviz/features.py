"""Feature sets for the classifiers: the paper's columns and physics-based temporal features.

Three named recipes (:data:`FEATURE_SETS`):

``"paper"``
    The Table I columns as the paper fed them to its classifiers: everything but
    the timestamp. ``ArmDisarm`` is kept behind a visible switch
    (``include_armed``): in the AVP-Dataset the parked attack subset is the only
    one with the car disarmed, so the flag alone gives a subset away. Empty
    obstacle distances (NaN) are filled with 0, the value the depth camera
    writes when it has no reading. One sample at a time: no look-back.
``"physics"``
    The "temporal features extracted from the behaviour model" that the paper
    describes but does not specify, built here from the vehicle model and the
    sensors' physics, over short trailing windows (causal):

    - one-step-ahead residuals of ``v_y`` and ``r`` against the dynamic bicycle
      model (:func:`avpviz.vehicle.one_step_ahead`), and their windowed RMS;
    - consistency of the depth reading with ego motion: a static obstacle's
      distance must shrink by the distance driven,
      ``d(t) - d(t - W) + integral(v dt) = 0``; a blinded camera's readings
      do not follow (they drop to 0, vanish or jump);
    - how often the depth reading switches between valid and empty (flicker)
      and the share of valid readings in the window;
    - throttle-to-speed consistency: the windowed acceleration beside the
      windowed throttle, and the speed-command tracking error.
``"all"``
    Both, side by side.

Every windowed feature at sample ``k`` uses samples ``k - W + 1 .. k`` of the
same run only (fewer at the start of a run): features are causal and never
cross run boundaries. :attr:`Features.window` is the longest look-back, which
blocked cross-validation uses as its gap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from avpviz import vehicle
from avpviz._utils import run_starts
from avpviz.dataset import segment_runs
from avpviz.errors import AVPDataError

__all__ = [
    "DROP_PRESETS",
    "FEATURE_SETS",
    "PAPER_COLUMNS",
    "STANDING_CAR_COLUMNS",
    "parse_drop_columns",
    "WINDOWS",
    "Features",
    "build_features",
    "describe_feature_set",
]

#: Names of the feature recipes accepted by :func:`build_features`.
FEATURE_SETS: tuple[str, ...] = ("paper", "physics", "all")

#: The paper's Table I columns without the timestamp, in table order.
PAPER_COLUMNS: tuple[str, ...] = (
    "armed",
    "v_des",
    "v_x",
    "v_y",
    "v",
    "d_obs",
    "delta",
    "psi",
    "r",
    "throttle",
)

#: Trailing windows of the physics features [samples]: about 0.1 s and 0.5 s at
#: the logs' 600 Hz (10 and 50 depth-camera frames).
WINDOWS: tuple[int, int] = (60, 300)

_PHYSICS_COLUMNS = ("t", "v_x", "v_y", "v", "d_obs", "delta", "r", "throttle", "v_cmd")

#: "What gives a standing car away": the paper columns that are 0 (or exactly constant) when
#: the car is parked and disarmed, whatever the camera sees: ArmDisarm, the speeds, the
#: throttle and the yaw angle.
STANDING_CAR_COLUMNS: tuple[str, ...] = ("armed", "v_des", "v_x", "v_y", "v", "psi", "throttle")

#: Named sets of columns to drop (``--drop-columns standing-car``).
DROP_PRESETS: dict[str, tuple[str, ...]] = {"standing-car": STANDING_CAR_COLUMNS}


def parse_drop_columns(columns) -> tuple[str, ...]:
    """Canonical names of the paper columns to drop, in table order.

    Parameters
    ----------
    columns : str or iterable of str
        Comma-separated or listed names: canonical (``v_x``), the real file's
        header with or without unit (``LongitudinalSpeed``), the paper's Table I
        name, or a preset of :data:`DROP_PRESETS` (``standing-car``). Empty: none.

    Raises
    ------
    AVPDataError
        A name that is not one of the paper columns, or every column dropped.
    """
    from avpviz.schema import canonical_name

    items = columns.split(",") if isinstance(columns, str) else list(columns or ())
    out: set[str] = set()
    for raw in items:
        name = str(raw).strip()
        if not name:
            continue
        if name in DROP_PRESETS:
            out.update(DROP_PRESETS[name])
            continue
        canon = name if name in PAPER_COLUMNS else canonical_name(name)
        if canon not in PAPER_COLUMNS:
            raise AVPDataError(
                f"cannot drop '{name}': not one of the paper columns (ArmDisarm, DesiredSpeed, "
                "LongitudinalSpeed, LateralSpeed, MeasuredSpeed, ObstacleDistance, Steering, "
                f"YawAngle, YawRate, Throttle) or a preset ({', '.join(DROP_PRESETS)})",
                "features",
            )
        out.add(str(canon))
    if out == set(PAPER_COLUMNS):
        raise AVPDataError(
            "cannot drop every column: nothing would be left to learn from", "features"
        )
    return tuple(c for c in PAPER_COLUMNS if c in out)


_DESCRIPTIONS = {
    "paper": (
        "The paper's Table I columns, one sample at a time: desired, longitudinal, lateral and "
        "measured speed, obstacle distance (empty readings as 0), steering, yaw angle, yaw rate, "
        "throttle, and the Arm/Disarm flag unless switched off (it alone tells the parked attack "
        "subset apart). The timestamp is left out, as in the paper. No look-back, so nearby "
        "samples at 600 Hz are near copies of each other."
    ),
    "physics": (
        "Temporal features from the behaviour model, over trailing windows of about 0.1 s and "
        "0.5 s within a run (causal): one-step-ahead residuals of lateral velocity and yaw rate "
        "against the dynamic bicycle model and their RMS; whether the depth reading shrinks by "
        "the distance driven, as a static obstacle's must (a blinded camera's does not); the "
        "share of valid depth readings and how often they flicker; acceleration beside throttle "
        "and the speed-tracking error; and the speed itself for context."
    ),
    "all": "The paper's columns and the physics features side by side.",
}


@dataclass(frozen=True)
class Features:
    """A feature matrix with its column names.

    Attributes
    ----------
    X : numpy.ndarray, shape (n, p)
        Features (float32), finite.
    names : list of str
        Column names, ``p`` of them.
    window : int
        Longest look-back of any feature [samples] (0: one sample at a time).
        Blocked cross-validation leaves this many samples out at block edges.
    vehicle : str
        Which vehicle parameters the model residuals use (a preset or a fit;
        empty when no physics feature is built).
    """

    X: np.ndarray
    names: list[str]
    window: int
    vehicle: str = ""

    @property
    def shape(self) -> tuple[int, int]:
        """``(n, p)``."""
        return self.X.shape

    def frame(self) -> pd.DataFrame:
        """The features as a DataFrame (for display)."""
        return pd.DataFrame(self.X, columns=self.names)


def describe_feature_set(name: str) -> str:
    """One paragraph describing a feature set (for the UI).

    Parameters
    ----------
    name : {"paper", "physics", "all"}

    Returns
    -------
    str
    """
    _check_set(name)
    return _DESCRIPTIONS[name]


def _check_set(name: str) -> None:
    if name not in FEATURE_SETS:
        raise AVPDataError(f"feature set must be one of {', '.join(FEATURE_SETS)}, not {name!r}")


# --------------------------------------------------------------------------- rolling helpers


def _window_lo(starts: np.ndarray, window: int) -> np.ndarray:
    """First index of the trailing window ``[k - W + 1, k]`` clipped to the run."""
    return np.maximum(np.arange(starts.size) - window + 1, starts)


def _rolling_mean(x: np.ndarray, lo: np.ndarray) -> np.ndarray:
    """Trailing mean of ``x[lo[k] .. k]`` (cumulative sums, O(n))."""
    c = np.concatenate([[0.0], np.cumsum(x, dtype=float)])
    k = np.arange(x.size)
    return (c[k + 1] - c[lo]) / (k + 1 - lo)


def _lagged(x: np.ndarray, starts: np.ndarray, lag: int) -> np.ndarray:
    """``x[k - lag]``, or the run's first sample when the run is shorter."""
    return x[np.maximum(np.arange(x.size) - lag, starts)]


def _ffill(x: np.ndarray, valid: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Last valid value within the run (and whether there is one yet)."""
    idx = np.where(valid, np.arange(x.size), -1)
    last = np.maximum.accumulate(idx)
    seen = last >= starts
    return np.where(seen, x[np.maximum(last, 0)], 0.0), seen


# --------------------------------------------------------------------------- recipes


def _column(frame: pd.DataFrame, name: str) -> np.ndarray:
    try:
        return frame[name].to_numpy(dtype=float)
    except (TypeError, ValueError):
        raise AVPDataError(f"column '{name}' must be numeric", "features") from None


def _paper(
    frame: pd.DataFrame, include_armed: bool, drop: tuple[str, ...] = ()
) -> tuple[list[np.ndarray], list[str]]:
    cols = [c for c in PAPER_COLUMNS if (include_armed or c != "armed") and c not in drop]
    out = []
    for c in cols:
        x = _column(frame, c)
        # Empty readings (NaN) only occur in the obstacle distance; 0 is the
        # camera's own "no reading" value.
        out.append(np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0))
    return out, cols


def _physics(
    frame: pd.DataFrame,
    run: np.ndarray,
    params: vehicle.VehicleParams,
    windows: tuple[int, int],
) -> tuple[list[np.ndarray], list[str]]:
    t = _column(frame, "t")
    v_x = _column(frame, "v_x")
    v_y = _column(frame, "v_y")
    v = _column(frame, "v")
    d = _column(frame, "d_obs")
    delta = _column(frame, "delta")
    r = _column(frame, "r")
    throttle = np.nan_to_num(_column(frame, "throttle"))
    v_cmd = _column(frame, "v_cmd") if "v_cmd" in frame else v_x.copy()
    n = t.size
    starts = run_starts(run)
    short, long = windows

    # One-step-ahead residuals against the textbook model (stable, exact ZOH).
    vy_hat, r_hat = vehicle.one_step_ahead(
        t, np.nan_to_num(v_x), np.nan_to_num(v_y), np.nan_to_num(r), np.nan_to_num(delta),
        params, convention="textbook", method="zoh", run=run,
    )  # fmt: skip
    res_vy = np.nan_to_num(v_y - vy_hat)  # NaN at run starts -> 0
    res_r = np.nan_to_num(r - r_hat)

    # Step lengths within runs [s] and distance driven [m] (cumulative, per run).
    dt = np.zeros(n)
    dt[1:] = np.diff(t)
    dt[starts == np.arange(n)] = 0.0
    speed = np.nan_to_num(v)
    driven = np.cumsum(speed * dt)

    valid = np.isfinite(d) & (d > 0)
    d_ff, seen = _ffill(np.nan_to_num(d), valid, starts)
    switch = np.zeros(n)
    switch[1:] = valid[1:] != valid[:-1]
    switch[starts == np.arange(n)] = 0.0
    step = np.zeros(n)
    step[1:] = np.diff(d_ff) + speed[1:] * dt[1:]  # 0 for a static obstacle
    step[starts == np.arange(n)] = 0.0
    step[~seen] = 0.0

    cols: list[np.ndarray] = [np.nan_to_num(v_x), res_vy, res_r]
    names = ["v_x", "res_v_y", "res_r"]
    for w in (short, long):
        lo = _window_lo(starts, w)
        cols += [
            np.sqrt(_rolling_mean(res_vy**2, lo)),
            np.sqrt(_rolling_mean(res_r**2, lo)),
            _rolling_mean(valid.astype(float), lo),
            _rolling_mean(switch, lo) * w,  # valid<->empty switches in the window
            _rolling_mean(np.abs(step), lo),
        ]
        names += [
            f"rms_res_v_y_{w}",
            f"rms_res_r_{w}",
            f"d_valid_share_{w}",
            f"d_flicker_{w}",
            f"d_jump_{w}",
        ]
    # Depth change over the long window against the distance driven; only
    # where a reading existed at both ends (else 0 with an indicator).
    d_then = _lagged(d_ff, starts, long)
    seen_then = _lagged(seen, starts, long)
    both = seen & seen_then
    motion = np.where(both, (d_ff - d_then) + (driven - _lagged(driven, starts, long)), 0.0)
    cols += [motion, both.astype(float)]
    names += [f"d_motion_res_{long}", f"d_motion_known_{long}"]

    lo = _window_lo(starts, short)
    elapsed = t - _lagged(t, starts, short)
    dv = speed - _lagged(speed, starts, short)
    accel = np.divide(dv, elapsed, out=np.zeros(n), where=elapsed > 0)
    cols += [
        accel,
        _rolling_mean(throttle, lo),
        _rolling_mean(np.nan_to_num(v_cmd) - speed, _window_lo(starts, long)),
    ]
    names += [f"accel_{short}", f"throttle_mean_{short}", f"v_track_err_{long}"]
    return cols, names


def _vehicle(params) -> tuple[vehicle.VehicleParams, str]:
    """The parameters to use and a sentence saying which they are."""
    if params is None:
        return vehicle.QCAR_PHYSICAL, "preset QCAR_PHYSICAL (Cf = Cr = 65 N/rad, an assumption)"
    if isinstance(params, vehicle.VehicleParams):
        for name in ("QCAR_PHYSICAL", "QCAR_PAPER"):
            if params == getattr(vehicle, name):
                return params, f"preset {name} (Cf {params.Cf:g}, Cr {params.Cr:g} N/rad)"
        return params, f"given parameters (Cf {params.Cf:g}, Cr {params.Cr:g} N/rad)"
    from avpviz.fit import FitResult  # only when a fit is passed (scipy.optimize)

    if isinstance(params, FitResult):
        p = params.params
        return p, (
            f"fitted on a sensed log (Cf {p.Cf:.1f} +/- {params.stderr['Cf']:.1f}, "
            f"Cr {p.Cr:.1f} +/- {params.stderr['Cr']:.1f} N/rad; {params.log.split(':')[0]}); "
            f"its delay ({params.delay:.3f} s) and steering offset are not applied"
        )
    raise AVPDataError(
        f"params must be a VehicleParams or a fit result, got {type(params).__name__}", "features"
    )


def build_features(
    frame: pd.DataFrame,
    feature_set: str = "paper",
    include_armed: bool = True,
    params=None,
    windows: tuple[int, int] = WINDOWS,
    drop_columns=(),
) -> Features:
    """Build a feature matrix from a log.

    Parameters
    ----------
    frame : pandas.DataFrame
        Canonical columns (:func:`avpviz.dataset.read_log` or
        :meth:`avpviz.dataset.Dataset.frame`), time-ordered within each
        ``run``. Without a ``run`` column the runs are found from the
        timestamps (:func:`avpviz.dataset.segment_runs`).
    feature_set : {"paper", "physics", "all"}
        Recipe, see the module docstring.
    include_armed : bool, default True
        Keep the ``ArmDisarm`` flag in the paper columns.
    params : VehicleParams or avpviz.fit.FitResult, optional
        Vehicle for the model residuals (default :data:`avpviz.vehicle.QCAR_PHYSICAL`,
        the stable textbook model with realistic tyre stiffness); a fit's
        parameters (:func:`avpviz.fit.fit_sensed`) may be given instead.
        :attr:`Features.vehicle` says which were used.
    windows : (int, int)
        Short and long trailing windows [samples], ``1 <= short <= long``.
    drop_columns : str or iterable of str
        Paper columns left out (:func:`parse_drop_columns`: names or a preset).
        With the physics features a column they are computed from cannot be
        dropped (they would still carry it).

    Returns
    -------
    Features
        ``X`` float32 (n, p), finite; ``window`` is 0 for ``"paper"`` and the
        long window otherwise.

    Raises
    ------
    AVPDataError
        Unknown feature set, missing columns, bad windows or an empty frame.
    """
    _check_set(feature_set)
    if not isinstance(frame, pd.DataFrame):
        raise AVPDataError(f"features need a DataFrame, got {type(frame).__name__}", "features")
    if len(frame) == 0:
        raise AVPDataError("cannot build features from an empty frame", "features")
    try:
        short, long = (int(w) for w in windows)
    except (TypeError, ValueError):
        raise AVPDataError(
            f"windows must be two sample counts, got {windows!r}", "features"
        ) from None
    if not 1 <= short <= long:
        raise AVPDataError(f"windows must satisfy 1 <= short <= long, got {windows!r}", "features")
    params, source = _vehicle(params)
    drop = parse_drop_columns(drop_columns)
    if feature_set in ("physics", "all"):
        used = [c for c in drop if c in _PHYSICS_COLUMNS]
        if used:
            raise AVPDataError(
                f"the {feature_set} features are computed from {', '.join(used)}: drop those "
                "columns with the paper features only",
                "features",
            )
    needed: list[str] = []
    if feature_set in ("paper", "all"):
        needed += [c for c in PAPER_COLUMNS if (include_armed or c != "armed") and c not in drop]
    if feature_set in ("physics", "all"):
        needed += [c for c in _PHYSICS_COLUMNS if c != "v_cmd"]
    missing = sorted({c for c in needed if c not in frame.columns})
    if missing:
        raise AVPDataError(
            f"missing columns for the '{feature_set}' features: {', '.join(missing)}", "features"
        )

    if "run" in frame:
        run = frame["run"].to_numpy()
    else:
        run = segment_runs(frame["t"].to_numpy(float))
    cols: list[np.ndarray] = []
    names: list[str] = []
    window = 0
    if feature_set in ("paper", "all"):
        c, nm = _paper(frame, include_armed, drop)
        cols += c
        names += nm
    if feature_set in ("physics", "all"):
        c, nm = _physics(frame, run, params, (short, long))
        if feature_set == "all":  # v_x is already among the paper columns
            c, nm = c[1:], nm[1:]
        cols += c
        names += nm
        window = long
    X = np.column_stack(cols).astype(np.float32)
    # Guard against overflow to inf in float32 (yaw-rate spikes of the released files are
    # hundreds of rad/s, far from the float32 range, but uploaded files may hold anything).
    np.nan_to_num(X, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
    uses_model = feature_set in ("physics", "all")
    return Features(X=X, names=names, window=window, vehicle=source if uses_model else "")
