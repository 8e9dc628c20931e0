"""The LQG baseline's design tools (cloud_node/lqg.py): dlqr, rise_time, match_rho, LqServo.

Each is checked against something it does not share code with: the Riccati difference
equation iterated by hand and the cost of a gain from its Lyapunov equation (dlqr),
signals whose rise time is known on paper (rise_time), a monotone function with a known
inverse (match_rho), and the fixed point of the closed loop (LqServo).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

from cloudwing.cloud_node.lqg import (
    LqServo,
    LqTracker,
    dlqr,
    match_rho,
    rise_time,
    steady_state_map,
)

TS = 0.02
C_THETA = np.array([[0.0, 0.0, 1.0]])                                  # lon (w, q, theta)
C_PHI_V = np.array([[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]])      # lat (v, p, r, phi)
C_H = np.array([[0.0, 0.0, 0.0, -1.0]])                                # altitude = -z_down


def _random_system(seed: int) -> tuple[np.ndarray, ...]:
    """An open-loop unstable, controllable 5-state, 2-input system with SPD weights."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(5, 5)) * 0.5
    A += np.diag([1.1, 0.9, 0.5, 0.0, -0.2])
    B = rng.normal(size=(5, 2))
    M = rng.normal(size=(5, 5))
    Q = M @ M.T + 0.1 * np.eye(5)
    R = np.diag([0.5, 2.0])
    return A, B, Q, R


def _systems(models) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    lon, lat = models
    out = []
    for seed in (1, 2):
        A, B, Q, R = _random_system(seed)
        out.append((f"random{seed}", A, B, Q, R))
    out.append(("lon", lon.A[:3, :3], lon.B[:3], C_THETA.T @ C_THETA + 1e-9 * np.eye(3),
                np.eye(1)))
    out.append(("lat", lat.A, lat.B, C_PHI_V.T @ np.diag([1.0, 0.0125]) @ C_PHI_V
                + 1e-9 * np.eye(4), np.eye(2)))
    return out


def _gain_cost(A, B, Q, R, K) -> np.ndarray:
    """P_K with x0' P_K x0 = sum_k x'Qx + u'Ru under u = -K x (closed loop must be stable)."""
    Acl = A - B @ K
    return solve_discrete_lyapunov(Acl.T, Q + K.T @ R @ K)


def _max_rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# ------------------------------------------------------------------------------ dlqr
def test_dlqr_equals_the_converged_riccati_difference_equation(models):
    """Value iteration P <- Q + A'PA - A'PB (R + B'PB)^-1 B'PA, by hand, from P = Q."""
    for name, A, B, Q, R in _systems(models):
        K = dlqr(A, B, Q, R)
        P = Q.copy()
        for _ in range(20000):
            G = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
            P_next = Q + A.T @ P @ A - A.T @ P @ B @ G
            if np.max(np.abs(P_next - P)) <= 1e-13 * np.max(np.abs(P)):
                P = P_next
                break
            P = P_next
        K_iter = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        err = _max_rel(K, K_iter)
        assert err < 1e-8, f"{name}: dlqr vs value iteration, max rel diff {err:.2e}"


def test_dlqr_stabilises_and_its_cost_is_the_riccati_solution(models):
    for name, A, B, Q, R in _systems(models):
        K = dlqr(A, B, Q, R)
        rho_open = np.max(np.abs(np.linalg.eigvals(A)))     # > 1 except for lat
        rho_cl = np.max(np.abs(np.linalg.eigvals(A - B @ K)))
        assert rho_cl < min(1.0, rho_open), f"{name}: spectral radius {rho_open} -> {rho_cl}"
        P = solve_discrete_are(A, B, Q, R)
        # the cost of using K (its own Lyapunov equation) is the optimal cost P
        err = _max_rel(_gain_cost(A, B, Q, R, K), P)
        assert err < 1e-7, f"{name}: cost of K vs DARE solution, max rel diff {err:.2e}"
        # and P satisfies the DARE with that gain: A'PA - P - A'PB K + Q = 0
        res = A.T @ P @ A - P - A.T @ P @ B @ K + Q
        assert np.max(np.abs(res)) < 1e-8 * np.max(np.abs(P)), np.max(np.abs(res))


def test_dlqr_gain_is_optimal_every_perturbation_costs_more(models):
    rng = np.random.default_rng(7)
    for name, A, B, Q, R in _systems(models):
        K = dlqr(A, B, Q, R)
        J = np.trace(_gain_cost(A, B, Q, R, K))
        for _ in range(20):
            dK = rng.normal(size=K.shape) * 1e-3 * (np.max(np.abs(K)) + 1.0)
            Kp = K + dK
            if np.max(np.abs(np.linalg.eigvals(A - B @ Kp))) >= 1.0:
                continue                    # an unstable gain has infinite cost anyway
            Jp = np.trace(_gain_cost(A, B, Q, R, Kp))
            assert Jp > J * (1 - 1e-12), f"{name}: perturbed gain cost {Jp} < optimal {J}"


# ------------------------------------------------------------------------- rise_time
def test_rise_time_of_a_ramp_is_80_percent_of_its_length():
    y = np.arange(201) / 100.0                 # 0, 0.01, ..., 2.0; target 1 at sample 100
    assert rise_time(y, 1.0, TS) == pytest.approx(80 * TS, abs=1e-12)
    assert rise_time(2.5 * y, 2.5, 0.1) == pytest.approx(80 * 0.1, abs=1e-12)


def test_rise_time_of_a_first_order_lag_is_tau_ln_9():
    tau = 0.7
    t = np.arange(2000) * TS
    y = 3.0 * (1.0 - np.exp(-t / tau))
    got = rise_time(y, 3.0, TS)
    assert abs(got - tau * math.log(9.0)) <= TS, (got, tau * math.log(9.0))


def test_rise_time_towards_a_negative_target():
    y = -np.arange(201) / 100.0
    assert rise_time(y, -1.0, TS) == pytest.approx(80 * TS, abs=1e-12)
    assert rise_time(-y, -1.0, TS) == math.inf      # moving away from the target


def test_rise_time_counts_the_first_crossings_of_an_overshoot():
    y = np.concatenate([np.arange(0, 121) / 100.0, np.full(50, 0.5), np.ones(50)])
    assert rise_time(y, 1.0, TS) == pytest.approx(80 * TS, abs=1e-12)


def test_a_signal_that_never_reaches_90_percent_has_infinite_rise_time():
    assert rise_time(np.zeros(100), 1.0, TS) == math.inf
    assert rise_time(np.linspace(0.0, 0.89, 100), 1.0, TS) == math.inf
    assert rise_time(np.full(100, -1.0), 1.0, TS) == math.inf


def test_a_signal_already_past_10_percent_is_timed_from_the_start():
    y = np.concatenate([[0.5, 0.6, 0.7, 0.8], np.ones(10)])
    assert rise_time(y, 1.0, TS) == pytest.approx(4 * TS, abs=1e-12)


# ------------------------------------------------------------------------- match_rho
def test_match_rho_inverts_a_monotone_function():
    """step_of(rho) = sqrt(rho): the rho with rise time 2 is 4."""
    rho = match_rho(lambda r: r, math.sqrt, 2.0)        # type: ignore[arg-type, return-value]
    assert rho == pytest.approx(4.0, rel=1e-9)
    rho = match_rho(lambda r: r, lambda r: math.log10(r), -3.0)   # type: ignore[arg-type]
    assert rho == pytest.approx(1e-3, rel=1e-9)


def _tracker_rise(A, B, C, r, steps: int = 250):
    def rise(t: LqTracker) -> float:
        x = np.zeros(A.shape[0])
        y = np.empty(steps)
        for k in range(steps):
            x = A @ x + B @ t.control(x, r)
            y[k] = (C @ x)[0]
        return rise_time(y, r[0], TS)
    return rise


def _axes(models):
    lon, lat = models
    return {
        "lon": (lon.A[:3, :3], lon.B[:3], C_THETA, np.array([1.0]), np.array([0.01])),
        "lat": (lat.A, lat.B, C_PHI_V, np.array([1.0, 0.0125]), np.array([0.01, 0.0])),
    }


@pytest.mark.parametrize("axis", ["lon", "lat"])
def test_rise_time_grows_with_rho_as_match_rho_assumes(models, axis):
    A, B, C, q, r = _axes(models)[axis]
    rise = _tracker_rise(A, B, C, r)
    rhos = np.logspace(-4, 3, 15)
    t = [rise(LqTracker(A, B, C, q, float(rho))) for rho in rhos]
    assert all(b >= a for a, b in zip(t, t[1:], strict=False)), dict(zip(rhos, t, strict=True))
    assert t[-1] > 5 * t[1] > 0, t      # and rho really changes the speed


@pytest.mark.parametrize("axis,target_s", [("lon", 0.31), ("lon", 15 * TS), ("lat", 0.25)],
                         ids=["lon-between-samples", "lon-on-a-sample", "lat"])
def test_match_rho_gives_the_target_rise_time_within_one_sample(models, axis, target_s):
    A, B, C, q, r = _axes(models)[axis]
    rise = _tracker_rise(A, B, C, r)
    rho = match_rho(lambda rr: LqTracker(A, B, C, q, rr), rise, target_s)
    got = rise(LqTracker(A, B, C, q, rho))
    assert abs(got - target_s) <= TS + 1e-12, f"rho {rho:.4g}: rise {got} s, target {target_s} s"
    # rho sits on the boundary: a little cheaper input is not slower, a little dearer is
    assert rise(LqTracker(A, B, C, q, rho / 1.05)) <= target_s
    assert rise(LqTracker(A, B, C, q, rho * 1.05)) > target_s


def test_tracker_holds_the_reference_with_zero_error(models):
    A, B, C, q, r = _axes(models)["lon"]
    t = LqTracker(A, B, C, q, 0.5)
    x = np.zeros(3)
    for _ in range(1500):
        x = A @ x + B @ t.control(x, r)
    assert abs((C @ x)[0] - r[0]) < 1e-9, (C @ x)[0] - r[0]


def test_lq_input_weight_must_be_positive(models):
    lon, _ = models
    with pytest.raises(ValueError, match="rho must be > 0, got 0"):
        LqTracker(lon.A[:3, :3], lon.B[:3], C_THETA, np.array([1.0]), 0.0)
    with pytest.raises(ValueError, match="rho must be > 0, got -1"):
        LqServo(lon.A, lon.B, C_H, TS, 1.0, 0.01, -1.0)


# --------------------------------------------------------------------------- LqServo
def test_servo_integrate_is_forward_euler_on_the_altitude_error(models):
    lon, _ = models
    s = LqServo(lon.A, lon.B, C_H, TS, 1.0, 0.01, 1.0)
    x = np.array([0.0, 0.0, 0.0, -3.0])           # 3 m above trim (z_down = -3)
    assert s.integrate(0.5, x, 5.0) == pytest.approx(0.5 + TS * 2.0, abs=1e-15)   # below ref
    assert s.integrate(0.5, x, 3.0) == 0.5                                        # on ref
    assert s.integrate(0.5, x, 1.0) == pytest.approx(0.5 - TS * 2.0, abs=1e-15)   # above ref


def _fly_servo(lon, s: LqServo, h_ref: float, updraft_mps: float, integral: bool,
               steps: int) -> tuple[np.ndarray, float]:
    """Perfect-state servo on the linear lon model, with a constant updraft (z_down rate)."""
    dz = np.array([0.0, 0.0, 0.0, -updraft_mps * TS])
    x, xi = np.zeros(4), 0.0
    for _ in range(steps):
        u = s.control(x, xi if integral else 0.0, h_ref)
        xi = s.integrate(xi, x, h_ref)
        x = lon.A @ x + lon.B @ u + dz
    return x, xi


def test_servo_integral_action_removes_the_steady_altitude_error(models):
    """A 0.5 m/s updraft: zero steady error with the integrator, a real one without."""
    lon, _ = models
    s = LqServo(lon.A, lon.B, C_H, TS, 1.0, 0.01, 1.0)
    x, xi = _fly_servo(lon, s, 5.0, 0.5, integral=True, steps=6000)
    err = -x[3] - 5.0
    assert abs(err) < 1e-4, f"steady altitude error with integral action {err:.3e} m"
    x_p, _ = _fly_servo(lon, s, 5.0, 0.5, integral=False, steps=6000)
    err_p = -x_p[3] - 5.0
    assert abs(err_p) > 0.03, f"without the integral the updraft should leave an error ({err_p})"
    assert xi != 0.0      # the integrator holds what cancels the updraft


def test_servo_closed_loop_fixed_point_has_zero_altitude_error(models):
    """The equilibrium of the augmented loop, solved directly, sits on h_ref for any
    constant disturbance; without one it is the steady state (x_ss, xi = 0)."""
    lon, _ = models
    s = LqServo(lon.A, lon.B, C_H, TS, 1.0, 0.01, 1.0)
    n = 4
    Kx, Ki = s.Kx, s.Ki
    S = steady_state_map(lon.A, lon.B, C_H)
    x_ss, u_ss = S[:n, 0], S[n:, 0]
    h_ref = 5.0
    Acl = np.zeros((n + 1, n + 1))
    Acl[:n, :n] = lon.A - lon.B @ Kx
    Acl[:n, n:] = -lon.B @ Ki
    Acl[n, :n] = -TS * C_H.ravel()
    Acl[n, n] = 1.0
    assert np.max(np.abs(np.linalg.eigvals(Acl))) < 1.0
    for updraft in (0.0, 0.5, -1.0):
        b = np.zeros(n + 1)
        b[:n] = lon.B @ (u_ss + Kx @ x_ss) * h_ref
        b[3] -= updraft * TS
        b[n] = TS * h_ref
        z = np.linalg.solve(np.eye(n + 1) - Acl, b)
        assert abs(-z[3] - h_ref) < 1e-9, (updraft, -z[3] - h_ref)
        if updraft == 0.0:
            np.testing.assert_allclose(z[:n], x_ss * h_ref, atol=1e-9)
            assert abs(z[n]) < 1e-9
        x, xi = _fly_servo(lon, s, h_ref, updraft, integral=True, steps=6000)
        np.testing.assert_allclose(np.r_[x, xi], z, atol=1e-4,
                                   err_msg=f"simulation vs fixed point, updraft {updraft}")
