"""The Cloud's control stack for one UAV, transport-free (Fig. 1).

One tick, in the order NOTES §11 gives:
``on_sensor(k, y or None)``: KFLN correction gated by mu(k) -> outer PIDs -> inner MPC (or
LQ) -> the input sequence P(k) to send;
``on_ack(k, acked_tick)``: Bc (Algorithm 1) -> u_KF(k) -> KFLN prediction to k+1.

The design (trim, linearisation, gains) is derived from the shared airframe model at
start-up by :func:`design`; no matrix is typed in.  Every signal worth logging is kept
in ``self.telemetry`` after each call.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from cloud_node.controller_buffer import ControllerBuffer
from cloud_node.kfln import Kfln, KflnState
from cloud_node.lqg import LqServo, LqTracker, match_rho, rise_time
from cloud_node.mpc import Mpc
from cloud_node.pid import Pid, PidState
from common.airframe import Airframe
from common.linearisation import LinearModel, linearise
from common.measurement import Y_H, Y_P, Y_PHI, Y_PSI, Y_Q, Y_R, Y_THETA
from common.reference import AltitudeReference
from common.scenario import LqgSettings, MpcSettings, PidSettings, Scenario
from common.smallmat import matvec
from common.trim import Trim, solve_trim

# inputs carried by a control packet, absolute: elevator, aileron, rudder [rad], throttle
N_INPUTS = 4
C_THETA = np.array([[0.0, 0.0, 1.0]])                          # MPC lon output (paper)
C_LAT_TRACK = np.array([[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]])   # phi, v
C_H = np.array([[0.0, 0.0, 0.0, -1.0]])                        # altitude = -z_down (servo)


def wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class CloudDesign:
    trim: Trim
    lon: LinearModel          # (w, q, theta, z_down), elevator
    lat: LinearModel          # (v, p, r, phi), (aileron, rudder)
    u0: np.ndarray            # trim inputs (elevator, aileron, rudder, throttle)
    key: tuple = ()           # its cache key: the gain designs below are cached by it


_DESIGNS: dict[tuple, CloudDesign] = {}


def design(af: Airframe, sc: Scenario) -> CloudDesign:
    """Trim and linearise the nominal airframe at the scenario's condition (cached)."""
    f = sc.flight
    key = (af.source, f.airspeed_mps, f.trim_altitude_m, f.gamma_rad, f.Ts_s)
    if key not in _DESIGNS:
        trim = solve_trim(af, airspeed_m_s=f.airspeed_mps, altitude_m=f.trim_altitude_m,
                          gamma_rad=f.gamma_rad)
        lon, lat = linearise(af, trim, Ts_s=f.Ts_s, altitude_form="paper")
        _DESIGNS[key] = CloudDesign(trim=trim, lon=lon, lat=lat, u0=trim.surfaces.copy(),
                                    key=key)
    return _DESIGNS[key]


def _lon_mpc(d: CloudDesign, m: MpcSettings) -> Mpc:
    lim = math.radians(m.u_limit_deg)
    du = math.radians(m.du_limit_dps) * d.lon.Ts_s if m.du_constraint else None
    e0 = d.u0[0]
    return Mpc(d.lon.A[:3, :3], d.lon.B[:3], C_THETA, Np=m.Np, Nc=m.Nc,
               qy=np.array([m.qy_theta]), r_du=np.array([m.r_du_elevator]),
               u_min=np.array([-lim - e0]), u_max=np.array([lim - e0]),
               du_max=None if du is None else np.array([du]), solver=m.solver,  # type: ignore
               eps=m.osqp_eps)


def _lat_mpc(d: CloudDesign, m: MpcSettings) -> Mpc:
    lim = math.radians(m.u_limit_deg)
    du = math.radians(m.du_limit_dps) * d.lat.Ts_s if m.du_constraint else None
    u0 = d.u0[1:3]
    return Mpc(d.lat.A, d.lat.B, C_LAT_TRACK, Np=m.Np, Nc=m.Nc,
               qy=np.array([m.qy_phi, m.qy_v]), r_du=np.array([m.r_du_aileron, m.r_du_rudder]),
               u_min=-lim - u0, u_max=lim - u0,
               du_max=None if du is None else np.array([du, du]), solver=m.solver,  # type: ignore
               eps=m.osqp_eps)


def _step_rise(A: np.ndarray, B: np.ndarray, C: np.ndarray, Ts: float, ctrl, r: np.ndarray,
               steps: int = 400) -> float:
    """Rise time of C x towards r[0] in the nominal linear closed loop of ``ctrl``."""
    x = np.zeros(A.shape[0])
    u = np.zeros(B.shape[1])
    y = np.empty(steps)
    for k in range(steps):
        u = ctrl(x, u, r)
        x = A @ x + B @ u
        y[k] = (C @ x)[0]
    return rise_time(y, r[0], Ts)


@lru_cache(maxsize=64)
def _lq_rho(d_key: tuple, axis: str, m: MpcSettings, lq: LqgSettings) -> float:
    """rho giving the LQ the MPC's nominal rise time (see cloud_node.lqg)."""
    d = _DESIGNS[d_key]
    Ts = d.lon.Ts_s
    if axis == "lon":
        A, B, C, q = d.lon.A[:3, :3], d.lon.B[:3], C_THETA, np.array([lq.q_theta])
        mpc = _lon_mpc(d, m)
        r = np.array([0.01])
    else:
        A, B, C, q = d.lat.A, d.lat.B, C_LAT_TRACK, np.array([lq.q_phi, lq.q_v])
        mpc = _lat_mpc(d, m)
        r = np.array([0.01, 0.0])
    t_mpc = _step_rise(A, B, C, Ts, lambda x, u, rr: mpc.solve(x, u, rr, np.zeros_like(rr))
                       .u_seq[0], r)

    def lq_rise(t: LqTracker) -> float:
        return _step_rise(A, B, C, Ts, lambda x, u, rr: t.control(x, rr), r)

    return match_rho(lambda rho: LqTracker(A, B, C, q, rho), lq_rise, t_mpc)


def _altitude_step_rise(lon: LinearModel, step_m: float,
                        control: Callable[[np.ndarray], np.ndarray], steps: int = 1500) -> float:
    """Nominal rise time of an altitude step on the linear model, perfect state;
    ``control(x)`` is the (stateful) controller, called once per tick."""
    A, B = lon.A, lon.B
    x = np.zeros(A.shape[0])
    h = np.empty(steps)
    for k in range(steps):
        x = A @ x + B @ control(x)
        h[k] = -x[3]
    return rise_time(h, step_m, lon.Ts_s)


def _cascade_rise(d: CloudDesign, alt: PidSettings, m: MpcSettings, step_m: float) -> float:
    """Nominal altitude-step rise time of PID -> MPC."""
    lim = None if alt.output_limit_deg is None else math.radians(alt.output_limit_deg)
    pid = Pid(alt.kp * alt.gain_scale(), alt.ki * alt.gain_scale(), alt.kd * alt.gain_scale(),
              d.lon.Ts_s, lim)
    mpc = _lon_mpc(d, m)
    ps, u = PidState(), np.zeros(1)

    def control(x: np.ndarray) -> np.ndarray:
        nonlocal ps, u
        ps, theta_ref = pid.step(ps, step_m + x[3], -x[3])
        u = mpc.solve(x[:3], u, np.array([theta_ref]), np.zeros(1)).u_seq[0]
        return u
    return _altitude_step_rise(d.lon, step_m, control)


def _servo_rise(servo: LqServo, lon: LinearModel, step_m: float) -> float:
    xi = 0.0

    def control(x: np.ndarray) -> np.ndarray:
        nonlocal xi
        u = servo.control(x, xi, step_m)
        xi = servo.integrate(xi, x, step_m)
        return u
    return _altitude_step_rise(lon, step_m, control)


@lru_cache(maxsize=64)
def _servo_rho(d_key: tuple, alt: PidSettings, m: MpcSettings, lq: LqgSettings) -> float:
    """rho giving the altitude servo the MPC cascade's nominal altitude rise time (cached:
    the key is only what the design depends on, not the flight's seed or network)."""
    d = _DESIGNS[d_key]
    target = _cascade_rise(d, alt, m, lq.servo_match_step_m)
    return match_rho(lambda rho: LqServo(d.lon.A, d.lon.B, C_H, d.lon.Ts_s, lq.servo_q_h,
                                         lq.servo_q_int, rho),
                     lambda sv: _servo_rise(sv, d.lon, lq.servo_match_step_m), target)


class Cloud:
    """KFLN + PID + MPC/LQ + Bc for one UAV.  ``controller``: mpc, lqg-hold, lqg-zero."""

    def __init__(self, af: Airframe, sc: Scenario) -> None:
        d = design(af, sc)
        self.d, self.sc = d, sc
        self.Ts = sc.flight.Ts_s
        self.kind = sc.controller
        k = sc.kfln
        self.kf_lon = Kfln(d.lon.A, d.lon.B, d.lon.C, np.diag(k.process_noise_lon),
                           np.diag(k.measurement_noise_lon))
        self.kf_lat = Kfln(d.lat.A, d.lat.B, d.lat.C, np.diag(k.process_noise_lat),
                           np.diag(k.measurement_noise_lat))
        self.s_lon: KflnState = self.kf_lon.initial()
        self.s_lat: KflnState = self.kf_lat.initial()
        alt, hdg = sc.outer.altitude, sc.outer.heading

        def lim(p: PidSettings) -> float | None:
            return None if p.output_limit_deg is None else math.radians(p.output_limit_deg)

        self.pid_h = Pid(alt.kp * alt.gain_scale(), alt.ki * alt.gain_scale(),
                         alt.kd * alt.gain_scale(), self.Ts, lim(alt))
        self.pid_psi = Pid(hdg.kp, hdg.ki, hdg.kd, self.Ts, lim(hdg))
        self.ps_h, self.ps_psi = PidState(), PidState()
        m = sc.mpc
        if self.kind == "mpc":
            self.mpc_lon, self.mpc_lat = _lon_mpc(d, m), _lat_mpc(d, m)
            n_b = m.buffer_length or m.Np
        else:
            d_key = d.key
            lq = sc.lqg
            rho_lon = lq.rho_lon if lq.match == "fixed" else _lq_rho(d_key, "lon", m, lq)
            rho_lat = lq.rho_lat if lq.match == "fixed" else _lq_rho(d_key, "lat", m, lq)
            self.lq_lon = LqTracker(d.lon.A[:3, :3], d.lon.B[:3], C_THETA,
                                    np.array([lq.q_theta]), rho_lon)
            self.lq_lat = LqTracker(d.lat.A, d.lat.B, C_LAT_TRACK,
                                    np.array([lq.q_phi, lq.q_v]), rho_lat)
            n_b = 1 if self.kind.endswith("-hold") else 2
            self.servo: LqServo | None = None
            self.xi = 0.0
            if self.kind.startswith("lqg-servo"):
                rho = lq.rho_lon if lq.match == "fixed" else _servo_rho(
                    d_key, sc.outer.altitude, sc.mpc, lq)
                self.servo = LqServo(d.lon.A, d.lon.B, C_H, self.Ts, lq.servo_q_h,
                                     lq.servo_q_int, rho)
        self.N_B = n_b
        self.u_limit = math.radians(m.u_limit_deg)
        self.bc = ControllerBuffer(n_b, d.u0, sync_late=sc.network.bc_sync_late,
                                   follow_reports=sc.network.bc_sync_from_sensor)
        self.u_kf = d.u0.copy()                    # absolute, what the actuator applied last
        self.d_lon = np.zeros(1)                   # disturbance terms of eq. (8)
        self.d_lat = np.zeros(2)                   # (phi, v); v is not measured: d_v = 0
        self.psi_hat = d.trim.psi_rad
        self._theta0, self._phi0, self._h0 = d.trim.theta_rad, d.trim.phi_rad, d.trim.altitude_m
        self.psi_ref = (d.trim.psi_rad if sc.reference.heading_deg is None
                        else math.radians(sc.reference.heading_deg))
        self._href = AltitudeReference(sc)
        self._seq = np.tile(d.u0, (n_b, 1))
        self._y_lon, self._y_lat = np.zeros(3), np.zeros(3)
        self._r_lon, self._r_lat = np.zeros(1), np.zeros(2)
        self._zero1, self._zero2 = np.zeros(1), np.zeros(2)
        self.telemetry: dict[str, object] = {}
        self.sync_from_sensor = sc.network.bc_sync_from_sensor
        self.resyncs = 0

    # ---------------------------------------------------------------- references
    def altitude_ref(self, k: int) -> float:
        return self._href(k)

    # ---------------------------------------------------------------- one tick
    def _resync(self, k: int, ba_tick: int, ba_index: int) -> None:
        """What Ba applied at k-1, as the sensor packet reports it: fix u_KF and the prior.

        The prediction to k used u_KF(k-1); if Ba applied something else (an ACK was lost),
        the linear model says the prior is off by B (u_applied - u_KF): add it, and put Bc
        in step with Ba.  Only with ``network.bc_sync_from_sensor``.
        """
        u_applied = self.bc.reported(ba_tick, ba_index)
        if u_applied is None:
            return
        du = u_applied - self.u_kf
        if not np.any(du):
            return
        self.resyncs += 1
        self.s_lon = KflnState(self.s_lon.x + matvec(self.kf_lon.B, du[0:1]), self.s_lon.P)
        self.s_lat = KflnState(self.s_lat.x + matvec(self.kf_lat.B, du[1:3]), self.s_lat.P)
        self.u_kf = u_applied.copy()
        self.bc.resync(k, ba_tick)

    def on_sensor(self, k: int, y: np.ndarray | None,
                  ba_report: tuple[int, int] | None = None) -> np.ndarray:
        """Correct with y(k) if it arrived (mu = 1), then compute P(k): (N_B, 4) absolute.

        ``ba_report``: (packet tick, element) Ba applied at k-1, carried by the sensor packet.
        """
        d = self.d
        mu = 0 if y is None else 1
        if ba_report is not None and self.sync_from_sensor:
            self._resync(k, *ba_report)
        if y is not None:
            yv = y.tolist()                    # Python floats: cheaper than numpy scalars
            y_lon, y_lat = self._y_lon, self._y_lat
            y_lon[0], y_lon[1], y_lon[2] = yv[Y_Q], yv[Y_THETA] - self._theta0, yv[Y_H] - self._h0
            y_lat[0], y_lat[1], y_lat[2] = yv[Y_P], yv[Y_R], yv[Y_PHI] - self._phi0
            # eq. (8): d(k) = y_p(k) - y_hat(k|k-1), from the prior before correcting
            self.d_lon[0] = y_lon[1] - self.s_lon.x[2]
            self.d_lat[0] = y_lat[2] - self.s_lat.x[3]
            self.s_lon = self.kf_lon.correct(self.s_lon, y_lon, 1)
            self.s_lat = self.kf_lat.correct(self.s_lat, y_lat, 1)
            self.psi_hat = yv[Y_PSI]
        x_lon, x_lat = self.s_lon.x, self.s_lat.x
        # the a-posteriori estimate of tick k, kept for the recorder (on_ack moves on)
        self.s_lon_post, self.s_lat_post = x_lon, x_lat
        self.P_lon_post_diag = self.s_lon.P.diagonal()
        self.P_lat_post_diag = self.s_lat.P.diagonal()
        self.psi_hat_post = self.psi_hat
        h_hat = self._h0 - float(x_lon[3])
        h_ref = self.altitude_ref(k)
        self.ps_h, theta_ref = self.pid_h.step(self.ps_h, h_ref - h_hat, h_hat)
        self.ps_psi, phi_ref = self.pid_psi.step(self.ps_psi, wrap(self.psi_ref - self.psi_hat),
                                                 self.psi_hat)
        u_prev = self.u_kf - d.u0
        seq = self._seq = np.empty((self.N_B, N_INPUTS))
        seq[:, 3] = d.u0[3]
        status = ""
        r_lon, r_lat = self._r_lon, self._r_lat
        r_lon[0], r_lat[0] = theta_ref, phi_ref
        if self.kind == "mpc":
            use_d = self.sc.mpc.disturbance_term
            res_lon = self.mpc_lon.solve(x_lon[:3], u_prev[0:1], r_lon,
                                         self.d_lon if use_d else self._zero1)
            res_lat = self.mpc_lat.solve(x_lat, u_prev[1:3], r_lat,
                                         self.d_lat if use_d else self._zero2)
            seq[:, 0] = d.u0[0] + res_lon.u_seq[: self.N_B, 0]
            seq[:, 1:3] = d.u0[1:3] + res_lat.u_seq[: self.N_B]
            status = res_lon.status
        else:
            lim = self.u_limit
            if self.servo is not None:        # altitude directly; the PID's theta_ref unused
                h_ref_dev = h_ref - self._h0
                u_lon = self.servo.control(x_lon, self.xi, h_ref_dev)
                self.xi = self.servo.integrate(self.xi, x_lon, h_ref_dev)
            else:
                u_lon = self.lq_lon.control(x_lon[:3], r_lon)
            u_lat = self.lq_lat.control(x_lat, r_lat)
            seq[0, 0] = d.u0[0] + u_lon[0]
            seq[0, 1:3] = d.u0[1:3] + u_lat
            np.clip(seq[0, :3], -lim, lim, out=seq[0, :3])   # saturation at the servo
            if self.N_B > 1:                                 # zero-input: back to trim
                seq[1:, :3] = d.u0[:3]
        self.telemetry = {"tick": k, "mu": mu, "h_ref_m": h_ref, "h_hat_m": h_hat,
                          "theta_ref_rad": self._theta0 + theta_ref,
                          "phi_ref_rad": self._phi0 + phi_ref, "solver_status": status}
        return seq

    def on_ack(self, k: int, acked_tick: int) -> None:
        """Bc with the ACK of tick k (acked_tick = k: ACK = 1), then predict to k+1."""
        u_kf = self.bc.step(k, self._seq, None, acked_tick)
        self.u_kf = u_kf
        du = u_kf - self.d.u0
        self.s_lon = self.kf_lon.predict(self.s_lon, du[0:1])
        self.s_lat = self.kf_lat.predict(self.s_lat, du[1:3])
        x = self.s_lat.x
        # heading between measurements: psi_dot = (q sin(phi) + r cos(phi)) / cos(theta)
        theta = self._theta0 + self.s_lon.x[2]
        phi = self._phi0 + x[3]
        self.psi_hat = wrap(self.psi_hat + self.Ts * (self.s_lon.x[1] * math.sin(phi)
                                                      + x[2] * math.cos(phi)) / math.cos(theta))
        self.telemetry["ack"] = int(acked_tick == k)
        self.telemetry["bc_index"] = self.bc.index
