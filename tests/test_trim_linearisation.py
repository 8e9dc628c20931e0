"""Issue #2: trim against the UMN saved trim, linear model against the paper's eq. (13)."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from scipy.signal import cont2discrete

from cloudwing.common.errors import TrimError
from cloudwing.common.flight_model import pack_params
from cloudwing.common.linearisation import linearise, zoh
from cloudwing.common.trim import equilibrium_residual, solve_trim
from tests.distributed import cloudwing


def rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


@pytest.mark.parametrize("key", ["theta_rad", "elevator_rad", "throttle_nd"])
def test_trim_matches_umn_within_0p1_percent(trim, airframe, key):
    mine, umn = trim.as_dict()[key], airframe.trim_umn[key]
    assert rel(mine, umn) < 1e-3, f"{key}: {mine} vs UMN {umn} ({rel(mine, umn):.2e})"


@pytest.mark.parametrize("key", ["aileron_rad", "rudder_rad", "phi_rad"])
def test_trim_small_angles_sign_and_magnitude(trim, airframe, key):
    mine, umn = trim.as_dict()[key], airframe.trim_umn[key]
    assert np.sign(mine) == np.sign(umn)
    assert 0.5 < mine / umn < 2.0, f"{key}: {mine} vs UMN {umn}"


def test_trim_is_an_equilibrium(trim, airframe):
    res = equilibrium_residual(trim.state, trim.surfaces, pack_params(airframe))
    assert np.linalg.norm(res) < 1e-8, res


def test_trim_climb_has_the_requested_flight_path(airframe):
    t = solve_trim(airframe, airspeed_m_s=17.0, altitude_m=100.0, gamma_rad=0.05)
    assert t.theta_rad - t.alpha_rad == pytest.approx(0.05, abs=2e-4)
    assert t.throttle_nd > 0.6


def test_no_trim_at_3_mps(airframe):
    with pytest.raises(TrimError, match="no trim at 3 m/s"):
        solve_trim(airframe, airspeed_m_s=3.0, altitude_m=100.0)


def test_lon_rows_1_to_3_match_paper(models, airframe):
    lon, _ = models
    A_p, B_p = np.array(airframe.paper_A_KF), np.array(airframe.paper_B_KF)
    worst = {}
    for i in range(3):
        for j in range(4):
            a, p = lon.A[i, j], A_p[i, j]
            if p == 0.0:
                assert abs(a) < 1e-4, f"A[{i},{j}] = {a}, paper 0"
                continue
            tol = 0.03 if (i, j) in ((0, 2), (1, 2)) else 0.01  # -g*sin(theta0) terms
            assert rel(a, p) < tol, f"A[{i},{j}] = {a} vs paper {p} ({rel(a, p):.2%})"
            worst[i] = max(worst.get(i, 0.0), rel(a, p))
        assert rel(lon.B[i, 0], B_p[i]) < 0.01, f"B[{i}] = {lon.B[i, 0]} vs {B_p[i]}"


def test_lon_row_4_matches_paper_with_paper_altitude_form(models, airframe):
    lon, _ = models
    A_p, B_p = np.array(airframe.paper_A_KF), np.array(airframe.paper_B_KF)
    for j in range(4):
        assert rel(lon.A[3, j], A_p[3, j]) < 0.01, f"A[3,{j}] = {lon.A[3, j]} vs {A_p[3, j]}"
    assert rel(lon.B[3, 0], B_p[3]) < 0.01


def test_full_altitude_form_differs_as_notes_say(airframe, trim):
    lon, _ = linearise(airframe, trim, Ts_s=0.02, altitude_form="full")
    assert lon.A[3, 0] == pytest.approx(1.86e-2, rel=0.02)
    assert lon.B[3, 0] == pytest.approx(-2.0e-4, rel=0.05)


def test_zoh_agrees_with_scipy_cont2discrete(models):
    for m in models:
        Ad, Bd, *_ = cont2discrete((m.Ac, m.Bc, m.C, np.zeros((m.C.shape[0], m.m))), m.Ts_s,
                                   method="zoh")
        np.testing.assert_allclose(m.A, Ad, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(m.B, Bd, rtol=1e-12, atol=1e-14)
        # zoh() itself against an independent construction: A = e^(Ac Ts) from scipy's
        # expm of Ac alone, B = int_0^Ts e^(Ac s) ds Bc by adaptive quadrature (scipy's
        # cont2discrete shares zoh()'s block-exponential method, this does not)
        from scipy.integrate import quad_vec
        from scipy.linalg import expm

        A2, B2 = zoh(m.Ac, m.Bc, m.Ts_s)
        A_ref = expm(m.Ac * m.Ts_s)
        B_ref = quad_vec(lambda s, Ac=m.Ac: expm(Ac * s), 0.0, m.Ts_s, epsabs=1e-15,
                         epsrel=1e-13)[0] @ m.Bc
        np.testing.assert_allclose(A2, A_ref, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(B2, B_ref, rtol=1e-9, atol=1e-14)
        # and the semigroup property of an exact ZOH: two half steps are one step
        Ah, Bh = zoh(m.Ac, m.Bc, m.Ts_s / 2)
        np.testing.assert_allclose(Ah @ Ah, A2, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Ah @ Bh + Bh, B2, rtol=1e-12, atol=1e-14)


def test_lateral_model_shape_and_stable_modes(models):
    _, lat = models
    assert lat.A.shape == (4, 4) and lat.B.shape == (4, 2)
    # spiral mode near 1, roll and dutch roll inside the unit circle
    assert np.max(np.abs(np.linalg.eigvals(lat.A))) < 1.001


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return cloudwing(*args, timeout=120)


def test_cli_trim_json_has_the_documented_keys(airframe):
    out = run_cli("trim", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    for k in ("theta_rad", "elevator_rad", "throttle_nd", "aileron_rad", "rudder_rad",
              "phi_rad", "Ts_s", "A_lon", "B_lon", "C_lon", "A_lat", "B_lat", "C_lat"):
        assert k in data, k
    assert np.array(data["A_lon"]).shape == (4, 4)
    assert np.array(data["B_lat"]).shape == (4, 2)
    assert rel(data["theta_rad"], airframe.trim_umn["theta_rad"]) < 1e-3


def test_cli_trim_without_a_trim_exits_with_one_line():
    out = run_cli("trim", "--airspeed-mps", "3")
    assert out.returncode != 0
    assert "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "no trim" in out.stderr
