"""Issue #3: the KFLN of eq. (11)-(12)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from cloudwing.cloud_node.kfln import Kfln

Q_N = np.diag([5e-7, 5e-7, 5e-7, 1e-2])
R_N = np.diag([5e-7, 5e-7, 1e-2])


@pytest.fixture()
def kf(models):
    lon, _ = models
    return Kfln(lon.A, lon.B, lon.C, Q_N, R_N), lon


def test_mu_one_no_noise_converges_to_the_true_state(kf):
    f, lon = kf
    rng = np.random.default_rng(1)
    x = np.array([0.5, -0.1, 0.05, -3.0])      # true plant starts off the estimate
    s = f.initial()
    for k in range(600):
        u = np.array([0.02 * np.sin(0.05 * k)])
        s = f.correct(s, lon.C @ x, 1)
        s = f.predict(s, u)
        x = lon.A @ x + lon.B @ u
        _ = rng
    np.testing.assert_allclose(s.x, x, atol=1e-6)


def test_mu_zero_is_pure_prediction(kf):
    f, lon = kf
    s = f.initial(x0=np.array([0.1, 0.0, 0.01, 0.0]), P0=np.eye(4) * 1e-3)
    P = s.P.copy()
    x = s.x.copy()
    for _ in range(20):
        trace_before = np.trace(s.P)
        s = f.correct(s, np.array([9.0, 9.0, 9.0]), 0)   # ignored: mu = 0
        s = f.predict(s, np.array([0.01]))
        P = lon.A @ P @ lon.A.T + Q_N
        x = lon.A @ x + lon.B @ np.array([0.01])
        assert np.trace(s.P) > trace_before, "without measurements P must grow"
    np.testing.assert_allclose(s.P, P, rtol=1e-12)
    np.testing.assert_allclose(s.x, x, rtol=1e-12)
    # from P0 = Q the open-loop covariance grows in the matrix sense at every step
    # (P1 = A Q A' + Q >= P0, and the Lyapunov map is monotone), while the filter with
    # mu = 1 stays below it and below the Riccati fixed point it converges to
    P_inf = solve_discrete_are(lon.A.T, lon.C.T, Q_N, R_N)
    s_open, s_meas = f.initial(), f.initial()
    for k in range(300):
        P_prev = s_open.P
        s_open = f.predict(s_open, np.zeros(1))
        s_meas = f.predict(f.correct(s_meas, lon.C @ s_meas.x, 1), np.zeros(1))
        grow = np.linalg.eigvalsh(s_open.P - P_prev).min()
        assert grow > -1e-15, f"step {k}: open-loop P shrank along a direction ({grow:.2e})"
        assert np.trace(s_open.P) > np.trace(P_prev)
        gap = np.linalg.eigvalsh(P_inf - s_meas.P).min()
        assert gap > -1e-12, f"step {k}: P with measurements above the Riccati solution {gap}"
        assert np.trace(s_meas.P) <= np.trace(s_open.P)
    assert np.trace(s_open.P) > 10 * np.trace(P_inf), (np.trace(s_open.P), np.trace(P_inf))


def test_steady_covariance_matches_the_riccati_solution(kf):
    f, lon = kf
    s = f.initial()
    for _ in range(3000):
        s = f.correct(s, lon.C @ s.x, 1)
        s = f.predict(s, np.zeros(1))
    P_prior = solve_discrete_are(lon.A.T, lon.C.T, Q_N, R_N)
    np.testing.assert_allclose(s.P, P_prior, rtol=1e-6, atol=1e-12)


def test_shapes_follow_notes_1(models):
    lon, _ = models
    with pytest.raises(ValueError, match="paper-notes"):
        Kfln(lon.A, lon.B, lon.C, R_N, Q_N)      # the swapped reading is refused
