"""QCar behaviour model: the linear dynamic bicycle model of the paper, checked.

The paper (section III-B, eq. 15, and the QCar equation of section IV) models the
lateral dynamics of the car as a linear system in the state ``X = [v_y, r]``
(lateral velocity [m/s], yaw rate [rad/s]) driven by the front steering angle
``delta`` [rad], at a given longitudinal speed ``v_x`` [m/s]::

    dX/dt = A(v_x) X + B(v_x) delta

Two conventions are implemented (see :func:`state_space`):

``"paper"``
    Eq. 15 as the paper evaluates it. With :data:`QCAR_PAPER` at ``v_x = 1``
    it reproduces the printed matrices. It is unstable (eigenvalues +0.741 and
    +1.161 1/s): the signs are those of a negative-stiffness sideslip model
    used with positive stiffness, the ``-v_x`` coupling term is missing and the
    inner sign of ``D`` is flipped (the printed 1.1598 needs a plus sign).
``"textbook"``
    Rajamani, *Vehicle Dynamics and Control*, 2nd ed., section 2.3, with axle
    cornering stiffnesses. Stable for positive stiffness and ``v_x > 0``.

The model is singular at ``v_x = 0``; :func:`one_step_ahead` falls back to the
kinematic bicycle model (:func:`kinematic_states`) at low speed. With a
realistic stiffness (:data:`QCAR_PHYSICAL`) the model is stiff, so it is
discretised exactly (zero-order hold, :func:`discretize`), not with forward
Euler.

Only numpy and scipy are used here.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from avpviz import _expm
from avpviz.errors import AVPDataError

__all__ = [
    "CONVENTIONS",
    "METHODS",
    "PARAM_UNITS",
    "QCAR_PAPER",
    "QCAR_PHYSICAL",
    "V_X_SINGULAR",
    "VehicleParams",
    "derivative",
    "discretize",
    "eigenvalues",
    "format_model_report",
    "is_stable",
    "kinematic_states",
    "model_report",
    "YAW_RATE_FACTOR",
    "free_run",
    "one_step_ahead",
    "previous_sample_rmse",
    "zero_rmse",
    "yaw_rate_steps",
    "state_space",
    "steady_state",
]

#: Model conventions accepted by :func:`state_space` and friends.
CONVENTIONS: tuple[str, ...] = ("paper", "textbook")

#: Prediction methods accepted by :func:`one_step_ahead`.
METHODS: tuple[str, ...] = ("zoh", "paper", "euler")

#: Smallest longitudinal speed [m/s] at which the dynamic model is evaluated;
#: below it the matrices (terms in 1/v_x and 1/v_x^2) are treated as singular.
V_X_SINGULAR: float = 1e-3

_UNITS = {
    "m": "kg",
    "Iz": "kg m^2",
    "lf": "m",
    "lr": "m",
    "Cf": "N/rad",
    "Cr": "N/rad",
    "length": "m",
    "width": "m",
    "v_nominal": "m/s",
    "delta_max": "rad",
}

#: Unit of each VehicleParams field (for labels and reports).
PARAM_UNITS: dict[str, str] = _UNITS


@dataclass(frozen=True)
class VehicleParams:
    """Parameters of the linear dynamic bicycle model, SI units.

    Sources of the values used by the presets :data:`QCAR_PAPER` and
    :data:`QCAR_PHYSICAL`:

    - ``m``, ``Iz``, ``lf``, ``lr``, ``length``, ``width``, ``v_nominal``: the
      paper, Table II (2.7 kg, 0.0441 kg m^2, 0.16 m, 0.16 m, 0.39 m, 0.21 m,
      1 m/s). ``lf = lr`` is the paper's assumption (1); Quanser's own QCar
      libraries give a wheelbase of 0.256 m, not 0.32 m. The printed matrices
      imply ``Iz = 0.044145``; Table II's 0.0441 is kept.
    - ``Cf``, ``Cr``: the paper's assumption (2), 1 N/rad (not physical, see
      :data:`QCAR_PHYSICAL` for a realistic value, an assumption).
    - ``delta_max``: Quanser QCar 1 steering command limit, +/-0.5 rad (the
      real AVP logs are clipped there too).

    Parameters
    ----------
    m : float
        Mass [kg].
    Iz : float
        Yaw moment of inertia about the centre of mass [kg m^2].
    lf : float
        Distance from the centre of mass to the front axle [m].
    lr : float
        Distance from the centre of mass to the rear axle [m].
    Cf : float
        Front axle cornering stiffness [N/rad] (both tyres together).
    Cr : float
        Rear axle cornering stiffness [N/rad] (both tyres together).
    length : float, default 0.39
        Body length [m] (drawing only).
    width : float, default 0.21
        Body width [m] (drawing only).
    v_nominal : float, default 1.0
        Nominal longitudinal speed [m/s] at which the paper evaluates the model.
    delta_max : float, default 0.5
        Steering limit [rad], below pi/2.

    Raises
    ------
    AVPDataError
        When a field is not a finite positive number (or ``delta_max`` is not
        below pi/2).
    """

    m: float
    Iz: float
    lf: float
    lr: float
    Cf: float
    Cr: float
    length: float = 0.39
    width: float = 0.21
    v_nominal: float = 1.0
    delta_max: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            unit = _UNITS[f.name]
            ok = isinstance(value, int | float | np.integer | np.floating) and not isinstance(
                value, bool | np.bool_
            )
            if not ok or not math.isfinite(value) or value <= 0:
                raise AVPDataError(
                    f"VehicleParams.{f.name} must be a finite positive number [{unit}], "
                    f"got {value!r}"
                )
            # Plain floats so the dataclass hashes, compares and serialises simply.
            object.__setattr__(self, f.name, float(value))
        if self.delta_max >= math.pi / 2:
            raise AVPDataError(
                f"VehicleParams.delta_max must be below pi/2 rad (tan is infinite there), "
                f"got {self.delta_max!r}"
            )

    @property
    def wheelbase(self) -> float:
        """Wheelbase ``lf + lr`` [m]."""
        return self.lf + self.lr

    def to_dict(self) -> dict[str, float]:
        """Fields and the wheelbase as a JSON-serialisable dict."""
        return {**asdict(self), "wheelbase": self.wheelbase}


#: The paper's QCar (Table II and the two assumptions of section IV: lf = lr,
#: Cf = Cr = 1 N/rad). Reproduces the printed matrices; not physical.
QCAR_PAPER = VehicleParams(m=2.7, Iz=0.0441, lf=0.16, lr=0.16, Cf=1.0, Cr=1.0)

#: The paper's QCar geometry with a realistic axle cornering stiffness,
#: ``Cf = Cr = 65 N/rad`` (an assumption, not a measurement). Reasoning: each
#: axle carries ``m g lr / (lf + lr) = 13.2 N``; small rubber tyres on an indoor
#: floor reach their friction limit (mu ~ 1) at a slip angle of about 0.2 rad,
#: so the linear slope is about ``mu Fz / alpha = 66 N/rad``. The same order
#: follows from the F1TENTH 1:10 car (CommonRoad single-track parameters,
#: mu = 1.0489, normalised stiffness 4.718 / 5.456 1/rad): 65.5 / 75.8 N/rad at
#: the QCar's axle load. Equal front and rear values keep the paper's neutral
#: steer. The model is then stiff (eigenvalues about -44/v_x and -70/v_x 1/s).
#: The simulator uses this preset.
QCAR_PHYSICAL = VehicleParams(m=2.7, Iz=0.0441, lf=0.16, lr=0.16, Cf=65.0, Cr=65.0)


# --------------------------------------------------------------------------- checks


def _check_convention(convention: str) -> None:
    if convention not in CONVENTIONS:
        raise AVPDataError(f"convention must be one of {CONVENTIONS}, got {convention!r}")


def _check_params(params: object) -> None:
    if not isinstance(params, VehicleParams):
        raise AVPDataError(f"params must be a VehicleParams, got {type(params).__name__}")


def _float_array(x: object, name: str) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise AVPDataError(f"{name} must be numeric, got {type(x).__name__}") from None
    return arr


def _check_speed(v_x: np.ndarray) -> None:
    bad = ~(np.isfinite(v_x) & (v_x >= V_X_SINGULAR))
    if np.any(bad):
        idx = np.flatnonzero(bad.ravel())[0]
        where = f" at index {idx}" if v_x.ndim else ""
        raise AVPDataError(
            f"v_x must be finite and at least {V_X_SINGULAR} m/s for the dynamic model "
            f"(singular at zero speed), got {float(v_x.ravel()[idx])!r}{where}; "
            "use kinematic_states at low speed"
        )


# --------------------------------------------------------------------------- model


def _matrices(params: VehicleParams, v_x: np.ndarray, convention: str):
    """A (..., 2, 2) and B (..., 2) for already validated speeds."""
    m, Iz, lf, lr, Cf, Cr = params.m, params.Iz, params.lf, params.lr, params.Cf, params.Cr
    A = np.empty(v_x.shape + (2, 2))
    B = np.empty(v_x.shape + (2,))
    if convention == "paper":
        # Eq. 15 term by term; D with the plus sign the printed 1.1598 needs.
        A[..., 0, 0] = (Cf + Cr) / (m * v_x)
        A[..., 0, 1] = (lf * Cf - lr * Cr) / (m * v_x**2)
        A[..., 1, 0] = (lf * Cf - lr * Cr) / Iz
        A[..., 1, 1] = (lf**2 * Cf + lr**2 * Cr) / (Iz * v_x)
        B[..., 0] = -Cf / (m * v_x)
        B[..., 1] = -lf * Cf / Iz
    else:
        # Rajamani (2nd ed.) section 2.3, with axle (not per-tyre) stiffnesses.
        A[..., 0, 0] = -(Cf + Cr) / (m * v_x)
        A[..., 0, 1] = -v_x - (lf * Cf - lr * Cr) / (m * v_x)
        A[..., 1, 0] = -(lf * Cf - lr * Cr) / (Iz * v_x)
        A[..., 1, 1] = -(lf**2 * Cf + lr**2 * Cr) / (Iz * v_x)
        B[..., 0] = Cf / m
        B[..., 1] = lf * Cf / Iz
    A += 0.0  # -0.0 -> 0.0, for tidy printing
    return A, B


def state_space(
    params: VehicleParams, v_x: float | np.ndarray, convention: str = "textbook"
) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time state-space matrices of the lateral dynamics.

    ``d/dt [v_y, r] = A [v_y, r] + B delta``.

    ``"paper"`` (eq. 15 as evaluated in the paper)::

        A = [[(Cf+Cr)/(m vx),      (lf Cf - lr Cr)/(m vx^2)],
             [(lf Cf - lr Cr)/Iz,  (lf^2 Cf + lr^2 Cr)/(Iz vx)]]
        B = [-Cf/(m vx), -lf Cf/Iz]

    The paper prints ``D`` with a minus inside, which gives 0 for the QCar; the
    printed 1.1598 needs the plus used here. ``-v_x`` coupling is missing and
    all signs are those of a negative-stiffness model, hence unstable.

    ``"textbook"`` (Rajamani, 2nd ed., section 2.3)::

        A = [[-(Cf+Cr)/(m vx),         -vx - (lf Cf - lr Cr)/(m vx)],
             [-(lf Cf - lr Cr)/(Iz vx), -(lf^2 Cf + lr^2 Cr)/(Iz vx)]]
        B = [Cf/m, lf Cf/Iz]

    Parameters
    ----------
    params : VehicleParams
    v_x : float or array_like
        Longitudinal speed [m/s], at least :data:`V_X_SINGULAR`.
    convention : {"textbook", "paper"}

    Returns
    -------
    A : ndarray, shape (2, 2) (or ``v_x.shape + (2, 2)``)
        State matrix; textbook units ``[[1/s, m/s], [1/(m s), 1/s]]`` (the
        paper's B, C and E entries do not have these units, one more sign of
        the beta / v_y mix).
    B : ndarray, shape (2,) (or ``v_x.shape + (2,)``)
        Input vector, textbook units ``[m/s^2/rad, 1/s^2]``.

    Raises
    ------
    AVPDataError
        Unknown convention, or ``v_x`` not finite or below :data:`V_X_SINGULAR`.
    """
    _check_params(params)
    _check_convention(convention)
    vx = _float_array(v_x, "v_x")
    _check_speed(vx)
    return _matrices(params, vx, convention)


def eigenvalues(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of a state matrix [1/s].

    Parameters
    ----------
    A : array_like, shape (n, n)

    Returns
    -------
    ndarray of complex, shape (n,), sorted by real part then imaginary part.
    """
    A = _float_array(A, "A")
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise AVPDataError(f"A must be a square matrix, got shape {A.shape}")
    return np.sort_complex(np.linalg.eigvals(A).astype(complex))


def is_stable(A: np.ndarray) -> bool:
    """True when every eigenvalue of the continuous-time ``A`` has a negative real part."""
    return bool(np.all(eigenvalues(A).real < 0))


def discretize(
    A: np.ndarray, B: np.ndarray, dt: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation.

    ``X[k+1] = Ad X[k] + Bd u[k]`` with ``Ad = exp(A dt)`` and
    ``Bd = int_0^dt exp(A s) ds B``, both read from
    ``expm([[A, B], [0, 0]] dt)`` (valid for singular ``A`` too).

    Parameters
    ----------
    A : array_like, shape (..., n, n)
        Continuous-time state matrix [1/s].
    B : array_like, shape (..., n)
        Continuous-time input vector.
    dt : float or array_like, shape (...)
        Sample time [s], positive.

    Returns
    -------
    Ad : ndarray, shape (..., n, n)
    Bd : ndarray, shape (..., n)

    Raises
    ------
    AVPDataError
        Shapes that do not match, or ``dt`` not finite and positive.
    """
    A = _float_array(A, "A")
    B = _float_array(B, "B")
    dt = _float_array(dt, "dt")
    if A.ndim < 2 or A.shape[-1] != A.shape[-2]:
        raise AVPDataError(f"A must be a (stack of) square matrices, got shape {A.shape}")
    n = A.shape[-1]
    if B.shape[-1:] != (n,):
        raise AVPDataError(f"B must have shape (..., {n}) to match A {A.shape}, got {B.shape}")
    bad = ~(np.isfinite(dt) & (dt > 0))
    if np.any(bad):
        raise AVPDataError(
            f"dt must be finite and positive [s], got {float(dt.ravel()[np.argmax(bad.ravel())])!r}"
        )
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise AVPDataError("A and B must be finite")
    try:
        batch = np.broadcast_shapes(A.shape[:-2], B.shape[:-1], dt.shape)
    except ValueError:
        raise AVPDataError(
            f"A {A.shape}, B {B.shape} and dt {dt.shape} do not broadcast together"
        ) from None
    A_ = np.broadcast_to(A, batch + (n, n)).reshape(-1, n, n)
    B_ = np.broadcast_to(B, batch + (n,)).reshape(-1, n)
    dt_ = np.broadcast_to(dt, batch).reshape(-1)
    Ad, Bd = _expm.zoh(A_, B_, dt_)
    return Ad.reshape(batch + (n, n)), Bd.reshape(batch + (n,))


# --------------------------------------------------------------------------- states


def kinematic_states(
    v_x: float | np.ndarray, delta: float | np.ndarray, params: VehicleParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kinematic bicycle model (no tyre slip): the low-speed / stiff-tyre limit.

    ``beta = atan(lr tan(delta) / (lf + lr))``,
    ``r = v_x tan(delta) / (lf + lr)``, ``v_y = lr r``.

    Finite at any speed, including zero and reverse. Vectorised (broadcasts).

    Parameters
    ----------
    v_x : float or array_like
        Longitudinal speed [m/s].
    delta : float or array_like
        Front steering angle [rad].
    params : VehicleParams

    Returns
    -------
    beta : ndarray
        Sideslip angle at the centre of mass [rad].
    r : ndarray
        Yaw rate [rad/s].
    v_y : ndarray
        Lateral velocity at the centre of mass [m/s].
    """
    _check_params(params)
    v_x = _float_array(v_x, "v_x")
    tan_d = np.tan(_float_array(delta, "delta"))
    L = params.wheelbase
    beta = np.arctan(params.lr * tan_d / L)
    r = v_x * tan_d / L
    v_y = params.lr * r
    return np.broadcast_to(beta, r.shape).copy(), r, v_y


def steady_state(
    params: VehicleParams,
    v_x: float | np.ndarray,
    delta: float | np.ndarray,
    convention: str = "textbook",
) -> tuple[np.ndarray, np.ndarray]:
    """Equilibrium ``X_ss = -A^-1 B delta`` of the linear model.

    For neutral steer (``lf Cf = lr Cr``, as the QCar presets) both conventions
    give ``r_ss = v_x delta / (lf + lr)`` (3.125 delta at 1 m/s for the QCar);
    the lateral velocities differ. For the unstable paper model the equilibrium
    exists but is never reached.

    Parameters
    ----------
    params : VehicleParams
    v_x : float or array_like
        Longitudinal speed [m/s], at least :data:`V_X_SINGULAR`.
    delta : float or array_like
        Steering angle [rad].
    convention : {"textbook", "paper"}

    Returns
    -------
    v_y_ss : ndarray
        Lateral velocity [m/s].
    r_ss : ndarray
        Yaw rate [rad/s].

    Raises
    ------
    AVPDataError
        As :func:`state_space`, or when ``A`` is singular.
    """
    A, B = state_space(params, v_x, convention)
    delta = _float_array(delta, "delta")
    det = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
    if np.any(det == 0):
        raise AVPDataError(f"A is singular for convention {convention!r}: no steady state")
    # Cramer's rule for A X = -B delta.
    vy = -(B[..., 0] * A[..., 1, 1] - B[..., 1] * A[..., 0, 1]) / det
    r = -(A[..., 0, 0] * B[..., 1] - A[..., 1, 0] * B[..., 0]) / det
    return vy * delta, r * delta


def derivative(
    v_y: float | np.ndarray,
    r: float | np.ndarray,
    delta: float | np.ndarray,
    v_x: float | np.ndarray,
    params: VehicleParams,
    convention: str = "paper",
) -> tuple[np.ndarray, np.ndarray]:
    """Right-hand side of eq. 16, ``dX/dt = f_state(X, u) = A(v_x) X + B(v_x) delta``.

    Vectorised: all array arguments broadcast together.

    Parameters
    ----------
    v_y : float or array_like
        Lateral velocity [m/s].
    r : float or array_like
        Yaw rate [rad/s].
    delta : float or array_like
        Steering angle [rad].
    v_x : float or array_like
        Longitudinal speed [m/s], at least :data:`V_X_SINGULAR`.
    params : VehicleParams
    convention : {"paper", "textbook"}

    Returns
    -------
    dv_y : ndarray
        Lateral acceleration d v_y/dt [m/s^2].
    dr : ndarray
        Yaw acceleration dr/dt [rad/s^2].
    """
    A, B = state_space(params, v_x, convention)
    v_y = _float_array(v_y, "v_y")
    r = _float_array(r, "r")
    delta = _float_array(delta, "delta")
    dvy = A[..., 0, 0] * v_y + A[..., 0, 1] * r + B[..., 0] * delta
    dr = A[..., 1, 0] * v_y + A[..., 1, 1] * r + B[..., 1] * delta
    return dvy, dr


# --------------------------------------------------------------------------- estimation


def _column(x: object, name: str, n: int) -> np.ndarray:
    arr = _float_array(x, name)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.ndim != 1 or arr.shape[0] != n:
        raise AVPDataError(
            f"{name} must be a 1-D array of length {n} (as t), got shape {arr.shape}"
        )
    return arr


def _series(t: object, **columns: object) -> tuple[np.ndarray, list[np.ndarray]]:
    """Time ``t`` [s] as a 1-D float array and each column as one of its length (in order)."""
    t = _float_array(t, "t")
    if t.ndim != 1:
        raise AVPDataError(f"t must be a 1-D array, got shape {t.shape}")
    n = t.shape[0]
    return t, [_column(x, name, n) for name, x in columns.items()]


def one_step_ahead(  # long: a 61-line numpydoc docstring (equations, units); the code is 78 lines
    t: np.ndarray,
    v_x: np.ndarray | float,
    v_y: np.ndarray,
    r: np.ndarray,
    delta: np.ndarray,
    params: VehicleParams,
    convention: str | None = None,
    method: str = "zoh",
    run: np.ndarray | None = None,
    v_min: float = 0.1,
) -> tuple[np.ndarray, np.ndarray]:
    """One-step-ahead estimates of ``[v_y, r]`` from the measured log.

    Element ``k+1`` of the result predicts sample ``k+1`` from the measured
    ``(v_y, r, delta, v_x)`` at sample ``k`` with ``dt = t[k+1] - t[k]``
    (causal: nothing after ``k`` but the time stamp ``t[k+1]`` is used).
    Element 0 of each run is NaN.

    Methods (``X = [v_y, r]``, ``u = delta``, ``A, B`` at ``v_x[k]``):

    ``"zoh"``
        Exact discretisation, ``X[k+1] = Ad X[k] + Bd u[k]`` (see :func:`discretize`).
    ``"paper"``
        The paper's literal reading of eq. 16: the derivative is taken as the
        next state, ``X[k+1] = f_state(X[k], u[k]) = A X[k] + B u[k]``
        (``dt`` not used).
    ``"euler"``
        Forward Euler, ``X[k+1] = X[k] + dt f_state(X[k], u[k])``, for comparison
        (unstable for the stiff physical model at coarse ``dt``).

    Where ``v_x[k] < v_min`` (slow, stopped or reversing, where the dynamic
    model is singular or invalid) every method uses the kinematic model
    instead: ``v_y, r = kinematic_states(v_x[k], delta[k])``. NaN inputs give
    NaN estimates.

    Parameters
    ----------
    t : array_like, shape (n,)
        Time [s], strictly increasing within each run.
    v_x : array_like, shape (n,), or float
        Longitudinal speed [m/s]. A scalar (e.g. ``params.v_nominal``) evaluates
        the model at one speed, as the paper's printed matrix does.
    v_y : array_like, shape (n,)
        Measured lateral velocity [m/s].
    r : array_like, shape (n,)
        Measured yaw rate [rad/s].
    delta : array_like, shape (n,)
        Steering angle [rad].
    params : VehicleParams
    convention : {"textbook", "paper"}, optional
        Default ``"paper"`` for ``method="paper"``, ``"textbook"`` otherwise.
    method : {"zoh", "paper", "euler"}
    run : array_like of int, shape (n,), optional
        Contiguous segment ids (e.g. the loader's ``run``); a change of id
        starts a new run. None: one run.
    v_min : float, default 0.1
        Speed [m/s] below which the kinematic model is used, at least
        :data:`V_X_SINGULAR`.

    Returns
    -------
    v_y_hat : ndarray, shape (n,)
        Estimated lateral velocity [m/s].
    r_hat : ndarray, shape (n,)
        Estimated yaw rate [rad/s].

    Raises
    ------
    AVPDataError
        Bad method, convention, ``v_min`` or shapes, or ``t`` not strictly
        increasing within a run.
    """
    _check_params(params)
    if method not in METHODS:
        raise AVPDataError(f"method must be one of {METHODS}, got {method!r}")
    if convention is None:
        convention = "paper" if method == "paper" else "textbook"
    _check_convention(convention)
    try:
        v_min = float(v_min)
    except (TypeError, ValueError):
        raise AVPDataError(f"v_min must be a number [m/s], got {v_min!r}") from None
    if not (math.isfinite(v_min) and v_min >= V_X_SINGULAR):
        raise AVPDataError(f"v_min must be finite and at least {V_X_SINGULAR} m/s, got {v_min!r}")

    t, (v_x, v_y, r, delta) = _series(t, v_x=v_x, v_y=v_y, r=r, delta=delta)
    n = t.shape[0]

    vy_hat = np.full(n, np.nan)
    r_hat = np.full(n, np.nan)
    if n < 2:
        return vy_hat, r_hat

    dt = t[1:] - t[:-1]
    valid = np.ones(n - 1, dtype=bool)
    if run is not None:
        run = np.asarray(run)
        if run.shape != (n,):
            raise AVPDataError(
                f"run must be a 1-D array of length {n} (as t), got shape {run.shape}"
            )
        valid = run[1:] == run[:-1]
    with np.errstate(invalid="ignore"):
        backwards = valid & (dt <= 0)
    if np.any(backwards):
        k = int(np.flatnonzero(backwards)[0])
        raise AVPDataError(
            f"t must increase strictly within a run: t[{k + 1}] = {t[k + 1]!r} "
            f"<= t[{k}] = {t[k]!r}; split the log into runs"
        )
    valid &= np.isfinite(dt)

    # Source sample k for each prediction at k+1.
    vx0, vy0, r0, d0 = v_x[:-1], v_y[:-1], r[:-1], delta[:-1]
    with np.errstate(invalid="ignore"):
        slow = valid & (vx0 < v_min)
        fast = valid & (vx0 >= v_min)
    out_vy = vy_hat[1:]  # views: writing fills the result
    out_r = r_hat[1:]

    if np.any(slow):
        _, r_k, vy_k = kinematic_states(vx0[slow], d0[slow], params)
        out_vy[slow] = vy_k
        out_r[slow] = r_k

    if np.any(fast):
        A, B = _matrices(params, vx0[fast], convention)
        x = np.stack([vy0[fast], r0[fast]], axis=-1)
        u = d0[fast]
        if method == "zoh":
            Ad, Bd = _expm.zoh(A, B, dt[fast])
            pred = np.einsum("nij,nj->ni", Ad, x) + Bd * u[:, None]
        else:
            f = np.einsum("nij,nj->ni", A, x) + B * u[:, None]
            pred = f if method == "paper" else x + dt[fast][:, None] * f
        out_vy[fast] = pred[:, 0]
        out_r[fast] = pred[:, 1]
    return vy_hat, r_hat


def free_run(  # noqa: C901, PLR0915  argument checks plus the per-run loop of the integrator; split the checks out first
    t: np.ndarray,
    v_x: np.ndarray | float,
    delta: np.ndarray,
    params: VehicleParams,
    convention: str = "textbook",
    x0: tuple[float, float] = (0.0, 0.0),
    run: np.ndarray | None = None,
    delay: float = 0.0,
    v_min: float = 0.1,
    x0_per_run: np.ndarray | None = None,
    hold_slow: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The model integrated on its own: ``[v_y, r]`` driven by the logged speed and steering.

    From ``x0`` at the first sample of each run, ``X[k+1] = Ad X[k] + Bd u[k]``
    (exact zero-order hold at ``v_x[k]`` over ``dt = t[k+1] - t[k]``), with
    ``u[k] = delta(t[k] - delay)`` (linear interpolation in the run; the first
    value before its start). No measured ``v_y`` or ``r`` is fed back, so an
    unstable model's growing mode shows, where a one-step estimate from the
    measured state hides it. Where ``v_x[k] < v_min`` the dynamic model is
    singular: the state is held (``hold_slow``, the default, so a growing mode
    carries on when the car drives again) or set to the kinematic model's
    states (``hold_slow=False``).

    Parameters
    ----------
    t : array_like, shape (n,)
        Time [s], strictly increasing within each run.
    v_x : array_like, shape (n,), or float
        Logged longitudinal speed [m/s].
    delta : array_like, shape (n,)
        Logged steering angle [rad].
    params : VehicleParams
    convention : {"textbook", "paper"}
    x0 : (float, float)
        Initial ``(v_y [m/s], r [rad/s])`` of every run (see ``x0_per_run``).
    run : array_like of int, shape (n,), optional
        Contiguous segment ids; each run restarts from its initial state.
    delay : float
        Command delay [s], at least 0: the steering acts ``delay`` seconds late.
    v_min : float
        Speed [m/s] below which the kinematic states are used.
    x0_per_run : array_like, shape (n, 2), optional
        Initial state taken per sample: row ``i`` is used when a run starts at
        ``i`` (e.g. the measured ``[v_y, r]``, so each run starts from its first
        measured state).
    hold_slow : bool
        Below ``v_min``: hold the state (True) or use the kinematic states.

    Returns
    -------
    v_y_free, r_free : ndarray, shape (n,)
        [m/s], [rad/s].

    Raises
    ------
    AVPDataError
        Bad convention, delay, shapes, or ``t`` not increasing within a run.
    """
    _check_params(params)
    _check_convention(convention)
    try:
        delay = float(delay)
    except (TypeError, ValueError):
        raise AVPDataError(f"delay must be a number [s], got {delay!r}") from None
    if not (math.isfinite(delay) and delay >= 0):
        raise AVPDataError(f"delay must be finite and at least 0 s, got {delay!r}")
    t, (v_x, delta) = _series(t, v_x=v_x, delta=delta)
    n = t.shape[0]
    run = np.zeros(n, dtype=np.int64) if run is None else np.asarray(run)
    if run.shape != (n,):
        raise AVPDataError(f"run must be a 1-D array of length {n} (as t), got shape {run.shape}")
    if x0_per_run is not None:
        x0_per_run = np.asarray(x0_per_run, dtype=float)
        if x0_per_run.shape != (n, 2):
            raise AVPDataError(f"x0_per_run must have shape ({n}, 2), got {x0_per_run.shape}")
    vy = np.full(n, np.nan)
    rr = np.full(n, np.nan)
    if n == 0:
        return vy, rr
    same = np.r_[False, run[1:] == run[:-1]]
    dt = np.r_[np.nan, np.diff(t)]
    if np.any(same & ~(dt > 0)):
        k = int(np.flatnonzero(same & ~(dt > 0))[0])
        raise AVPDataError(
            f"t must increase strictly within a run: t[{k}] = {t[k]!r} <= t[{k - 1}] = {t[k - 1]!r}"
        )
    u = delta.copy()
    if delay > 0:
        starts = np.flatnonzero(~same)
        ends = np.r_[starts[1:], n]
        for a, b in zip(starts, ends, strict=True):
            u[a:b] = np.interp(t[a:b] - delay, t[a:b], delta[a:b])
    # Transition matrices of every step at once; the recursion itself is sequential.
    step = np.flatnonzero(same)  # k+1 with k in the same run
    Ad = np.zeros((n, 2, 2))
    Bd = np.zeros((n, 2))
    fast = np.zeros(n, dtype=bool)
    with np.errstate(invalid="ignore"):
        fast[step] = v_x[step - 1] >= v_min
    idx = np.flatnonzero(fast)
    if idx.size:
        A, B = _matrices(params, v_x[idx - 1], convention)
        Ad[idx], Bd[idx] = _expm.zoh(A, B, dt[idx])
    slow = same & ~fast
    kin_vy, kin_r = np.zeros(n), np.zeros(n)
    if np.any(slow):
        _, kin_r[slow], kin_vy[slow] = kinematic_states(
            np.nan_to_num(v_x[slow]), delta[slow], params
        )
    sl = slow.tolist()
    a00, a01, a10, a11 = Ad[:, 0, 0], Ad[:, 0, 1], Ad[:, 1, 0], Ad[:, 1, 1]
    b0, b1 = Bd[:, 0], Bd[:, 1]
    x_a, x_b = float(x0[0]), float(x0[1])
    sm = same.tolist()
    uu = u.tolist()
    out_a = vy.copy()
    out_b = rr.copy()
    for k in range(n):
        if not sm[k]:
            if x0_per_run is not None:
                x_a, x_b = float(x0_per_run[k, 0]), float(x0_per_run[k, 1])
            else:
                x_a, x_b = float(x0[0]), float(x0[1])
        elif sl[k]:
            if hold_slow:
                pass  # the state is held while the car is (almost) at rest
            else:
                x_a, x_b = kin_vy[k], kin_r[k]
        else:
            uk = uu[k - 1]
            x_a, x_b = (
                a00[k] * x_a + a01[k] * x_b + b0[k] * uk,
                a10[k] * x_a + a11[k] * x_b + b1[k] * uk,
            )
        out_a[k], out_b[k] = x_a, x_b
    return out_a, out_b


def previous_sample_rmse(x: np.ndarray, run: np.ndarray | None = None) -> float:
    """RMSE of the baseline that predicts each sample by the previous one (same run) [x's unit]."""
    x = np.asarray(x, dtype=float)
    if x.size < 2:
        return math.nan
    ok = np.isfinite(x[1:]) & np.isfinite(x[:-1])
    if run is not None:
        run = np.asarray(run)
        ok &= run[1:] == run[:-1]
    e = (x[1:] - x[:-1])[ok]
    return float(np.sqrt(np.mean(e**2))) if e.size else math.nan


def zero_rmse(x: np.ndarray) -> float:
    """RMSE of the zero predictor (every sample predicted as 0), i.e. the RMS of ``x`` [x's unit]."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


#: The logged yaw rate is this factor times the step of the logged yaw angle (the real files).
YAW_RATE_FACTOR = 602.41


def yaw_rate_steps(psi: np.ndarray, r: np.ndarray, run: np.ndarray | None = None) -> dict:
    """How far the logged yaw rate is ``602.41 x`` the stepwise difference of the yaw angle.

    Parameters
    ----------
    psi : array_like, shape (n,)
        Logged yaw angle [rad].
    r : array_like, shape (n,)
        Logged yaw rate [rad/s].
    run : array_like of int, shape (n,), optional

    Returns
    -------
    dict
        ``share`` of rows (within runs, finite) where ``r = 602.41 (psi[k] - psi[k-1])``
        within ``1e-4 + 1e-3 |602.41 dpsi|`` [rad/s], ``max_abs_r`` [rad/s] and ``max_step``
        (largest ``|psi[k] - psi[k-1]|`` [rad]).
    """
    psi = np.asarray(psi, dtype=float)
    r = np.asarray(r, dtype=float)
    n = psi.size
    if n < 2 or r.shape != psi.shape:
        return {"share": math.nan, "max_abs_r": math.nan, "max_step": math.nan}
    ok = np.ones(n - 1, dtype=bool) if run is None else np.asarray(run)[1:] == np.asarray(run)[:-1]
    step = np.diff(psi)
    ok &= np.isfinite(step) & np.isfinite(r[1:])
    if not ok.any():
        return {"share": math.nan, "max_abs_r": math.nan, "max_step": math.nan}
    pred = YAW_RATE_FACTOR * step[ok]
    # the files print the yaw angle rounded, hence 1e-4 rad/s (as dataset.derived_findings)
    match = np.abs(r[1:][ok] - pred) <= 1e-4 + 1e-3 * np.abs(pred)
    return {
        "share": float(match.mean()),
        "max_abs_r": float(np.nanmax(np.abs(r[1:][ok]))),
        "max_step": float(np.max(np.abs(step[ok]))),
    }


# --------------------------------------------------------------------------- report


def _mode_time(eig: complex) -> tuple[str, float | None]:
    """Doubling (unstable) or half (stable) time of a mode [s]."""
    re = float(np.real(eig))
    if re == 0:
        return "neutral", None
    return ("doubling" if re > 0 else "half"), math.log(2.0) / abs(re)


def model_report(
    params: VehicleParams = QCAR_PAPER, convention: str = "paper", v_x: float | None = None
) -> dict:
    """Summary of the linear model at one speed, JSON-serialisable.

    The yaw mode is the eigenvalue whose eigenvector has the largest share of
    yaw rate. Its doubling time (unstable) or half time (stable) is
    ``ln 2 / |Re(lambda)|``.

    Parameters
    ----------
    params : VehicleParams, default QCAR_PAPER
    convention : {"paper", "textbook"}, default "paper"
    v_x : float, optional
        Longitudinal speed [m/s]; default ``params.v_nominal``.

    Returns
    -------
    dict
        Keys: ``convention``, ``v_x`` [m/s], ``A``, ``B`` (lists),
        ``eigenvalues`` (list of ``[re, im]`` [1/s]), ``stable``,
        ``yaw_rate_gain`` (``r_ss / delta`` [1/s]), ``lateral_velocity_gain``
        (``v_y_ss / delta`` [m/s/rad]), ``yaw_mode_eigenvalue`` (``[re, im]``),
        ``yaw_mode_time_kind`` ("doubling", "half" or "neutral"),
        ``yaw_mode_doubling_time`` and ``yaw_mode_half_time`` [s] (None when
        not applicable), ``modes`` (per eigenvalue), ``params``, ``units``.
    """
    _check_params(params)
    _check_convention(convention)
    if v_x is None:
        v_x = params.v_nominal
    A, B = state_space(params, v_x, convention)
    vals, vecs = np.linalg.eig(A)
    yaw_share = np.abs(vecs[1, :]) / np.linalg.norm(vecs, axis=0)
    # Ties (complex pairs): prefer the positive imaginary part, then order.
    order = sorted(range(len(vals)), key=lambda i: (-round(yaw_share[i], 12), -vals[i].imag))
    yaw = complex(vals[order[0]])
    kind, time = _mode_time(yaw)
    vy_gain: float | None
    r_gain: float | None
    try:
        gains = steady_state(params, v_x, 1.0, convention)
        vy_gain, r_gain = float(gains[0]), float(gains[1])
    except AVPDataError:
        vy_gain = r_gain = None
    modes = []
    for lam in eigenvalues(A):
        k, tm = _mode_time(lam)
        modes.append({"eigenvalue": [float(lam.real), float(lam.imag)], "kind": k, "time": tm})
    return {
        "convention": convention,
        "v_x": float(v_x),
        "A": A.tolist(),
        "B": B.tolist(),
        "eigenvalues": [[float(e.real), float(e.imag)] for e in eigenvalues(A)],
        "stable": is_stable(A),
        "yaw_rate_gain": r_gain,
        "lateral_velocity_gain": vy_gain,
        "yaw_mode_eigenvalue": [yaw.real, yaw.imag],
        "yaw_mode_time_kind": kind,
        "yaw_mode_doubling_time": time if kind == "doubling" else None,
        "yaw_mode_half_time": time if kind == "half" else None,
        "modes": modes,
        "params": params.to_dict(),
        "units": {
            "v_x": "m/s",
            "eigenvalues": "1/s",
            "yaw_rate_gain": "1/s",
            "lateral_velocity_gain": "m/s/rad",
            "yaw_mode_doubling_time": "s",
            "yaw_mode_half_time": "s",
            **_UNITS,
            "wheelbase": "m",
        },
    }


def _fmt_complex(pair: list[float]) -> str:
    re, im = pair
    return f"{re:+.4f}" if im == 0 else f"{re:+.4f}{im:+.4f}j"


#: The paper's printed yaw-rate row of the QCar matrices at v_x = 1 m/s (A22, B2).
PAPER_PRINTED_YAW_ROW: tuple[float, float] = (1.1598, -3.6244)


def _paper_notes(report: dict) -> list[str]:
    """Where the paper convention's numbers differ from what the paper prints, and why."""
    if report["convention"] != "paper":
        return []
    p = report["params"]
    same = (
        all(p.get(k) == getattr(QCAR_PAPER, k) for k in ("m", "Iz", "lf", "lr", "Cf", "Cr"))
        and report["v_x"] == 1.0
    )
    out = [
        "  D uses lf^2 Cf + lr^2 Cr: eq. 15 prints a minus, which gives D = 0 for lf = lr, "
        "Cf = Cr; the printed 1.1598 needs the plus."
    ]
    if same:
        a22, b2 = report["A"][1][1], report["B"][1]
        iz = p["Iz"] * 0.5 * (a22 / PAPER_PRINTED_YAW_ROW[0] + b2 / PAPER_PRINTED_YAW_ROW[1])
        out.append(
            f"  The paper prints A22 = {PAPER_PRINTED_YAW_ROW[0]}, B2 = {PAPER_PRINTED_YAW_ROW[1]}: "
            f"they follow from Iz = {iz:.6f} kg m^2, not the listed {p['Iz']:g} "
            f"(which gives {a22:.4f}, {b2:.4f})."
        )
    return out


def format_model_report(report: dict) -> str:
    """Human-readable text of a :func:`model_report` dict (for the CLI).

    Parameters
    ----------
    report : dict
        As returned by :func:`model_report`.

    Returns
    -------
    str
        Several lines, no trailing newline.
    """
    try:
        A, B = report["A"], report["B"]
        p = report["params"]
        lines = [
            f"Lateral bicycle model, {report['convention']} convention, v_x = {report['v_x']:g} m/s",
            "  d/dt [v_y, r] = A [v_y, r] + B delta",
            f"  A = [[{A[0][0]: .4f}, {A[0][1]: .4f}],",
            f"       [{A[1][0]: .4f}, {A[1][1]: .4f}]]",
            f"  B = [{B[0]: .4f}, {B[1]: .4f}]",
            "  eigenvalues [1/s]: " + ", ".join(_fmt_complex(e) for e in report["eigenvalues"]),
            f"  stable: {'yes' if report['stable'] else 'NO (grows open loop)'}",
        ]
        gain = report["yaw_rate_gain"]
        lines.append(
            "  steady-state yaw-rate gain r_ss/delta: "
            + ("none (singular A)" if gain is None else f"{gain:.4f} 1/s")
        )
        vgain = report["lateral_velocity_gain"]
        if vgain is not None:
            lines.append(f"  steady-state lateral-velocity gain v_y_ss/delta: {vgain:.4f} m/s/rad")
        kind = report["yaw_mode_time_kind"]
        time = report["yaw_mode_doubling_time"] or report["yaw_mode_half_time"]
        yaw = _fmt_complex(report["yaw_mode_eigenvalue"])
        if kind == "neutral":
            lines.append(f"  yaw mode {yaw} 1/s: neutral (neither grows nor decays)")
        else:
            lines.append(f"  yaw mode {yaw} 1/s: {kind} time {time:.3f} s")
        lines.append(
            f"  params: m {p['m']:g} kg, Iz {p['Iz']:g} kg m^2, lf {p['lf']:g} m, "
            f"lr {p['lr']:g} m, Cf {p['Cf']:g} N/rad, Cr {p['Cr']:g} N/rad"
        )
        lines += _paper_notes(report)
    except (KeyError, IndexError, TypeError) as exc:
        raise AVPDataError(f"not a model report: missing or bad entry {exc}") from None
    return "\n".join(lines)
