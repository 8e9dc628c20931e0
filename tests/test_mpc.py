"""Issue #3: the MPC of eq. (3)-(9): constraints, unconstrained optimum, fast path = OSQP."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cloudwing.cloud_node.mpc import Mpc, prediction_matrices

LIM = math.radians(25.0)
DU = math.radians(150.0) * 0.02


def lon_mpc(models, Nc=1, solver="auto", du=True, Np=10):
    lon, _ = models
    e0 = lon.u0[0]
    return Mpc(lon.A[:3, :3], lon.B[:3], np.array([[0.0, 0.0, 1.0]]), Np=Np, Nc=Nc,
               qy=np.array([0.08]), r_du=np.array([0.1]), u_min=np.array([-LIM - e0]),
               u_max=np.array([LIM - e0]), du_max=np.array([DU]) if du else None, solver=solver,
               eps=1e-9)


def lat_mpc(models, Nc=1, solver="auto"):
    _, lat = models
    C = np.array([[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]])
    return Mpc(lat.A, lat.B, C, Np=10, Nc=Nc, qy=np.array([0.08, 0.001]),
               r_du=np.array([0.1, 0.1]), u_min=-LIM - lat.u0, u_max=LIM - lat.u0,
               du_max=np.array([DU, DU]), solver=solver, eps=1e-9)


def test_prediction_matrices_against_simulation(models):
    lon, _ = models
    A, B, C = lon.A[:3, :3], lon.B[:3], np.array([[0.0, 0.0, 1.0]])
    F, H = prediction_matrices(A, B, C, 10, 3)
    rng = np.random.default_rng(0)
    x, u_prev = rng.normal(size=3), rng.normal(size=1)
    dU = rng.normal(size=3)
    Y = F @ np.concatenate([x, u_prev]) + H @ dU
    u, xs = u_prev.copy(), x.copy()
    for i in range(10):
        if i < 3:
            u = u + dU[i]
        xs = A @ xs + B @ u
        assert Y[i] == pytest.approx((C @ xs)[0], rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("Nc,solver", [(1, "auto"), (1, "osqp"), (5, "osqp"), (10, "osqp")])
def test_constraints_never_violated(models, Nc, solver):
    mpc = lon_mpc(models, Nc=Nc, solver=solver)
    rng = np.random.default_rng(Nc)
    for _ in range(200):
        x = rng.normal(scale=[2.0, 1.0, 0.5])
        u_prev = rng.uniform(mpc.u_min, mpc.u_max)
        ref = rng.normal(scale=0.5, size=1)
        r = mpc.solve(x, u_prev, ref, rng.normal(scale=0.05, size=1))
        assert np.all(r.u_seq >= mpc.u_min - 1e-12) and np.all(r.u_seq <= mpc.u_max + 1e-12)
        assert np.all(np.abs(r.du) <= DU + 1e-12)
        if Nc < mpc.Np:
            np.testing.assert_array_equal(r.u_seq[Nc:], np.repeat(r.u_seq[Nc - 1:Nc],
                                                                   mpc.Np - Nc, axis=0))


@pytest.mark.parametrize("Nc", [1, 3, 10])
def test_unconstrained_equals_least_squares(models, Nc):
    mpc = lon_mpc(models, Nc=Nc, solver="osqp", du=False)
    x = np.array([0.02, 0.01, -0.003])
    u_prev, ref, d = np.zeros(1), np.array([0.004]), np.array([0.0005])
    r = mpc.solve(x, u_prev, ref, d)
    # min ||F xb + H dU + D - Yref||^2_Qy + ||dU||^2_R as one stacked least-squares problem
    sq = math.sqrt(0.08)
    Amat = np.vstack([sq * mpc.H, math.sqrt(0.1) * np.eye(Nc)])
    b = np.concatenate([sq * (np.full(10, ref[0] - d[0]) - mpc.F @ np.concatenate([x, u_prev])),
                        np.zeros(Nc)])
    dU = np.linalg.lstsq(Amat, b, rcond=None)[0]
    assert np.all(np.abs(u_prev + np.cumsum(dU)) < LIM - 0.2), "case must stay unconstrained"
    np.testing.assert_allclose(r.du.ravel(), dU, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("axis", ["lon", "lat"])
def test_nc1_fast_path_equals_osqp_on_random_cases(models, axis):
    make = lon_mpc if axis == "lon" else lat_mpc
    fast, slow = make(models, solver="closed_form"), make(models, solver="osqp")
    rng = np.random.default_rng(7)
    active = 0
    for _ in range(300):
        x = rng.normal(scale=0.5, size=fast.n)
        u_prev = rng.uniform(fast.u_min, fast.u_max)
        ref = rng.normal(scale=0.3, size=fast.p)
        d = rng.normal(scale=0.02, size=fast.p)
        a, b = fast.solve(x, u_prev, ref, d), slow.solve(x, u_prev, ref, d)
        np.testing.assert_allclose(a.u_seq, b.u_seq, atol=1e-7)
        active += int(np.any(np.isclose(np.abs(a.du), DU)))
    assert active > 30, "the random cases must exercise the constraints"


def test_nc_greater_than_np_is_refused(models):
    with pytest.raises(ValueError, match="cannot exceed"):
        lon_mpc(models, Nc=11)
