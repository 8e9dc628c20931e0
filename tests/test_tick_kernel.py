"""The Cloud's compiled tick (cloud_node/tick_kernel.py) is the Cloud's arithmetic.

The golden flights prove whole flights; these prove the pieces: the fused sensor half
equals the KFLN, PIDs and MPC objects run one by one from Python, bit for bit, on states
the flight never visits; a tick a caller keeps is never changed by a later one; and the
two formula changes it needed (the PID as a plain function, wrap_angle with ``%``) give
the bits the old ones gave.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from cloudwing.cloud_node import tick_kernel
from cloudwing.cloud_node.cloud import Cloud
from cloudwing.cloud_node.design import design, heading_ref_rad
from cloudwing.cloud_node.pid import Pid, PidState
from cloudwing.cloud_node.tick_kernel import _absolute_sequence
from cloudwing.common.airframe import load_named_airframe
from cloudwing.common.angles import wrap_angle
from cloudwing.common.flight_model import AIL, ELEV, THR
from cloudwing.common.linearisation import LON_Z
from cloudwing.common.measurement import N_MEASUREMENTS, Y_H, Y_P, Y_PHI, Y_PSI, Y_Q, Y_R, Y_THETA
from cloudwing.common.packets import SensorPacket
from cloudwing.common.scenario import load_scenario

SC = load_scenario("paper")
DESIGN = design(load_named_airframe(SC.flight.airframe), SC)
PSI_REF = heading_ref_rad(DESIGN, SC)
# the switches the compiled tick reads from its constants: the lateral loop's placement,
# eq. (8)'s d(k), and the two PIDs' limits (hit, and unequal, so that one read for the
# other shows)
VARIANTS = {"paper": {}, "lateral-onboard": {"lateral__placement": "onboard"},
            "no-d": {"mpc__disturbance_term": False},
            "limits-hit": {"outer__altitude__output_limit_deg": 0.02,
                           "outer__heading__output_limit_deg": 0.001}}


def _bits(a: object) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()


def _by_hand(c: Cloud, k: int, y: tuple[float, ...] | None) -> tuple:
    """The sensor half as the Cloud computed it before the fused kernel: each object's own
    Python entry point, in the order of paper-notes §11."""
    lon, lat = c.s_lon, c.s_lat
    d_lon, d_lat = c.d_lon.copy(), c.d_lat.copy()
    psi = c.psi_hat
    t0, p0, h0 = DESIGN.trim.theta_rad, DESIGN.trim.phi_rad, DESIGN.trim.altitude_m
    if y is not None:
        theta, phi = y[Y_THETA] - t0, y[Y_PHI] - p0
        d_lon[0], d_lat[0] = theta - lon.x[2], phi - lat.x[3]
        lon = c.kf_lon.correct(lon, np.array([y[Y_Q], theta, y[Y_H] - h0]), 1)
        lat = c.kf_lat.correct(lat, np.array([y[Y_P], y[Y_R], phi]), 1)
        psi = y[Y_PSI]
    h_hat = h0 - float(lon.x[LON_Z])
    h_ref = c.altitude_ref(k)
    ps_h, theta_ref = c.pid_h.step(c.ps_h, h_ref - h_hat, h_hat)
    ps_psi, phi_ref = c.ps_psi, 0.0                 # the UAV's own, when onboard
    if not c.lat_onboard:
        ps_psi, phi_ref = c.pid_psi.step(c.ps_psi, wrap_angle(PSI_REF - psi), psi)
    u_prev = c.u_kf - DESIGN.u0
    r_lon, r_lat = np.array([theta_ref]), np.array([phi_ref, 0.0])
    if not c.use_d:
        d_lon, d_lat = np.zeros(1), np.zeros(2)
    m_lon = c.mpc_lon.solve(lon.x[:LON_Z], u_prev[ELEV:AIL], r_lon, d_lon)
    u_lat = (np.zeros((DESIGN.N_B, 2)) if c.mpc_lat is None
             else c.mpc_lat.solve(lat.x, u_prev[AIL:THR], r_lat, d_lat).u_seq)
    seq = _absolute_sequence(DESIGN.u0, m_lon.u_seq, u_lat, DESIGN.N_B)
    return lon, lat, (ps_h, ps_psi, psi), (theta_ref, phi_ref, h_hat), seq


def _perturbed(seed: int, variant: str = "paper") -> Cloud:
    """A Cloud in a state of its own: estimate, covariance, integrators, last input."""
    rng = np.random.default_rng(seed)
    c = Cloud(DESIGN, SC.with_overrides(**VARIANTS[variant]))
    A = rng.normal(size=(4, 4)) * 0.1
    st = c.state()
    st.update(x_lon=rng.normal(size=4) * [0.01, 1e-4, 1e-4, 0.05],  # the MPC's box not hit
              P_lon=st["P_lon"] + A @ A.T, x_lat=rng.normal(size=4) * 1e-4,
              P_lat=st["P_lat"] + A.T @ A,
              pid_h=(float(rng.normal()) * 0.002, float(rng.normal()) * 0.05 + 100.0),
              pid_psi=(float(rng.normal()) * 0.002, PSI_REF + float(rng.normal()) * 0.003),
              psi_hat=PSI_REF + float(rng.normal()) * 0.003,
              d_lon=rng.normal(size=1) * 1e-3, d_lat=rng.normal(size=2) * 1e-3,
              u_kf=DESIGN.u0 + rng.normal(size=4) * [0.005, 0.005, 0.005, 0.0])
    c.restore(st)
    return c


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("with_y", [True, False])
def test_the_fused_sensor_half_is_the_objects_arithmetic_bit_for_bit(seed, with_y, variant):
    c = _perturbed(seed, variant)
    rng = np.random.default_rng(100 + seed)
    tr = DESIGN.trim
    y0 = np.zeros(N_MEASUREMENTS)
    y0[[Y_PHI, Y_THETA, Y_PSI, Y_H]] = tr.phi_rad, tr.theta_rad, PSI_REF, tr.altitude_m
    y = tuple(float(v) for v in y0 + rng.normal(size=N_MEASUREMENTS) * 1e-4)
    k = int(rng.integers(0, 400))            # before the reference's first step
    lon, lat, pids, refs, seq = _by_hand(c, k, y if with_y else None)
    s, kseq, *krefs = tick_kernel.sensor_tick(c._kc, c._s, y if with_y else tick_kernel.NO_Y,
                                              with_y, c.altitude_ref(k))
    assert _bits(krefs) == _bits(refs)                     # theta_ref, phi_ref, h_hat
    ct = c.on_sensor(k, SensorPacket("uav1", k, 0, y, -1, 0) if with_y else None)
    assert ct.solver_status == "solved_closed_form" and ct.mu == int(with_y)
    assert _bits(ct.s) == _bits(s) and _bits(ct.seq) == _bits(kseq)
    for got, want in ((ct.x_lon, lon.x), (ct.P_lon, lon.P), (ct.x_lat, lat.x),
                      (ct.P_lat, lat.P), (ct.seq, seq)):
        assert _bits(got) == _bits(want)
    assert _bits([*c.ps_h, *c.ps_psi, c.psi_hat]) == _bits([*pids[0], *pids[1], pids[2]])
    du = np.abs(seq[0, :THR] - c.u_kf[:THR])
    assert np.all(du < DESIGN.du_max_rad)       # a move inside the box: P(k) tells
    if variant == "limits-hit":                 # each PID at its own limit
        assert abs(refs[0]) == c.pid_h.limit and abs(refs[1]) == c.pid_psi.limit
    if variant == "lateral-onboard":            # no heading loop, trim aileron and rudder
        assert refs[1] == 0.0 and _bits(seq[:, AIL:THR]) == _bits(
            np.tile(DESIGN.u0[AIL:THR], (DESIGN.N_B, 1)))


def test_the_ack_half_is_the_kflns_prediction_bit_for_bit():
    c = _perturbed(7)
    c.on_sensor(3, None)
    lon, lat, psi = c.s_lon, c.s_lat, c.psi_hat
    bt = c.on_ack(3, 3)
    du = bt.u_kf - DESIGN.u0
    want_lon = c.kf_lon.predict(lon, du[ELEV:AIL])
    want_lat = c.kf_lat.predict(lat, du[AIL:THR])
    theta, phi = DESIGN.trim.theta_rad + want_lon.x[2], DESIGN.trim.phi_rad + want_lat.x[3]
    want_psi = wrap_angle(psi + SC.flight.Ts_s * (want_lon.x[1] * math.sin(phi)
                                                  + want_lat.x[2] * math.cos(phi))
                          / math.cos(theta))
    assert _bits(bt.x_lon_prior) == _bits(want_lon.x) and _bits(c.s_lon.P) == _bits(want_lon.P)
    assert _bits(bt.x_lat_prior) == _bits(want_lat.x) and _bits(c.s_lat.P) == _bits(want_lat.P)
    assert _bits(c.psi_hat) == _bits(want_psi) and _bits(c.u_kf) == _bits(bt.u_kf)


def test_a_kept_tick_is_never_changed_by_later_ones():
    """Ticks are views of a state vector that is new at every half tick (copy on write),
    so a campaign or a recorder may keep them."""
    c = Cloud(DESIGN, SC)
    y = tuple(0.01 * i for i in range(N_MEASUREMENTS))
    ct = c.on_sensor(0, SensorPacket("uav1", 0, 0, y, -1, 0))
    bt = c.on_ack(0, 0)
    kept = [_bits(a) for a in (ct.x_lon, ct.P_lon, ct.x_lat, ct.P_lat, ct.seq,
                               bt.x_lon_prior, bt.x_lat_prior, bt.P_lon_prior_diag)]
    for k in range(1, 30):
        c.on_sensor(k, SensorPacket("uav1", k, 0, y, 0, 0) if k % 3 else None)
        c.on_ack(k, k if k % 2 else -1)
    st = c.state()
    c.restore({**st, "x_lon": st["x_lon"] + 1.0})          # and a restore writes anew
    assert kept == [_bits(a) for a in (ct.x_lon, ct.P_lon, ct.x_lat, ct.P_lat, ct.seq,
                                       bt.x_lon_prior, bt.x_lat_prior, bt.P_lon_prior_diag)]


def test_the_constants_vector_refuses_a_model_of_another_size():
    c = Cloud(DESIGN, SC)
    kf = type(c.kf_lon)(np.eye(3), np.ones((3, 1)), np.ones((2, 3)), np.eye(3), np.eye(2))
    with pytest.raises(ValueError, match="A_lon of shape"):
        tick_kernel.constants(kf, c.kf_lat, DESIGN.u0, (0.0, 0.0, 100.0), 0.02, 0.0, c.pid_h,
                              c.pid_psi, False, True, None, DESIGN.N_B)


def _fmod_wrap(a: float) -> float:
    """wrap_angle as it was (math.fmod), for the comparison."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def test_wrap_angle_gives_the_bits_math_fmod_gave():
    rng = np.random.default_rng(0)
    vals = [0.0, -0.0, 5e-324, -5e-324, 1e300, -1e300, *rng.uniform(-50, 50, 20000),
            *(k * math.pi + e for k in range(-40, 41) for e in (-1e-15, 0.0, 1e-15))]
    want = [struct.pack("d", _fmod_wrap(float(v))) for v in vals]
    assert [struct.pack("d", wrap_angle(float(v))) for v in vals] == want
    assert [struct.pack("d", tick_kernel._wrap(float(v))) for v in vals] == want  # compiled
    assert math.isnan(wrap_angle(math.nan)) and math.isnan(wrap_angle(math.inf))


def _old_pid(p: Pid, s: PidState, error: float, meas: float) -> tuple[PidState, float]:
    """Pid.step as it was, with ``limit`` None for none."""
    deriv = 0.0
    if p.kd != 0.0 and not math.isnan(s.last_measurement):
        deriv = -(meas - s.last_measurement) / p.Ts
    integral = s.integral + p.ki * p.Ts * error
    out = p.kp * error + integral + p.kd * deriv
    if p.limit is not None:
        if out > p.limit:
            out = p.limit
            if error > 0.0:
                integral = s.integral
        elif out < -p.limit:
            out = -p.limit
            if error < 0.0:
                integral = s.integral
    return PidState(integral, meas), out


@pytest.mark.parametrize("limit", [None, 0.2])
def test_the_pid_function_gives_the_bits_the_method_gave(limit):
    rng = np.random.default_rng(1)
    p = Pid(0.8, 0.3, 0.05, 0.02, limit)
    s_new = s_old = PidState()
    c_int, c_last = 0.0, math.nan                   # the compiled function, alongside
    for e, m in rng.normal(size=(500, 2)):
        s_new, o_new = p.step(s_new, float(e), float(m))
        s_old, o_old = _old_pid(p, s_old, float(e), float(m))
        c_int, c_last, o_c = tick_kernel._pid(p.kp, p.ki, p.kd, p.Ts, p.bound, c_int, c_last,
                                              float(e), float(m))
        want = struct.pack("3d", *s_old, o_old)
        assert struct.pack("3d", *s_new, o_new) == want
        assert struct.pack("3d", c_int, c_last, o_c) == want
