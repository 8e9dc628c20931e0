"""The Cloud's control stack for one UAV, transport-free (Fig. 1).

One tick, in the order NOTES §11 gives:
``on_sensor(k, packet or None)``: KFLN correction gated by mu(k) (eq. (11)) -> outer
PIDs -> inner MPC (eq. (3)-(9)) or LQ -> the input sequence P(k), as a :class:`CloudTick`;
``on_ack(k, acked_tick)``: Bc (Algorithm 1) -> u_KF(k) -> KFLN prediction to k+1
(eq. (12)), as a :class:`BcTick`.

Everything the Cloud designs before flying is in a :class:`cloud_node.design.CloudDesign`;
this class holds only the state that changes from tick to tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cloudwing.cloud_node.controller_buffer import ControllerBuffer
from cloudwing.cloud_node.design import (
    CloudDesign,
    heading_ref_rad,
    lat_kfln,
    lat_mpc,
    lon_kfln,
    lon_mpc,
    lq_lat,
    lq_lon,
    lq_servo,
    outer_pid,
)
from cloudwing.cloud_node.kfln import KflnState, _correct, _predict
from cloudwing.cloud_node.mpc import _closed_form_step
from cloudwing.cloud_node.pid import PidState
from cloudwing.common.angles import wrap_angle
from cloudwing.common.flight_model import AIL, ELEV, RUD, THR
from cloudwing.common.kernels import njit
from cloudwing.common.linearisation import LAT_PHI, LAT_R, LON_Q, LON_THETA, LON_Z
from cloudwing.common.measurement import Y_H, Y_P, Y_PHI, Y_PSI, Y_Q, Y_R, Y_THETA
from cloudwing.common.packets import ControlPacket, SensorPacket
from cloudwing.common.reference import AltitudeReference
from cloudwing.common.scenario import Scenario
from cloudwing.common.smallmat import matvec

N_INPUTS = 4     # a control packet's row: elevator, aileron, rudder [rad], throttle


@dataclass(slots=True)
class CloudTick:
    """What ``on_sensor`` computed at tick k (the a-posteriori estimate of tick k)."""
    tick: int
    mu: int
    seq: np.ndarray               # P(k): (N_B, 4) absolute inputs
    h_ref_m: float
    h_hat_m: float
    theta_ref_rad: float          # absolute (trim + the altitude PID's output)
    phi_ref_rad: float
    psi_hat_rad: float
    x_lon: np.ndarray             # deviations from trim (w, q, theta, z_down)
    x_lat: np.ndarray             # (v, p, r, phi)
    P_lon: np.ndarray             # their covariances (never modified: the KFLN makes new)
    P_lat: np.ndarray
    solver_status: str            # the longitudinal MPC's, "" for the LQ

    @property
    def P_lon_diag(self) -> np.ndarray:
        return self.P_lon.diagonal()

    @property
    def P_lat_diag(self) -> np.ndarray:
        return self.P_lat.diagonal()


@dataclass(slots=True)
class BcTick:
    """What ``on_ack`` did at tick k: Bc's state and u_KF(k) the KFLN predicts with."""
    tick: int
    acked_tick: int               # -1: no ACK of tick k arrived
    ack: int                      # ACK(k) of Algorithm 1
    bc_tick: int
    bc_index: int
    u_kf: np.ndarray              # absolute
    x_lon_prior: np.ndarray       # the KFLN's prediction x_hat(k+1|k) made with u_KF(k)
    x_lat_prior: np.ndarray
    P_lon_prior_diag: np.ndarray


@njit(cache=True)
def _absolute_sequence(u0: np.ndarray, lon: np.ndarray, lat: np.ndarray,
                       n_b: int) -> np.ndarray:
    """P(k): trim + the first N_B moves of both axes; throttle held at trim."""
    seq = np.empty((n_b, N_INPUTS))
    for j in range(n_b):
        seq[j, ELEV] = u0[ELEV] + lon[j, 0]
        seq[j, AIL] = u0[AIL] + lat[j, 0]
        seq[j, RUD] = u0[RUD] + lat[j, 1]
        seq[j, THR] = u0[THR]
    return seq


@njit(cache=True)
def _correct_axes(yv: tuple, x_lon: np.ndarray, P_lon: np.ndarray, C_lon: np.ndarray,
                  R_lon: np.ndarray, x_lat: np.ndarray, P_lat: np.ndarray, C_lat: np.ndarray,
                  R_lat: np.ndarray, d_lon: np.ndarray, d_lat: np.ndarray, theta0: float,
                  phi0: float, h0: float) -> tuple:
    """Eq. (12) with mu = 1 on both axes from y(k), and eq. (8)'s d(k) = y_p(k) -
    y_hat(k|k-1) from the priors (into ``d_lon``, ``d_lat``): one compiled call, the
    KFLN's own arithmetic (:func:`cloud_node.kfln._correct`)."""
    theta, phi = yv[Y_THETA] - theta0, yv[Y_PHI] - phi0
    y_lon, y_lat = np.empty(3), np.empty(3)
    y_lon[0], y_lon[1], y_lon[2] = yv[Y_Q], theta, yv[Y_H] - h0
    y_lat[0], y_lat[1], y_lat[2] = yv[Y_P], yv[Y_R], phi
    d_lon[0] = theta - x_lon[LON_THETA]
    d_lat[0] = phi - x_lat[LAT_PHI]
    xl, Pl = _correct(x_lon, P_lon, y_lon, C_lon, R_lon)
    xa, Pa = _correct(x_lat, P_lat, y_lat, C_lat, R_lat)
    return xl, Pl, xa, Pa


@njit(cache=True)
def _predict_axes(x_lon: np.ndarray, P_lon: np.ndarray, A_lon: np.ndarray, B_lon: np.ndarray,
                  Q_lon: np.ndarray, x_lat: np.ndarray, P_lat: np.ndarray, A_lat: np.ndarray,
                  B_lat: np.ndarray, Q_lat: np.ndarray, du: np.ndarray, psi_hat: float,
                  Ts: float, theta0: float, phi0: float) -> tuple:
    """Eq. (11) on both axes with u_KF(k) (``du``: from trim), and the heading carried
    between measurements, psi_dot = (q sin(phi) + r cos(phi)) / cos(theta) (not wrapped)."""
    xl, Pl = _predict(x_lon, P_lon, du[ELEV:AIL], A_lon, B_lon, Q_lon)
    xa, Pa = _predict(x_lat, P_lat, du[AIL:THR], A_lat, B_lat, Q_lat)
    theta = theta0 + xl[LON_THETA]
    phi = phi0 + xa[LAT_PHI]
    psi = psi_hat + Ts * (xl[LON_Q] * math.sin(phi) + xa[LAT_R] * math.cos(phi)) / math.cos(theta)
    return xl, Pl, xa, Pa, psi


@njit(cache=True)
def _mpc_sequence(u0: np.ndarray, u_kf: np.ndarray, n_b: int, x_lon: np.ndarray,
                  r_lon: np.ndarray, d_lon: np.ndarray, Kx: np.ndarray, Ku: np.ndarray,
                  Kr: np.ndarray, H: np.ndarray, u_min: np.ndarray, u_max: np.ndarray,
                  du_max: np.ndarray, has_du: bool, Np: int, with_lat: bool,
                  x_lat: np.ndarray, r_lat: np.ndarray, d_lat: np.ndarray, Kx_a: np.ndarray,
                  Ku_a: np.ndarray, Kr_a: np.ndarray, H_a: np.ndarray, u_min_a: np.ndarray,
                  u_max_a: np.ndarray, du_max_a: np.ndarray, has_du_a: bool,
                  Np_a: int) -> np.ndarray:
    """P(k) from the N_c = 1 MPCs of both axes (eq. (3)-(9), the exact box QP of
    :func:`cloud_node.mpc._closed_form_step`) in one compiled call; without ``with_lat``
    (the lateral loop onboard) trim aileron and rudder, and the ``_a`` arguments unread."""
    u_prev = u_kf - u0
    lon = _closed_form_step(Kx, Ku, Kr, H, x_lon[:LON_Z], u_prev[ELEV:AIL], r_lon, d_lon,
                            u_min, u_max, du_max, has_du, Np)
    if with_lat:
        la = _closed_form_step(Kx_a, Ku_a, Kr_a, H_a, x_lat, u_prev[AIL:THR], r_lat, d_lat,
                               u_min_a, u_max_a, du_max_a, has_du_a, Np_a)
    else:
        la = np.zeros((n_b, 2))
    return _absolute_sequence(u0, lon, la, n_b)


# issue #10: the scenario keys a flying Cloud may change (``cloudwing cloud set``): the MPC's
# horizon and weights and the outer PIDs.  Everything else (the linear models, the KFLN,
# N_B, limits) is the design the state (KFLN, Bc, Ba) was built with.
IN_FLIGHT = ("mpc.Nc", "mpc.qy_theta", "mpc.r_du_elevator", "mpc.qy_phi", "mpc.qy_v",
             "mpc.r_du_aileron", "mpc.r_du_rudder", "mpc.disturbance_term", "mpc.solver",
             "mpc.osqp_eps", "outer.altitude.*", "outer.heading.*")


LATERAL_KEYS = ("mpc.qy_phi", "mpc.qy_v", "mpc.r_du_aileron", "mpc.r_du_rudder",
                "outer.heading.*")    # what the onboard lateral loop owns (issue #14)


def _matches(key: str, patterns: tuple[str, ...]) -> bool:
    return any(key == k or (k.endswith(".*") and key.startswith(k[:-1])) for k in patterns)


def in_flight(key: str) -> bool:
    return _matches(key, IN_FLIGHT)


def lateral_key(key: str) -> bool:
    """A key of the lateral loop: with the loop onboard, not the Cloud's to change."""
    return _matches(key, LATERAL_KEYS)


class Cloud:
    """KFLN + PID + MPC/LQ + Bc for one UAV."""

    def __init__(self, d: CloudDesign, sc: Scenario, uav_id: str = "uav1",
                 seed: int | None = None) -> None:
        self.d, self.sc, self.uav_id = d, sc, uav_id
        self.Ts = sc.flight.Ts_s
        self.Ts_ns = int(round(self.Ts * 1e9))
        self.kind = sc.controller
        self.N_B = d.N_B
        self.kf_lon, self.kf_lat = lon_kfln(d, sc.kfln), lat_kfln(d, sc.kfln)
        self.s_lon: KflnState = self.kf_lon.initial()
        self.s_lat: KflnState = self.kf_lat.initial()
        self.ps_h, self.ps_psi = PidState(), PidState()
        # issue #14: with the lateral loop onboard the Cloud commands only the elevator;
        # its packets carry trim aileron and rudder, which the UAV replaces with its own
        self.lat_onboard = sc.lateral.placement == "onboard"
        self.switch(self.controllers(sc))       # PIDs and MPCs: what a reconfiguration makes
        self.lq_lon = lq_lon(d, sc.lqg, d.rho_lon) if d.rho_lon is not None else None
        self.lq_lat = (lq_lat(d, sc.lqg, d.rho_lat)
                       if d.rho_lat is not None and not self.lat_onboard else None)
        self._lat_trim = np.zeros((d.N_B, 2))
        self.servo = lq_servo(d, sc.lqg, d.rho_servo) if d.rho_servo is not None else None
        self.xi = 0.0                               # the servo's altitude-error integral
        self.bc = ControllerBuffer(d.N_B, d.u0, sync_late=sc.network.bc_sync_late,
                                   follow_reports=sc.network.bc_sync_from_sensor)
        self.sync_from_sensor = sc.network.bc_sync_from_sensor
        self.u_kf = d.u0.copy()                    # absolute, what the actuator applied last
        self.d_lon = np.zeros(1)                   # disturbance terms of eq. (8)
        self.d_lat = np.zeros(2)                   # (phi, v); v is not measured: d_v = 0
        self.psi_hat = d.trim.psi_rad
        self._theta0, self._phi0, self._h0 = d.trim.theta_rad, d.trim.phi_rad, d.trim.altitude_m
        self.psi_ref = heading_ref_rad(d, sc)
        self.altitude_ref = AltitudeReference(sc, seed)   # the UAV's seed: its own steps
        self._seq = np.tile(d.u0, (d.N_B, 1))
        self._r_lon, self._r_lat = np.zeros(1), np.zeros(2)
        self._zero1, self._zero2 = np.zeros(1), np.zeros(2)
        self.resyncs = 0

    # ---------------------------------------------------------- reconfiguration
    def controllers(self, sc: Scenario) -> dict[str, object]:
        """The controllers of ``sc`` (only :data:`IN_FLIGHT` keys may differ from the
        flying scenario), built without touching this Cloud: off the control path."""
        law = self.d.loss.law
        return {"sc": sc, "use_d": sc.mpc.disturbance_term,
                "pid_h": outer_pid(sc.outer.altitude, self.Ts),
                "pid_psi": outer_pid(sc.outer.heading, self.Ts),
                "mpc_lon": lon_mpc(self.d, sc.mpc) if law == "mpc" else None,
                "mpc_lat": lat_mpc(self.d, sc.mpc) if law == "mpc" and not self.lat_onboard
                else None}

    def switch(self, parts: dict[str, object]) -> None:
        """Fly with :meth:`controllers`' output from the next ``on_sensor`` on; the KFLN,
        PID integrators, Bc and the last input stay: no bump beyond what the new weights
        ask (the MPC's rate limit still binds the first move)."""
        for k, v in parts.items():
            setattr(self, k, v)
        self._closed = self._closed_form()

    def _closed_form(self) -> tuple | None:
        """The MPCs' constants for :func:`_mpc_sequence`, when every MPC of this Cloud is
        the N_c = 1 closed form (else None: OSQP, or the LQ baselines)."""
        lon, lat = self.mpc_lon, self.mpc_lat
        if lon is None or not lon.closed_form or (lat is not None and not lat.closed_form):
            return None
        return (lon.step_constants(), lat is not None,
                (lat if lat is not None else lon).step_constants())

    # ---------------------------------------------------- shard hand-over (#10)
    def state(self) -> dict[str, Any]:
        """Everything of this Cloud that changes from tick to tick, at a tick boundary
        (after ``on_ack``): with :meth:`restore` another Cloud of the same design and
        scenario goes on from here exactly (:mod:`cloud_node.handover` puts it on the
        wire)."""
        mpcs = (self.mpc_lon, self.mpc_lat)
        return {"x_lon": self.s_lon.x, "P_lon": self.s_lon.P, "x_lat": self.s_lat.x,
                "P_lat": self.s_lat.P, "pid_h": tuple(self.ps_h), "pid_psi": tuple(self.ps_psi),
                "xi": self.xi, "u_kf": self.u_kf, "d_lon": self.d_lon, "d_lat": self.d_lat,
                "psi_hat": self.psi_hat, "resyncs": self.resyncs, "bc": self.bc.state(),
                "warm": [None if m is None else m.warm_state() for m in mpcs]}

    def handover_limits(self) -> tuple[int, list[tuple[int, int] | None]]:
        """What a received :meth:`state` may hold: Bc's remembered packets, and per axis
        OSQP's (x, y) lengths (None: no OSQP)."""
        return self.bc.keep, [None if m is None else m.warm_sizes
                               for m in (self.mpc_lon, self.mpc_lat)]

    def restore(self, st: dict[str, Any]) -> None:
        """Go on from :meth:`state` (checked by the caller: shapes, types, finiteness)."""
        self.s_lon = KflnState(st["x_lon"], st["P_lon"])
        self.s_lat = KflnState(st["x_lat"], st["P_lat"])
        self.ps_h, self.ps_psi = PidState(*st["pid_h"]), PidState(*st["pid_psi"])
        self.xi, self.psi_hat, self.resyncs = st["xi"], st["psi_hat"], st["resyncs"]
        self.u_kf, self.d_lon, self.d_lat = st["u_kf"], st["d_lon"], st["d_lat"]
        self.bc.restore(st["bc"])
        for m, warm in zip((self.mpc_lon, self.mpc_lat), st["warm"], strict=True):
            if m is not None:
                m.warm_start(warm)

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
        self.s_lon = KflnState(self.s_lon.x + matvec(self.kf_lon.B, du[ELEV:AIL]), self.s_lon.P)
        self.s_lat = KflnState(self.s_lat.x + matvec(self.kf_lat.B, du[AIL:THR]), self.s_lat.P)
        self.u_kf = u_applied.copy()
        self.bc.resync(k, ba_tick)

    def _correct(self, yv: tuple[float, ...]) -> None:
        """Eq. (11) with mu = 1, and eq. (8)'s d(k) = y_p(k) - y_hat(k|k-1) from the prior."""
        kl, ka, sl, sa = self.kf_lon, self.kf_lat, self.s_lon, self.s_lat
        xl, Pl, xa, Pa = _correct_axes(yv, sl.x, sl.P, kl.C, kl.R, sa.x, sa.P, ka.C, ka.R,
                                       self.d_lon, self.d_lat, self._theta0, self._phi0,
                                       self._h0)
        self.s_lon, self.s_lat = KflnState(xl, Pl), KflnState(xa, Pa)
        self.psi_hat = yv[Y_PSI]

    def _inner(self, x_lon: np.ndarray, x_lat: np.ndarray, theta_ref: float, phi_ref: float,
               h_ref: float) -> tuple[np.ndarray, str]:
        """The inner loop: P(k), (N_B, 4) absolute, and the MPC's status."""
        d = self.d
        u0 = d.u0
        r_lon, r_lat = self._r_lon, self._r_lat
        r_lon[0], r_lat[0] = theta_ref, phi_ref
        if self._closed is not None:
            lon, with_lat, lat = self._closed
            seq = self._seq = _mpc_sequence(
                u0, self.u_kf, self.N_B, x_lon, r_lon, self.d_lon if self.use_d else self._zero1,
                *lon, with_lat, x_lat, r_lat, self.d_lat if self.use_d else self._zero2, *lat)
            return seq, "solved_closed_form"
        if self.mpc_lon is not None:
            u_prev = self.u_kf - u0
            res_lon = self.mpc_lon.solve(x_lon[:LON_Z], u_prev[ELEV:AIL], r_lon,
                                         self.d_lon if self.use_d else self._zero1)
            lat = self._lat_trim
            if self.mpc_lat is not None:
                lat = self.mpc_lat.solve(x_lat, u_prev[AIL:THR], r_lat,
                                         self.d_lat if self.use_d else self._zero2).u_seq
            seq = self._seq = _absolute_sequence(u0, res_lon.u_seq, lat, self.N_B)
            return seq, res_lon.status
        seq = self._seq = np.empty((self.N_B, N_INPUTS))
        seq[:, THR] = u0[THR]                  # throttle held at trim
        if self.servo is not None:        # altitude directly; the PID's theta_ref unused
            h_ref_dev = h_ref - self._h0
            u_lon = self.servo.control(x_lon, self.xi, h_ref_dev)
            self.xi = self.servo.integrate(self.xi, x_lon, h_ref_dev)
        else:
            u_lon = self.lq_lon.control(x_lon[:LON_Z], r_lon)    # type: ignore[union-attr]
        u_lat = self._zero2 if self.lq_lat is None else self.lq_lat.control(x_lat, r_lat)
        seq[0, ELEV] = u0[ELEV] + u_lon[0]
        seq[0, AIL:THR] = u0[AIL:THR] + u_lat
        np.clip(seq[0, :THR], d.u_min_rad, d.u_max_rad, out=seq[0, :THR])  # the servo saturates
        if self.N_B > 1:                                 # zero-input: back to trim
            seq[1:, :THR] = u0[:THR]
        return seq, ""

    def on_sensor(self, k: int, pkt: SensorPacket | None) -> CloudTick:
        """Correct with y(k) if its packet arrived on time (mu = 1), then compute P(k)."""
        if pkt is not None:
            if self.sync_from_sensor:
                self._resync(k, pkt.ba_tick, pkt.ba_index)
            self._correct(pkt.y)
        s_lon, s_lat = self.s_lon, self.s_lat
        x_lon, x_lat = s_lon.x, s_lat.x
        h_hat = self._h0 - float(x_lon[LON_Z])
        h_ref = self.altitude_ref(k)
        self.ps_h, theta_ref = self.pid_h.step(self.ps_h, h_ref - h_hat, h_hat)
        phi_ref = 0.0                                 # the UAV's own, when onboard
        if not self.lat_onboard:
            self.ps_psi, phi_ref = self.pid_psi.step(
                self.ps_psi, wrap_angle(self.psi_ref - self.psi_hat), self.psi_hat)
        seq, status = self._inner(x_lon, x_lat, theta_ref, phi_ref, h_ref)
        return CloudTick(k, 0 if pkt is None else 1, seq, h_ref, h_hat,
                         self._theta0 + theta_ref, self._phi0 + phi_ref, self.psi_hat,
                         x_lon, x_lat, s_lon.P, s_lat.P, status)

    def control_packet(self, t: CloudTick, t_ns: int) -> ControlPacket:
        """P(k) as it goes on the wire (row j is for tick k + j)."""
        return ControlPacket.from_array(self.uav_id, t.tick, t_ns, self.Ts_ns, t.seq)

    def on_ack(self, k: int, acked_tick: int) -> BcTick:
        """Bc with the ACK of tick k (acked_tick = k: ACK = 1), then predict to k+1."""
        u_kf = self.u_kf = self.bc.step(k, self._seq, None, acked_tick)
        kl, ka, sl, sa = self.kf_lon, self.kf_lat, self.s_lon, self.s_lat
        xl, Pl, xa, Pa, psi = _predict_axes(sl.x, sl.P, kl.A, kl.B, kl.Q, sa.x, sa.P, ka.A, ka.B,
                                            ka.Q, u_kf - self.d.u0, self.psi_hat, self.Ts,
                                            self._theta0, self._phi0)
        self.s_lon, self.s_lat = KflnState(xl, Pl), KflnState(xa, Pa)
        self.psi_hat = wrap_angle(psi)
        return BcTick(k, acked_tick, int(acked_tick == k), self.bc.tick, self.bc.index, u_kf,
                      xl, xa, Pl.diagonal())
