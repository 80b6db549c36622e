"""Behaviour of the QCar lateral bicycle model (avpviz.vehicle)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from avpviz import vehicle
from avpviz.errors import AVPDataError
from avpviz.vehicle import (
    CONVENTIONS,
    METHODS,
    QCAR_PAPER,
    QCAR_PHYSICAL,
    V_X_SINGULAR,
    VehicleParams,
    derivative,
    discretize,
    eigenvalues,
    format_model_report,
    is_stable,
    kinematic_states,
    model_report,
    one_step_ahead,
    state_space,
    steady_state,
)

# Printed in the paper, section IV (the QCar state-space equation).
PAPER_A = np.array([[0.7407, 0.0], [0.0, 1.1598]])
PAPER_B = np.array([-0.3703, -3.6244])
# Rajamani 2.3 for the same numbers (bicycle-model note).
TEXTBOOK_A = np.array([[-0.7407, -1.0], [0.0, -1.1610]])
TEXTBOOK_B = np.array([0.3704, 3.6281])

# Not neutral steer, so the coupling terms are non-zero.
ASYMMETRIC = VehicleParams(m=2.7, Iz=0.0441, lf=0.12, lr=0.20, Cf=50.0, Cr=80.0)
PRESETS = [QCAR_PAPER, QCAR_PHYSICAL, ASYMMETRIC]


def _log(n: int, seed: int, v_lo: float = 0.3, v_hi: float = 1.8):
    """A synthetic log with the real files' sampling steps."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.choice([0.0010, 0.0016, 0.0017, 0.0020], size=n))
    v_x = rng.uniform(v_lo, v_hi, size=n)
    v_y = rng.normal(0.0, 0.1, size=n)
    r = rng.normal(0.0, 1.0, size=n)
    delta = rng.uniform(-0.5, 0.5, size=n)
    return t, v_x, v_y, r, delta


# --------------------------------------------------------------------------- parameters


def test_presets_share_geometry_and_differ_in_stiffness():
    for name in ("m", "Iz", "lf", "lr", "length", "width", "v_nominal", "delta_max"):
        assert getattr(QCAR_PHYSICAL, name) == getattr(QCAR_PAPER, name)
    assert QCAR_PAPER.Cf == QCAR_PAPER.Cr == 1.0
    # "tens of N/rad" for a 2.7 kg car.
    assert 10.0 <= QCAR_PHYSICAL.Cf <= 200.0
    assert QCAR_PAPER.wheelbase == pytest.approx(QCAR_PAPER.lf + QCAR_PAPER.lr)


def test_params_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        QCAR_PAPER.m = 3.0  # type: ignore[misc]


FIELDS = [f.name for f in dataclasses.fields(VehicleParams)]


@pytest.mark.parametrize("field", FIELDS)
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "2.7", None, True])
def test_params_validation_names_field_and_value(field, bad):
    kwargs = {f: getattr(QCAR_PAPER, f) for f in FIELDS}
    kwargs[field] = bad
    with pytest.raises(AVPDataError, match=rf"VehicleParams\.{field} must be a finite positive"):
        VehicleParams(**kwargs)


def test_params_validation_message_shows_value():
    with pytest.raises(AVPDataError, match=r"VehicleParams\.Iz .*\[kg m\^2\], got -0\.5$"):
        dataclasses.replace(QCAR_PAPER, Iz=-0.5)


def test_delta_max_below_right_angle():
    with pytest.raises(AVPDataError, match=r"VehicleParams\.delta_max must be below pi/2"):
        dataclasses.replace(QCAR_PAPER, delta_max=2.0)


def test_numpy_scalars_accepted_as_floats():
    p = dataclasses.replace(QCAR_PAPER, m=np.float32(2.5), Iz=np.int64(1))
    assert type(p.m) is float and type(p.Iz) is float


# --------------------------------------------------------------------------- state space


def test_paper_convention_reproduces_printed_matrices():
    A, B = state_space(QCAR_PAPER, 1.0, "paper")
    np.testing.assert_allclose(A, PAPER_A, atol=0.005)
    np.testing.assert_allclose(B, PAPER_B, atol=0.005)


def test_printed_numbers_imply_slightly_larger_inertia():
    # The bicycle-model note: the printed 1.1598 and -3.6244 both imply Iz = 0.044145.
    A, B = state_space(dataclasses.replace(QCAR_PAPER, Iz=0.044145), 1.0, "paper")
    assert A[1, 1] == pytest.approx(PAPER_A[1, 1], abs=1e-4)
    assert B[1] == pytest.approx(PAPER_B[1], abs=1e-4)


def test_textbook_convention_numbers():
    A, B = state_space(QCAR_PAPER, 1.0, "textbook")
    np.testing.assert_allclose(A, TEXTBOOK_A, atol=5e-4)
    np.testing.assert_allclose(B, TEXTBOOK_B, atol=5e-4)


def test_default_convention_is_textbook():
    for got, want in zip(
        state_space(QCAR_PAPER, 1.0), state_space(QCAR_PAPER, 1.0, "textbook"), strict=True
    ):
        np.testing.assert_array_equal(got, want)


def test_paper_eigenvalues_positive_textbook_negative():
    eig_p = eigenvalues(state_space(QCAR_PAPER, 1.0, "paper")[0])
    np.testing.assert_allclose(eig_p.real, [0.741, 1.161], atol=1e-3)
    np.testing.assert_allclose(eig_p.imag, 0.0)
    eig_t = eigenvalues(state_space(QCAR_PAPER, 1.0, "textbook")[0])
    np.testing.assert_allclose(eig_t.real, [-1.161, -0.741], atol=1e-3)


@pytest.mark.parametrize("params", PRESETS)
@pytest.mark.parametrize("v_x", [0.05, 0.3, 1.0, 1.8, 10.0])
def test_paper_model_unstable_textbook_stable(params, v_x):
    assert not is_stable(state_space(params, v_x, "paper")[0])
    assert is_stable(state_space(params, v_x, "textbook")[0])


def test_state_space_vectorised_over_speed():
    v = np.array([0.2, 1.0, 1.7])
    for convention in CONVENTIONS:
        A, B = state_space(ASYMMETRIC, v, convention)
        assert A.shape == (3, 2, 2) and B.shape == (3, 2)
        for i, vi in enumerate(v):
            A1, B1 = state_space(ASYMMETRIC, vi, convention)
            np.testing.assert_allclose(A[i], A1, rtol=1e-15)
            np.testing.assert_allclose(B[i], B1, rtol=1e-15)


@pytest.mark.parametrize("v_x", [0.0, -1.0, 1e-9, V_X_SINGULAR / 2, math.nan, math.inf])
def test_state_space_rejects_singular_speed(v_x):
    with pytest.raises(
        AVPDataError, match=r"v_x must be finite and at least .*\(singular at zero speed\), got "
    ):
        state_space(QCAR_PAPER, v_x)


def test_state_space_names_bad_index_in_array():
    with pytest.raises(AVPDataError, match=r"at index 2"):
        state_space(QCAR_PAPER, [1.0, 0.5, 0.0])


@pytest.mark.parametrize("func", [state_space, steady_state, model_report])
def test_unknown_convention(func):
    args = (QCAR_PAPER, 1.0, 0.1) if func is steady_state else (QCAR_PAPER, 1.0)
    with pytest.raises(AVPDataError, match=r"convention must be one of \('paper', 'textbook'\)"):
        if func is model_report:
            func(QCAR_PAPER, "rajamani")
        else:
            func(*args, convention="rajamani")


def test_params_type_checked():
    with pytest.raises(AVPDataError, match=r"params must be a VehicleParams, got dict"):
        state_space({"m": 2.7}, 1.0)


def test_eigenvalues_needs_square_matrix():
    with pytest.raises(AVPDataError, match=r"A must be a square matrix"):
        eigenvalues(np.ones((2, 3)))


# --------------------------------------------------------------------------- steady state


@pytest.mark.parametrize("params", PRESETS)
@pytest.mark.parametrize("convention", CONVENTIONS)
@pytest.mark.parametrize("v_x", [0.2, 1.0, 1.7])
def test_steady_state_is_an_equilibrium(params, convention, v_x):
    delta = 0.2
    vy, r = steady_state(params, v_x, delta, convention)
    dvy, dr = derivative(vy, r, delta, v_x, params, convention)
    A, B = state_space(params, v_x, convention)
    scale = np.abs(A) @ np.abs([vy, r]) + np.abs(B * delta)  # size of the cancelling terms
    np.testing.assert_array_less(np.abs([dvy, dr]), 1e-12 * scale)


@pytest.mark.parametrize("params", [QCAR_PAPER, QCAR_PHYSICAL])
@pytest.mark.parametrize("v_x", [0.2, 1.0, 1.7])
def test_neutral_steer_yaw_rate_same_in_both_conventions(params, v_x):
    delta = np.array([-0.3, 0.01, 0.4])
    r_paper = steady_state(params, v_x, delta, "paper")[1]
    r_text = steady_state(params, v_x, delta, "textbook")[1]
    np.testing.assert_allclose(r_paper, r_text, rtol=1e-12)
    # Neutral steer: r_ss = v_x delta / wheelbase (3.125 delta at QCAR_PAPER, 1 m/s).
    np.testing.assert_allclose(r_text, v_x * delta / params.wheelbase, rtol=1e-12)


def test_qcar_paper_yaw_rate_gain_at_nominal_speed():
    for convention in CONVENTIONS:
        assert steady_state(QCAR_PAPER, 1.0, 1.0, convention)[1] == pytest.approx(3.125)


def test_steady_state_lateral_velocity_tells_conventions_apart():
    # What the yaw-rate check hides: the lateral velocities differ (even in sign here).
    vy_p = steady_state(QCAR_PAPER, 1.0, 0.1, "paper")[0]
    vy_t = steady_state(QCAR_PAPER, 1.0, 0.1, "textbook")[0]
    assert vy_p * vy_t < 0


def test_kinematic_limit_of_textbook_steady_state():
    v_x, delta = 1.2, 0.01
    _, r_kin, vy_kin = kinematic_states(v_x, delta, ASYMMETRIC)
    errors = []
    for scale in (1.0, 1e2, 1e4, 1e6):
        p = dataclasses.replace(ASYMMETRIC, Cf=ASYMMETRIC.Cf * scale, Cr=ASYMMETRIC.Cr * scale)
        vy, r = steady_state(p, v_x, delta, "textbook")
        errors.append(max(abs(vy - vy_kin) / abs(vy_kin), abs(r - r_kin) / abs(r_kin)))
    assert all(b < a for a, b in zip(errors, errors[1:], strict=False))
    # What is left is the tan(delta) ~ delta linearisation, O(delta^2).
    assert errors[-1] < 1e-3


# --------------------------------------------------------------------------- kinematic


def test_kinematic_states_relations_and_vectorised():
    v_x = np.array([[0.0], [0.5], [-0.2]])
    delta = np.array([-0.5, 0.0, 0.3])
    beta, r, vy = kinematic_states(v_x, delta, QCAR_PHYSICAL)
    assert beta.shape == r.shape == vy.shape == (3, 3)
    np.testing.assert_allclose(vy, QCAR_PHYSICAL.lr * r)
    np.testing.assert_allclose(np.tan(beta) * v_x, vy, atol=1e-15)
    np.testing.assert_array_equal(r[0], 0.0)
    assert np.all(np.sign(r[1]) == np.sign(delta))


# --------------------------------------------------------------------------- discretisation


def _augmented_expm(A, B, dt):
    M = np.zeros((3, 3))
    M[:2, :2] = A * dt
    M[:2, 2] = B * dt
    E = scipy.linalg.expm(M)
    return E[:2, :2], E[:2, 2]


@pytest.mark.parametrize("params", PRESETS)
@pytest.mark.parametrize("convention", CONVENTIONS)
@pytest.mark.parametrize("v_x", [0.1, 1.0])
@pytest.mark.parametrize("dt", [0.001, 0.0017, 0.05])
def test_discretize_matches_scipy_expm(params, convention, v_x, dt):
    A, B = state_space(params, v_x, convention)
    Ad, Bd = discretize(A, B, dt)
    Ad_ref, Bd_ref = _augmented_expm(A, B, dt)
    scale = max(1.0, np.abs(Ad_ref).max(), np.abs(Bd_ref).max())
    np.testing.assert_allclose(Ad, Ad_ref, atol=1e-12 * scale, rtol=1e-10)
    np.testing.assert_allclose(Bd, Bd_ref, atol=1e-12 * scale, rtol=1e-10)


@pytest.mark.parametrize("params", PRESETS)
@pytest.mark.parametrize("dt", [20.0, 200.0])
def test_discretize_long_step_reaches_steady_state(params, dt):
    # A log gap of many time constants: the stable model forgets its state.
    A, B = state_space(params, 0.5, "textbook")
    Ad, Bd = discretize(A, B, dt)
    Ad_ref, Bd_ref = _augmented_expm(A, B, dt)
    np.testing.assert_allclose(Ad, Ad_ref, atol=1e-12)
    np.testing.assert_allclose(Bd, Bd_ref, rtol=1e-9)
    np.testing.assert_allclose(Bd, -np.linalg.solve(A, B), rtol=1e-6)


def test_discretize_general_size_and_singular_matrix():
    # n = 3 goes through the general path; a zero A gives Ad = I, Bd = B dt.
    A = np.zeros((3, 3))
    B = np.array([1.0, -2.0, 0.5])
    Ad, Bd = discretize(A, B, 0.1)
    np.testing.assert_allclose(Ad, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(Bd, B * 0.1, rtol=1e-14)
    # A nilpotent 2x2: exp(A dt) = I + A dt exactly.
    N = np.array([[0.0, 3.0], [0.0, 0.0]])
    Ad2, Bd2 = discretize(N, np.array([0.0, 1.0]), 0.5)
    np.testing.assert_allclose(Ad2, np.eye(2) + 0.5 * N, atol=1e-15)
    np.testing.assert_allclose(Bd2, [3.0 * 0.5**2 / 2, 0.5], rtol=1e-14)


def test_discretize_batch_equals_one_by_one():
    A, B = state_space(QCAR_PHYSICAL, np.array([0.1, 0.7, 1.5]))
    dt = np.array([0.001, 0.0017, 0.3])
    Ad, Bd = discretize(A, B, dt)
    for i in range(3):
        Ai, Bi = discretize(A[i], B[i], dt[i])
        np.testing.assert_allclose(Ad[i], Ai, rtol=1e-14, atol=1e-300)
        np.testing.assert_allclose(Bd[i], Bi, rtol=1e-14, atol=1e-300)


@pytest.mark.parametrize("dt", [0.0, -0.001, math.nan])
def test_discretize_rejects_bad_dt(dt):
    A, B = state_space(QCAR_PAPER, 1.0)
    with pytest.raises(AVPDataError, match=r"dt must be finite and positive"):
        discretize(A, B, dt)


def test_discretize_rejects_mismatched_shapes():
    with pytest.raises(AVPDataError, match=r"B must have shape \(\.\.\., 2\)"):
        discretize(np.eye(2), np.ones(3), 0.1)
    with pytest.raises(AVPDataError, match=r"A must be a \(stack of\) square matrices"):
        discretize(np.ones((2, 3)), np.ones(2), 0.1)


@pytest.mark.parametrize(
    ("params", "convention"),
    [
        (QCAR_PAPER, "paper"),
        (QCAR_PAPER, "textbook"),
        (QCAR_PHYSICAL, "textbook"),
        (ASYMMETRIC, "textbook"),
    ],
)
@pytest.mark.parametrize("dt", [0.0017, 0.05])
def test_zoh_equals_fine_integration(params, convention, dt):
    v_x, delta = 0.8, 0.3
    x0 = np.array([0.05, -0.4])
    A, B = state_space(params, v_x, convention)
    sol = solve_ivp(
        lambda _t, x: A @ x + B * delta, (0.0, dt), x0, method="Radau", rtol=1e-11, atol=1e-13
    )
    Ad, Bd = discretize(A, B, dt)
    np.testing.assert_allclose(Ad @ x0 + Bd * delta, sol.y[:, -1], rtol=1e-7, atol=1e-10)


def test_stiff_physical_model_zoh_stable_euler_blows_up():
    # At low speed the realistic stiffness gives eigenvalues of several hundred 1/s.
    v_x, delta = 0.15, 0.2
    A, B = state_space(QCAR_PHYSICAL, v_x, "textbook")
    assert eigenvalues(A).real.min() < -300.0
    x_ss = np.array(steady_state(QCAR_PHYSICAL, v_x, delta, "textbook"))
    for dt in (0.0017, 0.01, 0.05):
        Ad, Bd = discretize(A, B, dt)
        assert np.abs(np.linalg.eigvals(Ad)).max() < 1.0
        x = np.zeros(2)
        for _ in range(2000):
            x = Ad @ x + Bd * delta
        np.testing.assert_allclose(x, x_ss, rtol=1e-9)
    # Forward Euler at the log's 1.7 ms is still (just) stable; at a 100 Hz step it is not.
    euler_17 = np.eye(2) + 0.0017 * A
    assert np.abs(np.linalg.eigvals(euler_17)).max() < 1.0
    euler_10 = np.eye(2) + 0.01 * A
    x = np.zeros(2)
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(200):
            x = euler_10 @ x + 0.01 * B * delta
    assert not np.all(np.abs(x) < 1e6)


# --------------------------------------------------------------------------- derivative


def test_derivative_is_eq16_and_vectorised():
    v_y = np.array([0.0, 0.1, -0.2])
    r = np.array([1.0, 0.0, 0.5])
    delta = np.array([0.1, -0.3, 0.0])
    v_x = np.array([0.5, 1.0, 1.5])
    dvy, dr = derivative(v_y, r, delta, v_x, ASYMMETRIC)  # default: paper
    for i in range(3):
        A, B = state_space(ASYMMETRIC, v_x[i], "paper")
        np.testing.assert_allclose([dvy[i], dr[i]], A @ [v_y[i], r[i]] + B * delta[i], rtol=1e-14)


def test_derivative_rejects_zero_speed():
    with pytest.raises(AVPDataError, match=r"v_x must be finite and at least"):
        derivative(0.0, 0.0, 0.1, 0.0, QCAR_PAPER)


# --------------------------------------------------------------------------- one step ahead


def _simulate_true(params, n, seed, v_x=1.0):
    """Exact trajectory of the textbook model under piecewise-constant steering."""
    rng = np.random.default_rng(seed)
    t = np.concatenate([[0.0], np.cumsum(rng.choice([0.001, 0.0017, 0.002, 0.01], size=n - 1))])
    delta = rng.uniform(-0.4, 0.4, size=n)
    A, B = state_space(params, v_x, "textbook")
    x = np.zeros((n, 2))
    x[0] = [0.02, -0.3]
    for k in range(n - 1):
        sol = solve_ivp(
            lambda _t, y, d=delta[k]: A @ y + B * d,
            (t[k], t[k + 1]),
            x[k],
            method="Radau",
            rtol=1e-11,
            atol=1e-13,
        )
        x[k + 1] = sol.y[:, -1]
    return t, np.full(n, v_x), x[:, 0], x[:, 1], delta


@pytest.mark.parametrize("params", [QCAR_PAPER, QCAR_PHYSICAL])
@pytest.mark.slow
def test_zoh_predicts_noise_free_trajectory(params):
    t, v_x, v_y, r, delta = _simulate_true(params, 40, seed=3)
    vy_hat, r_hat = one_step_ahead(t, v_x, v_y, r, delta, params, method="zoh")
    assert np.isnan(vy_hat[0]) and np.isnan(r_hat[0])
    np.testing.assert_allclose(vy_hat[1:], v_y[1:], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(r_hat[1:], r[1:], rtol=1e-6, atol=1e-9)


def test_one_step_ahead_zoh_is_discretize_per_sample():
    t, v_x, v_y, r, delta = _log(200, seed=1, v_lo=0.0, v_hi=1.8)
    vy_hat, r_hat = one_step_ahead(t, v_x, v_y, r, delta, QCAR_PHYSICAL)
    for k in range(199):
        if v_x[k] < 0.1:
            _, r_k, vy_k = kinematic_states(v_x[k], delta[k], QCAR_PHYSICAL)
            want = np.array([vy_k, r_k])
        else:
            A, B = state_space(QCAR_PHYSICAL, v_x[k], "textbook")
            Ad, Bd = _augmented_expm(A, B, t[k + 1] - t[k])
            want = Ad @ [v_y[k], r[k]] + Bd * delta[k]
        np.testing.assert_allclose([vy_hat[k + 1], r_hat[k + 1]], want, rtol=1e-10, atol=1e-13)


def test_one_step_ahead_paper_and_euler_methods():
    t, v_x, v_y, r, delta = _log(100, seed=2)
    dt = np.diff(t)
    # "paper": the derivative taken as the next state, paper convention by default.
    vy_p, r_p = one_step_ahead(t, v_x, v_y, r, delta, QCAR_PAPER, method="paper")
    dvy, dr = derivative(v_y[:-1], r[:-1], delta[:-1], v_x[:-1], QCAR_PAPER, "paper")
    np.testing.assert_allclose(vy_p[1:], dvy, rtol=1e-14)
    np.testing.assert_allclose(r_p[1:], dr, rtol=1e-14)
    # "euler": X + dt f(X, u), textbook convention by default.
    vy_e, r_e = one_step_ahead(t, v_x, v_y, r, delta, QCAR_PAPER, method="euler")
    dvy, dr = derivative(v_y[:-1], r[:-1], delta[:-1], v_x[:-1], QCAR_PAPER, "textbook")
    np.testing.assert_allclose(vy_e[1:], v_y[:-1] + dt * dvy, rtol=1e-14)
    np.testing.assert_allclose(r_e[1:], r[:-1] + dt * dr, rtol=1e-14)


def test_euler_converges_to_zoh_for_small_dt():
    t, v_x, v_y, r, delta = _log(50, seed=4)
    t = t * 1e-3  # microsecond steps
    zoh = np.stack(one_step_ahead(t, v_x, v_y, r, delta, QCAR_PHYSICAL, method="zoh"))
    eul = np.stack(one_step_ahead(t, v_x, v_y, r, delta, QCAR_PHYSICAL, method="euler"))
    np.testing.assert_allclose(eul[:, 1:], zoh[:, 1:], rtol=1e-3, atol=1e-6)


def test_scalar_speed_broadcasts():
    t, _, v_y, r, delta = _log(30, seed=5)
    for method in METHODS:
        a = one_step_ahead(t, QCAR_PAPER.v_nominal, v_y, r, delta, QCAR_PAPER, method=method)
        b = one_step_ahead(t, np.ones(30), v_y, r, delta, QCAR_PAPER, method=method)
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("params", [QCAR_PAPER, QCAR_PHYSICAL])
def test_low_speed_finite_and_kinematic(method, params):
    v_x = np.array([0.0, 1e-9, -1e-9, -1e-300, 1e-300, 0.05, -0.26, 0.0999999, 0.1, 0.5])
    n = v_x.size
    t = np.arange(n) * 0.0017
    delta = np.linspace(-0.5, 0.5, n)
    v_y = np.full(n, 0.01)
    r = np.full(n, -0.2)
    with np.errstate(all="raise"):
        vy_hat, r_hat = one_step_ahead(t, v_x, v_y, r, delta, params, method=method)
    assert np.all(np.isfinite(vy_hat[1:])) and np.all(np.isfinite(r_hat[1:]))
    slow = v_x[:-1] < 0.1
    _, r_kin, vy_kin = kinematic_states(v_x[:-1], delta[:-1], params)
    np.testing.assert_array_equal(vy_hat[1:][slow], vy_kin[slow])
    np.testing.assert_array_equal(r_hat[1:][slow], r_kin[slow])


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("k", [0, 57, 298])
def test_causal(method, k):
    t, v_x, v_y, r, delta = _log(300, seed=6, v_lo=-0.2, v_hi=1.8)
    base = np.stack(one_step_ahead(t, v_x, v_y, r, delta, QCAR_PHYSICAL, method=method))
    rng = np.random.default_rng(7)
    after = slice(k + 1, None)
    m = 300 - (k + 1)
    t2 = t.copy()
    t2[after] = t[k] + np.cumsum(rng.uniform(0.0005, 0.05, size=m))
    v_x2, v_y2, r2, d2 = v_x.copy(), v_y.copy(), r.copy(), delta.copy()
    v_x2[after] = rng.uniform(-1.0, 3.0, size=m)
    v_y2[after] = rng.normal(size=m)
    r2[after] = rng.normal(size=m) * 100
    d2[after] = rng.uniform(-0.5, 0.5, size=m)
    pert = np.stack(one_step_ahead(t2, v_x2, v_y2, r2, d2, QCAR_PHYSICAL, method=method))
    np.testing.assert_array_equal(pert[:, : k + 1], base[:, : k + 1])


@pytest.mark.parametrize("method", METHODS)
def test_runs_start_with_nan_and_are_independent(method):
    t, v_x, v_y, r, delta = _log(120, seed=8, v_lo=0.0)
    run = np.repeat([3, 1, 7, 2], 30)
    # Time may jump or restart between runs.
    t = t.copy()
    t[30:60] -= 10.0
    t[60:] += 20.0
    vy_hat, r_hat = one_step_ahead(t, v_x, v_y, r, delta, QCAR_PHYSICAL, method=method, run=run)
    starts = np.flatnonzero(np.r_[True, run[1:] != run[:-1]])
    np.testing.assert_array_equal(starts, [0, 30, 60, 90])
    assert np.all(np.isnan(vy_hat[starts])) and np.all(np.isnan(r_hat[starts]))
    others = np.setdiff1d(np.arange(120), starts)
    assert np.all(np.isfinite(vy_hat[others])) and np.all(np.isfinite(r_hat[others]))
    for s in starts:
        seg = slice(s, s + 30)
        vy_s, r_s = one_step_ahead(
            t[seg], v_x[seg], v_y[seg], r[seg], delta[seg], QCAR_PHYSICAL, method=method
        )
        np.testing.assert_array_equal(vy_s, vy_hat[seg])
        np.testing.assert_array_equal(r_s, r_hat[seg])


def test_nan_inputs_give_nan_estimates_only_where_used():
    t, v_x, v_y, r, delta = _log(10, seed=9)
    v_x[3] = np.nan
    delta[6] = np.nan
    vy_hat, _ = one_step_ahead(t, v_x, v_y, r, delta, QCAR_PHYSICAL)
    assert np.flatnonzero(np.isnan(vy_hat)).tolist() == [0, 4, 7]


@pytest.mark.parametrize("n", [0, 1])
def test_short_logs(n):
    vy_hat, r_hat = one_step_ahead(
        np.arange(n) * 0.1, 1.0, np.zeros(n), np.zeros(n), np.zeros(n), QCAR_PAPER
    )
    assert vy_hat.shape == r_hat.shape == (n,)
    assert np.all(np.isnan(vy_hat))


@pytest.mark.parametrize("method", METHODS)
def test_deterministic(method):
    log = _log(500, seed=10, v_lo=-0.3)
    a = np.stack(one_step_ahead(*log, QCAR_PHYSICAL, method=method))
    b = np.stack(one_step_ahead(*log, QCAR_PHYSICAL, method=method))
    np.testing.assert_array_equal(a, b)


def test_one_step_ahead_validation():
    t, v_x, v_y, r, delta = _log(10, seed=11)
    with pytest.raises(AVPDataError, match=r"method must be one of \('zoh', 'paper', 'euler'\)"):
        one_step_ahead(t, v_x, v_y, r, delta, QCAR_PAPER, method="rk4")
    with pytest.raises(AVPDataError, match=r"convention must be one of"):
        one_step_ahead(t, v_x, v_y, r, delta, QCAR_PAPER, convention="beta")
    with pytest.raises(AVPDataError, match=r"v_y must be a 1-D array of length 10 \(as t\)"):
        one_step_ahead(t, v_x, v_y[:-1], r, delta, QCAR_PAPER)
    with pytest.raises(AVPDataError, match=r"t must be a 1-D array"):
        one_step_ahead(t.reshape(2, 5), v_x, v_y, r, delta, QCAR_PAPER)
    with pytest.raises(AVPDataError, match=r"run must be a 1-D array of length 10"):
        one_step_ahead(t, v_x, v_y, r, delta, QCAR_PAPER, run=np.zeros(9, int))
    with pytest.raises(AVPDataError, match=r"params must be a VehicleParams"):
        one_step_ahead(t, v_x, v_y, r, delta, None)
    with pytest.raises(AVPDataError, match=r"delta must be numeric"):
        one_step_ahead(t, v_x, v_y, r, ["a"] * 10, QCAR_PAPER)


@pytest.mark.parametrize("v_min", [0.0, -1.0, V_X_SINGULAR / 10, math.nan, "fast"])
def test_one_step_ahead_rejects_bad_v_min(v_min):
    t, v_x, v_y, r, delta = _log(10, seed=12)
    with pytest.raises(AVPDataError, match=r"v_min must be"):
        one_step_ahead(t, v_x, v_y, r, delta, QCAR_PAPER, v_min=v_min)


@pytest.mark.parametrize("dt", [0.0, -0.001])
def test_time_must_increase_within_a_run(dt):
    t, v_x, v_y, r, delta = _log(10, seed=13)
    t[5] = t[4] + dt
    with pytest.raises(AVPDataError, match=r"t must increase strictly within a run: t\[5\]"):
        one_step_ahead(t, v_x, v_y, r, delta, QCAR_PAPER)
    # The same step across a run boundary is fine.
    run = np.r_[np.zeros(5, int), np.ones(5, int)]
    vy_hat, _ = one_step_ahead(t, v_x, v_y, r, delta, QCAR_PAPER, run=run)
    assert np.isnan(vy_hat[5])


# --------------------------------------------------------------------------- report


def test_model_report_paper_defaults():
    rep = model_report()
    assert json.loads(json.dumps(rep)) == rep
    assert rep["convention"] == "paper" and rep["v_x"] == QCAR_PAPER.v_nominal
    np.testing.assert_allclose(rep["A"], PAPER_A, atol=0.005)
    np.testing.assert_allclose(rep["B"], PAPER_B, atol=0.005)
    assert rep["stable"] is False
    eig = np.array(rep["eigenvalues"])
    assert eig.shape == (2, 2) and np.all(eig[:, 0] > 0)
    assert rep["yaw_rate_gain"] == pytest.approx(1.0 / QCAR_PAPER.wheelbase)
    # The yaw mode (pure r here) doubles in ln 2 / lambda_r, about 0.6 s.
    lam_r = rep["A"][1][1]
    assert rep["yaw_mode_eigenvalue"] == pytest.approx([lam_r, 0.0])
    assert rep["yaw_mode_time_kind"] == "doubling"
    assert rep["yaw_mode_doubling_time"] == pytest.approx(math.log(2) / lam_r)
    assert rep["yaw_mode_half_time"] is None
    assert rep["params"]["wheelbase"] == pytest.approx(QCAR_PAPER.wheelbase)
    assert {f for f in FIELDS} <= set(rep["params"])


@pytest.mark.parametrize("params", PRESETS)
@pytest.mark.parametrize("v_x", [None, 0.3, 1.5])
def test_model_report_textbook_stable(params, v_x):
    rep = model_report(params, "textbook", v_x)
    assert json.loads(json.dumps(rep)) == rep
    assert rep["stable"] is True
    assert rep["yaw_mode_time_kind"] == "half"
    assert rep["yaw_mode_doubling_time"] is None
    re = rep["yaw_mode_eigenvalue"][0]
    assert rep["yaw_mode_half_time"] == pytest.approx(math.log(2) / -re)
    assert min(abs(re - e[0]) for e in rep["eigenvalues"]) < 1e-12 * abs(re)
    speed = params.v_nominal if v_x is None else v_x
    assert rep["yaw_rate_gain"] == pytest.approx(steady_state(params, speed, 1.0, "textbook")[1])


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_format_model_report(convention):
    rep = model_report(QCAR_PAPER, convention)
    text = format_model_report(rep)
    assert convention in text
    assert ("doubling" in text) == (convention == "paper")
    assert f"{rep['A'][0][0]:.4f}" in text
    assert not text.endswith("\n")


def test_format_model_report_rejects_other_dicts():
    with pytest.raises(AVPDataError, match=r"not a model report"):
        format_model_report({"A": [[1, 2], [3, 4]]})


def test_real_attack_file_estimates_finite(real_attack_file):
    # Columns of the real header: t, v_x, v_y, delta, r (see avpviz.schema.REAL_HEADER).
    data = np.genfromtxt(real_attack_file, delimiter=",", skip_header=1, usecols=(0, 3, 4, 7, 11))
    t, v_x, v_y, delta, r = data.T
    run = np.cumsum(np.r_[0, np.diff(t) > 1.0])  # the file's gaps of 9-21 s split it
    for params in (QCAR_PAPER, QCAR_PHYSICAL):
        for method in METHODS:
            vy_hat, r_hat = one_step_ahead(t, v_x, v_y, r, delta, params, method=method, run=run)
            starts = np.r_[True, run[1:] != run[:-1]]
            assert np.all(np.isnan(r_hat[starts]))
            assert np.all(np.isfinite(r_hat[~starts])) and np.all(np.isfinite(vy_hat[~starts]))


# --------------------------------------------------------------------------- free run


def test_free_run_is_the_exact_solution_at_constant_speed():
    """Zero steering at constant speed: X(t) = expm(A t) X0, per convention."""
    from scipy.linalg import expm

    t = np.arange(0, 2.0, 1 / 600)
    x0 = (0.05, 0.3)
    for conv in ("paper", "textbook"):
        vy, r = vehicle.free_run(t, 1.0, np.zeros_like(t), vehicle.QCAR_PHYSICAL, conv, x0=x0)
        A, _ = vehicle.state_space(vehicle.QCAR_PHYSICAL, 1.0, conv)
        want = expm(A * t[-1]) @ np.array(x0)
        np.testing.assert_allclose([vy[-1], r[-1]], want, rtol=1e-6, atol=1e-12)
    # the paper model grows, the textbook model settles
    vy_p, _ = vehicle.free_run(t, 1.0, np.zeros_like(t), vehicle.QCAR_PAPER, "paper", x0=x0)
    vy_t, _ = vehicle.free_run(t, 1.0, np.zeros_like(t), vehicle.QCAR_PHYSICAL, "textbook", x0=x0)
    assert abs(vy_p[-1]) > abs(x0[0]) and abs(vy_t[-1]) < 1e-3


def test_free_run_restarts_each_run_and_delays_the_command():
    t = np.r_[np.arange(0, 1, 0.01), 5 + np.arange(0, 1, 0.01)]
    run = np.repeat([0, 1], 100)
    delta = np.where((t % 5) >= 0.5, 0.1, 0.0)  # steering step at 0.5 s of each run
    x0 = np.zeros((200, 2))
    x0[100] = [0.2, 0.1]
    vy, r = vehicle.free_run(
        t, 1.0, delta, vehicle.QCAR_PHYSICAL, "textbook", run=run, x0_per_run=x0
    )
    assert vy[0] == 0.0 and r[0] == 0.0 and (vy[100], r[100]) == (0.2, 0.1)
    assert np.all(r[:51] == 0.0) and r[52] != 0.0  # the step acts from 0.5 s
    _, r_late = vehicle.free_run(t, 1.0, delta, vehicle.QCAR_PHYSICAL, "textbook", delay=0.1)
    assert np.all(r_late[:61] == 0.0) and r_late[62] != 0.0  # 0.1 s later
    # below v_min the state is held
    v = np.r_[np.ones(50), np.zeros(50)]
    vy_h, _ = vehicle.free_run(
        t[:100], v, delta[:100], vehicle.QCAR_PHYSICAL, "textbook", x0=(0.1, 0)
    )
    assert np.all(vy_h[51:] == vy_h[51])


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(delay=-0.1), "delay must be finite and at least 0"),
        (dict(delay="x"), "delay must be a number"),
        (dict(run=np.zeros(3)), "run must be a 1-D array of length 5"),
        (dict(x0_per_run=np.zeros((5, 3))), r"x0_per_run must have shape \(5, 2\)"),
        (dict(convention="rajamani"), "convention"),
    ],
)
def test_free_run_bad_input(kw, match):
    t = np.arange(5) * 0.01
    with pytest.raises(AVPDataError, match=match):
        vehicle.free_run(t, 1.0, np.zeros(5), vehicle.QCAR_PAPER, **kw)
    with pytest.raises(AVPDataError, match="t must increase strictly within a run"):
        vehicle.free_run(np.array([0, 0.1, 0.1]), 1.0, np.zeros(3), vehicle.QCAR_PAPER)


def test_previous_sample_rmse_and_yaw_rate_steps():
    x = np.array([0.0, 1.0, 3.0, 10.0, 11.0])
    run = np.array([0, 0, 0, 1, 1])
    # steps within runs: 1, 2, 1 -> sqrt((1 + 4 + 1) / 3)
    assert vehicle.previous_sample_rmse(x, run) == pytest.approx(np.sqrt(2.0))
    psi = np.array([0.0, 0.01, 0.01, 0.21])
    r = vehicle.YAW_RATE_FACTOR * np.diff(psi, prepend=0.0)
    r[2] = 5.0  # one row off the identity
    info = vehicle.yaw_rate_steps(psi, r)
    assert info["share"] == pytest.approx(2 / 3)
    assert info["max_step"] == pytest.approx(0.2)
    assert info["max_abs_r"] == pytest.approx(0.2 * vehicle.YAW_RATE_FACTOR)


def test_model_report_text_names_the_iz_behind_the_printed_numbers():
    text = vehicle.format_model_report(vehicle.model_report(vehicle.QCAR_PAPER, "paper"))
    assert "Iz = 0.044145 kg m^2" in text and "1.1610, -3.6281" in text
    assert "eq. 15 prints a minus" in text
    assert "Iz = 0.044145" not in vehicle.format_model_report(
        vehicle.model_report(vehicle.QCAR_PAPER, "textbook")
    )
