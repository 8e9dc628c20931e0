"""The Cloud's control stack for one UAV, transport-free (Fig. 1).

One tick, in the order paper-notes §11 gives:
``on_sensor(k, packet or None)``: KFLN correction gated by mu(k) (eq. (11)) -> outer
PIDs -> inner MPC (eq. (3)-(9)) or LQ -> the input sequence P(k), as a :class:`CloudTick`;
``on_ack(k, acked_tick)``: Bc (Algorithm 1) -> u_KF(k) -> KFLN prediction to k+1
(eq. (12)), as a :class:`BcTick`.

Everything the Cloud designs before flying is in a :class:`cloud_node.design.CloudDesign`;
this class holds only the state that changes from tick to tick.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cloudwing.cloud_node import tick_kernel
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
from cloudwing.cloud_node.kfln import KflnState
from cloudwing.cloud_node.pid import PidState
from cloudwing.cloud_node.tick_kernel import (
    N_INPUTS,
    NO_Y,
    S_D_LAT,
    S_D_LON,
    S_PID_H,
    S_PID_PSI,
    S_PSI,
    S_U_KF,
    S_X_LAT,
    S_X_LON,
    _absolute_sequence,
    kfln_view,
)
from cloudwing.common.flight_model import AIL, ELEV, THR
from cloudwing.common.linearisation import LON_Z
from cloudwing.common.packets import ControlPacket, SensorPacket
from cloudwing.common.reference import AltitudeReference
from cloudwing.common.scenario import Scenario
from cloudwing.common.smallmat import matvec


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
    s: np.ndarray                 # the Cloud's state vector after it (never modified)
    solver_status: str            # the longitudinal MPC's, "" for the LQ

    @property
    def x_lon(self) -> np.ndarray:
        """Deviations from trim (w, q, theta, z_down)."""
        return kfln_view(self.s, "lon").x

    @property
    def x_lat(self) -> np.ndarray:
        """(v, p, r, phi)."""
        return kfln_view(self.s, "lat").x

    @property
    def P_lon(self) -> np.ndarray:
        return kfln_view(self.s, "lon").P

    @property
    def P_lat(self) -> np.ndarray:
        return kfln_view(self.s, "lat").P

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
    s: np.ndarray                 # the state vector with the prediction x_hat(k+1|k)

    @property
    def x_lon_prior(self) -> np.ndarray:
        """The KFLN's prediction x_hat(k+1|k) made with u_KF(k)."""
        return kfln_view(self.s, "lon").x

    @property
    def x_lat_prior(self) -> np.ndarray:
        return kfln_view(self.s, "lat").x

    @property
    def P_lon_prior_diag(self) -> np.ndarray:
        return kfln_view(self.s, "lon").P.diagonal()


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
    """KFLN + PID + MPC/LQ + Bc for one UAV.

    Its tick-to-tick numbers are one state vector (:mod:`cloud_node.tick_kernel`), new
    at each half tick, and its design one constants vector; ``s_lon`` and friends are
    views of the current state."""

    def __init__(self, d: CloudDesign, sc: Scenario, uav_id: str = "uav1",
                 seed: int | None = None) -> None:
        self.d, self.sc, self.uav_id = d, sc, uav_id
        self.Ts = sc.flight.Ts_s
        self.Ts_ns = int(round(self.Ts * 1e9))
        self.kind = sc.controller
        self.N_B = d.N_B
        self.kf_lon, self.kf_lat = lon_kfln(d, sc.kfln), lat_kfln(d, sc.kfln)
        lon0, lat0 = self.kf_lon.initial(), self.kf_lat.initial()
        self._theta0, self._phi0, self._h0 = d.trim.theta_rad, d.trim.phi_rad, d.trim.altitude_m
        self.psi_ref = heading_ref_rad(d, sc)
        # the state vector: KFLN, eq. (8)'s d(k) ((phi, v) laterally; v is not measured:
        # d_v = 0), u_KF (absolute, what the actuator applied last), the PIDs, psi_hat
        self._s = tick_kernel.state(lon0.x, lon0.P, lat0.x, lat0.P, np.zeros(1), np.zeros(2),
                                    d.u0, tuple(PidState()), tuple(PidState()),
                                    d.trim.psi_rad)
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
        self.altitude_ref = AltitudeReference(sc, seed)   # the UAV's seed: its own steps
        self._seq = np.tile(d.u0, (d.N_B, 1))
        self._r_lon, self._r_lat = np.zeros(1), np.zeros(2)
        self._zero1, self._zero2 = np.zeros(1), np.zeros(2)
        self.resyncs = 0

    # ------------------------------------------------- views of the state vector
    def _set(self, *parts: tuple[int, Any]) -> None:
        """(offset, value) pairs into a copy of the state: views handed out before (ticks a
        caller keeps) stay as they were."""
        s = self._s.copy()
        for at, value in parts:
            v = np.ravel(value)
            s[at:at + v.size] = v
        self._s = s

    @property
    def s_lon(self) -> KflnState:
        return kfln_view(self._s, "lon")

    @property
    def s_lat(self) -> KflnState:
        return kfln_view(self._s, "lat")

    @property
    def ps_h(self) -> PidState:
        return PidState(float(self._s[S_PID_H]), float(self._s[S_PID_H + 1]))

    @property
    def ps_psi(self) -> PidState:
        return PidState(float(self._s[S_PID_PSI]), float(self._s[S_PID_PSI + 1]))

    @property
    def psi_hat(self) -> float:
        return float(self._s[S_PSI])

    @property
    def u_kf(self) -> np.ndarray:
        """Absolute: what the actuator applied last, as Bc says."""
        return self._s[S_U_KF:S_U_KF + 4]

    @property
    def d_lon(self) -> np.ndarray:
        return self._s[S_D_LON:S_D_LON + 1]

    @property
    def d_lat(self) -> np.ndarray:
        return self._s[S_D_LAT:S_D_LAT + 2]

    # ---------------------------------------------------------- reconfiguration
    def controllers(self, sc: Scenario) -> dict[str, object]:
        """The controllers of ``sc`` (only :data:`IN_FLIGHT` keys may differ from the
        flying scenario), built without touching this Cloud: off the control path."""
        law = self.d.loss.law
        parts: dict[str, Any] = {
            "sc": sc, "use_d": sc.mpc.disturbance_term,
            "pid_h": outer_pid(sc.outer.altitude, self.Ts),
            "pid_psi": outer_pid(sc.outer.heading, self.Ts),
            "mpc_lon": lon_mpc(self.d, sc.mpc) if law == "mpc" else None,
            "mpc_lat": lat_mpc(self.d, sc.mpc) if law == "mpc" and not self.lat_onboard
            else None}
        closed = self._closed_form(parts["mpc_lon"], parts["mpc_lat"])
        parts["_closed"] = closed is not None
        parts["_kc"] = tick_kernel.constants(          # what the compiled tick reads
            self.kf_lon, self.kf_lat, self.d.u0, (self._theta0, self._phi0, self._h0),
            self.Ts, self.psi_ref, parts["pid_h"], parts["pid_psi"], self.lat_onboard,
            parts["use_d"], closed, self.N_B)
        return parts

    def switch(self, parts: dict[str, object]) -> None:
        """Fly with :meth:`controllers`' output from the next ``on_sensor`` on; the KFLN,
        PID integrators, Bc and the last input stay: no bump beyond what the new weights
        ask (the MPC's rate limit still binds the first move)."""
        for k, v in parts.items():
            setattr(self, k, v)

    @staticmethod
    def _closed_form(lon: Any, lat: Any) -> tuple | None:
        """The MPCs' constants, when every MPC of these is the N_c = 1 closed form (else
        None: OSQP, or the LQ baselines)."""
        if lon is None or not lon.closed_form or (lat is not None and not lat.closed_form):
            return None
        return lon.step_constants(), None if lat is None else lat.step_constants()

    # ---------------------------------------------------- shard hand-over (#10)
    def state(self) -> dict[str, Any]:
        """Everything of this Cloud that changes from tick to tick, at a tick boundary
        (after ``on_ack``): with :meth:`restore` another Cloud of the same design and
        scenario goes on from here exactly (:mod:`cloud_node.handover` puts it on the
        wire)."""
        mpcs = (self.mpc_lon, self.mpc_lat)
        lon, lat = self.s_lon, self.s_lat
        return {"x_lon": lon.x.copy(), "P_lon": lon.P.copy(), "x_lat": lat.x.copy(),
                "P_lat": lat.P.copy(), "pid_h": tuple(self.ps_h), "pid_psi": tuple(self.ps_psi),
                "xi": self.xi, "u_kf": self.u_kf.copy(), "d_lon": self.d_lon.copy(),
                "d_lat": self.d_lat.copy(),
                "psi_hat": self.psi_hat, "resyncs": self.resyncs, "bc": self.bc.state(),
                "warm": [None if m is None else m.warm_state() for m in mpcs]}

    def handover_limits(self) -> tuple[int, list[tuple[int, int] | None]]:
        """What a received :meth:`state` may hold: Bc's remembered packets, and per axis
        OSQP's (x, y) lengths (None: no OSQP)."""
        return self.bc.keep, [None if m is None else m.warm_sizes
                               for m in (self.mpc_lon, self.mpc_lat)]

    def restore(self, st: dict[str, Any]) -> None:
        """Go on from :meth:`state` (checked by the caller: shapes, types, finiteness)."""
        self._s = tick_kernel.state(st["x_lon"], st["P_lon"], st["x_lat"], st["P_lat"],
                                    st["d_lon"], st["d_lat"], st["u_kf"], st["pid_h"],
                                    st["pid_psi"], st["psi_hat"])
        self.xi, self.resyncs = st["xi"], st["resyncs"]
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
        self._set((S_X_LON, self.s_lon.x + matvec(self.kf_lon.B, du[ELEV:AIL])),
                  (S_X_LAT, self.s_lat.x + matvec(self.kf_lat.B, du[AIL:THR])),
                  (S_U_KF, u_applied))
        self.bc.resync(k, ba_tick)

    def _inner(self, x_lon: np.ndarray, x_lat: np.ndarray, theta_ref: float, phi_ref: float,
               h_ref: float) -> tuple[np.ndarray, str]:
        """The inner loop but the closed-form MPC's (the compiled tick's): P(k), (N_B, 4)
        absolute, and the MPC's status."""
        d = self.d
        u0 = d.u0
        r_lon, r_lat = self._r_lon, self._r_lat
        r_lon[0], r_lat[0] = theta_ref, phi_ref
        if self.mpc_lon is not None:
            u_prev = self.u_kf - u0
            res_lon = self.mpc_lon.solve(x_lon[:LON_Z], u_prev[ELEV:AIL], r_lon,
                                         self.d_lon if self.use_d else self._zero1)
            lat = self._lat_trim
            if self.mpc_lat is not None:
                lat = self.mpc_lat.solve(x_lat, u_prev[AIL:THR], r_lat,
                                         self.d_lat if self.use_d else self._zero2).u_seq
            return _absolute_sequence(u0, res_lon.u_seq, lat, self.N_B), res_lon.status
        seq = np.empty((self.N_B, N_INPUTS))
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
        if pkt is not None and self.sync_from_sensor:
            self._resync(k, pkt.ba_tick, pkt.ba_index)
        h_ref = self.altitude_ref(k)
        s, seq, theta_ref, phi_ref, h_hat = tick_kernel.sensor_tick(
            self._kc, self._s, NO_Y if pkt is None else pkt.y, pkt is not None, h_ref)
        self._s = s
        status = "solved_closed_form"
        if not self._closed:
            seq, status = self._inner(kfln_view(s, "lon").x, kfln_view(s, "lat").x,
                                      theta_ref, phi_ref, h_ref)
        self._seq = seq
        return CloudTick(k, 0 if pkt is None else 1, seq, h_ref, h_hat,
                         self._theta0 + theta_ref, self._phi0 + phi_ref, float(s[S_PSI]),
                         s, status)

    def control_packet(self, t: CloudTick, t_ns: int) -> ControlPacket:
        """P(k) as it goes on the wire (row j is for tick k + j)."""
        return ControlPacket.from_array(self.uav_id, t.tick, t_ns, self.Ts_ns, t.seq)

    def on_ack(self, k: int, acked_tick: int) -> BcTick:
        """Bc with the ACK of tick k (acked_tick = k: ACK = 1), then predict to k+1."""
        u_kf = self.bc.step(k, self._seq, None, acked_tick)
        s = self._s = tick_kernel.ack_tick(self._kc, self._s, u_kf)
        return BcTick(k, acked_tick, int(acked_tick == k), self.bc.tick, self.bc.index, u_kf,
                      s)
