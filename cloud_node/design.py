"""The Cloud's design, made once from (airframe, scenario) before flying: pure, no I/O.

Trim and linearisation of the nominal airframe (eq. (13) is the paper's printed form of
the same), the input limits of its servos, the loss strategy with the buffer length N_B
it implies (eq. (10): N_B = N_p for the MPC), and the LQ weights matched to the MPC's
nominal rise time (see :mod:`cloud_node.lqg`).  A :class:`CloudDesign` is frozen; the
:class:`cloud_node.cloud.Cloud` takes one and is cheap to build.  Designs are cached by
the caller on the *contents* they depend on (:func:`design_key`, :class:`DesignCache`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from cloudwing.cloud_node.kfln import Kfln
from cloudwing.cloud_node.lqg import LqServo, LqTracker, match_rho, rise_time
from cloudwing.cloud_node.mpc import Mpc
from cloudwing.cloud_node.pid import Pid, PidState
from cloudwing.common.airframe import Airframe
from cloudwing.common.errors import ConfigError
from cloudwing.common.flight_model import ELEV, THETA, THR
from cloudwing.common.linearisation import LON_THETA, LON_Z, LinearModel, linearise
from cloudwing.common.scenario import (
    KflnSettings,
    LqgSettings,
    MpcSettings,
    PidSettings,
    Scenario,
)
from cloudwing.common.trim import Trim, solve_trim

Law = Literal["mpc", "lq", "lq-servo"]
Strategy = Literal["predictive", "hold", "zero"]

# controller name -> (control law, what the actuators do when a packet is lost)
CONTROLLER_LAWS: dict[str, tuple[Law, Strategy]] = {
    "mpc": ("mpc", "predictive"),          # Ba plays the rest of P(k)
    "lqg-hold": ("lq", "hold"),            # hold-input: Ba holds u(k)
    "lqg-zero": ("lq", "zero"),            # zero-input: Ba plays (u(k), trim)
    "lqg-servo-hold": ("lq-servo", "hold"),
    "lqg-servo-zero": ("lq-servo", "zero"),
}

C_THETA = np.array([[0.0, 0.0, 1.0]])                                  # MPC lon output
C_LAT_TRACK = np.array([[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]])  # phi, v
C_H = np.array([[0.0, 0.0, 0.0, -1.0]])                                # altitude = -z_down


@dataclass(frozen=True)
class LossStrategy:
    """The explicit choice of a controller: its law, its loss strategy and N_B."""
    controller: str
    law: Law
    strategy: Strategy
    N_B: int            # length of the sequence sent, buffered in Bc and Ba


def loss_strategy(sc: Scenario) -> LossStrategy:
    """N_B: N_p (or ``mpc.buffer_length``) for the MPC, 1 for hold-input, 2 for zero-input
    (u(k), then trim).  The one place this is decided; the report reads it too."""
    law, strategy = CONTROLLER_LAWS[sc.controller]
    n_b = {"predictive": sc.mpc.n_b, "hold": 1, "zero": 2}[strategy]
    return LossStrategy(sc.controller, law, strategy, n_b)


@dataclass(frozen=True)
class CloudDesign:
    trim: Trim
    lon: LinearModel          # (w, q, theta, z_down), elevator
    lat: LinearModel          # (v, p, r, phi), (aileron, rudder)
    u0: np.ndarray            # trim inputs (elevator, aileron, rudder, throttle)
    loss: LossStrategy
    u_min_rad: float          # servo deflection limits and rate limit: the airframe's
    u_max_rad: float
    du_max_rad: float | None  # per tick, None when the MPC ignores the rate limit
    rho_lon: float | None     # LQ input weights (None for the MPC)
    rho_lat: float | None
    rho_servo: float | None   # the servo reading's (lq-servo only)

    @property
    def N_B(self) -> int:
        return self.loss.N_B


def lon_mpc(d: CloudDesign, m: MpcSettings) -> Mpc:
    """Eq. (3)-(9) on (w, q, theta), elevator, constraints about trim."""
    e0 = d.u0[0]
    du = None if d.du_max_rad is None else np.array([d.du_max_rad])
    return Mpc(d.lon.A[:3, :3], d.lon.B[:3], C_THETA, Np=m.Np, Nc=m.Nc,
               qy=np.array([m.qy_theta]), r_du=np.array([m.r_du_elevator]),
               u_min=np.array([d.u_min_rad - e0]), u_max=np.array([d.u_max_rad - e0]),
               du_max=du, solver=m.solver, eps=m.osqp_eps)  # type: ignore[arg-type]


def lat_mpc(d: CloudDesign, m: MpcSettings) -> Mpc:
    """The lateral MPC (the paper omits it): (v, p, r, phi), aileron and rudder."""
    u0 = d.u0[1:3]
    du = None if d.du_max_rad is None else np.array([d.du_max_rad, d.du_max_rad])
    return Mpc(d.lat.A, d.lat.B, C_LAT_TRACK, Np=m.Np, Nc=m.Nc,
               qy=np.array([m.qy_phi, m.qy_v]), r_du=np.array([m.r_du_aileron, m.r_du_rudder]),
               u_min=d.u_min_rad - u0, u_max=d.u_max_rad - u0, du_max=du,
               solver=m.solver, eps=m.osqp_eps)  # type: ignore[arg-type]


def lq_lon(d: CloudDesign, lq: LqgSettings, rho: float) -> LqTracker:
    return LqTracker(d.lon.A[:3, :3], d.lon.B[:3], C_THETA, np.array([lq.q_theta]), rho)


def lq_lat(d: CloudDesign, lq: LqgSettings, rho: float) -> LqTracker:
    return LqTracker(d.lat.A, d.lat.B, C_LAT_TRACK, np.array([lq.q_phi, lq.q_v]), rho)


def lq_servo(d: CloudDesign, lq: LqgSettings, rho: float) -> LqServo:
    return LqServo(d.lon.A, d.lon.B, C_H, d.lon.Ts_s, lq.servo_q_h, lq.servo_q_int, rho)


def lon_kfln(d: CloudDesign, k: KflnSettings) -> Kfln:
    """Eq. (11)-(12) on the longitudinal model, Q_N and R_N from the scenario."""
    return Kfln(d.lon.A, d.lon.B, d.lon.C, np.diag(k.process_noise_lon),
                np.diag(k.measurement_noise_lon))


def lat_kfln(d: CloudDesign, k: KflnSettings) -> Kfln:
    """The lateral KFLN (the Cloud's, or the onboard lateral loop's)."""
    return Kfln(d.lat.A, d.lat.B, d.lat.C, np.diag(k.process_noise_lat),
                np.diag(k.measurement_noise_lat))


def heading_ref_rad(d: CloudDesign, sc: Scenario) -> float:
    """The heading PID's reference: the scenario's, or the trim heading."""
    return (d.trim.psi_rad if sc.reference.heading_deg is None
            else math.radians(sc.reference.heading_deg))


def outer_pid(p: PidSettings, Ts: float) -> Pid:
    """An outer-loop PID (altitude -> theta_ref, heading -> phi_ref) in radians."""
    lim = None if p.output_limit_deg is None else math.radians(p.output_limit_deg)
    g = p.gain_scale()
    return Pid(p.kp * g, p.ki * g, p.kd * g, Ts, lim)


# ------------------------------------------------------------- nominal step responses
def step_rise(A: np.ndarray, B: np.ndarray, C: np.ndarray, Ts: float,
              ctrl: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
              r: np.ndarray, steps: int = 400) -> float:
    """Rise time of C x towards r[0] in the nominal linear closed loop of ``ctrl``."""
    x = np.zeros(A.shape[0])
    u = np.zeros(B.shape[1])
    y = np.empty(steps)
    for k in range(steps):
        u = ctrl(x, u, r)
        x = A @ x + B @ u
        y[k] = (C @ x)[0]
        if y[k] / r[0] >= 0.9:          # risen: the rest cannot change the rise time
            return rise_time(y[:k + 1], r[0], Ts)
    return rise_time(y, r[0], Ts)


def _axis(d: CloudDesign, axis: str, lq: LqgSettings
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    if axis == "lon":
        return d.lon.A[:3, :3], d.lon.B[:3], C_THETA, np.array([lq.q_theta]), np.array([0.01])
    return d.lat.A, d.lat.B, C_LAT_TRACK, np.array([lq.q_phi, lq.q_v]), np.array([0.01, 0.0])


def mpc_rise(d: CloudDesign, axis: str, m: MpcSettings, lq: LqgSettings) -> float:
    """The MPC's nominal inner-loop rise time on one axis (a 0.01 rad step)."""
    A, B, C, _, r = _axis(d, axis, lq)
    mpc = lon_mpc(d, m) if axis == "lon" else lat_mpc(d, m)
    return step_rise(A, B, C, d.lon.Ts_s,
                     lambda x, u, rr: mpc.solve(x, u, rr, np.zeros_like(rr)).u_seq[0], r)


def lq_rise(d: CloudDesign, axis: str, lq: LqgSettings, rho: float) -> float:
    A, B, C, q, r = _axis(d, axis, lq)
    t = LqTracker(A, B, C, q, rho)
    return step_rise(A, B, C, d.lon.Ts_s, lambda x, u, rr: t.control(x, rr), r)


def _lq_rho(d: CloudDesign, axis: str, m: MpcSettings, lq: LqgSettings) -> float:
    """rho giving the LQ the MPC's nominal rise time on one axis."""
    A, B, C, q, r = _axis(d, axis, lq)
    Ts = d.lon.Ts_s

    def rise(t: LqTracker) -> float:
        return step_rise(A, B, C, Ts, lambda x, u, rr: t.control(x, rr), r)

    return match_rho(lambda rho: LqTracker(A, B, C, q, rho), rise, mpc_rise(d, axis, m, lq))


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
        if h[k] / step_m >= 0.9:        # risen: the rest cannot change the rise time
            return rise_time(h[:k + 1], step_m, lon.Ts_s)
    return rise_time(h, step_m, lon.Ts_s)


def cascade_rise(d: CloudDesign, alt: PidSettings, m: MpcSettings, step_m: float) -> float:
    """Nominal altitude-step rise time of PID -> MPC."""
    pid = outer_pid(alt, d.lon.Ts_s)
    mpc = lon_mpc(d, m)
    ps, u = PidState(), np.zeros(1)

    def control(x: np.ndarray) -> np.ndarray:
        nonlocal ps, u
        ps, theta_ref = pid.step(ps, step_m + x[3], -x[3])
        u = mpc.solve(x[:3], u, np.array([theta_ref]), np.zeros(1)).u_seq[0]
        return u
    return _altitude_step_rise(d.lon, step_m, control)


def servo_rise(d: CloudDesign, lq: LqgSettings, rho: float) -> float:
    """Nominal altitude-step rise time of the LQ servo reading."""
    servo, step_m = lq_servo(d, lq, rho), lq.servo_match_step_m
    xi = 0.0

    def control(x: np.ndarray) -> np.ndarray:
        nonlocal xi
        u = servo.control(x, xi, step_m)
        xi = servo.integrate(xi, x, step_m)
        return u
    return _altitude_step_rise(d.lon, step_m, control)


def _servo_rho(d: CloudDesign, alt: PidSettings, m: MpcSettings, lq: LqgSettings) -> float:
    """rho giving the altitude servo the MPC cascade's nominal altitude rise time."""
    target = cascade_rise(d, alt, m, lq.servo_match_step_m)
    return match_rho(lambda rho: rho, lambda rho: servo_rise(d, lq, rho), target)


# ------------------------------------------------------------------- the design
def printed_lon(af: Airframe, trim: Trim, lon: LinearModel) -> tuple[Trim, LinearModel]:
    """Eq. (13) as printed (A_KF, B_KF) and Table II's longitudinal trim (theta, elevator,
    throttle); the lateral trim stays the Cloud's own (the paper prints no lateral model).
    The continuous matrices are the ZOH's logarithm, for completeness only."""
    from scipy.linalg import logm

    Ts = lon.Ts_s
    tt = af.trim_target
    printed = {"Ts_s": (af.paper_Ts_s, Ts),
               "airspeed": (tt.get("target_airspeed_m_s"), trim.airspeed_m_s),
               "altitude": (tt.get("target_altitude_m"), trim.altitude_m),
               "flight-path angle": (tt.get("target_flight_path_rad"), trim.gamma_rad)}
    for what, (want, have) in printed.items():
        if want is None or abs(want - have) > 1e-9:
            raise ConfigError("scenario", "design.lon_model",
                              f"= eq13 is printed for {what} {want}, this flight has {have}")
    A = np.array(af.paper_A_KF, dtype=float)
    B = np.array(af.paper_B_KF, dtype=float).reshape(-1, 1)
    t = af.trim_paper
    missing = [k for k in ("theta_rad", "elevator_rad", "throttle_nd") if k not in t]
    if A.shape != (4, 4) or B.shape != (4, 1) or missing:
        raise ConfigError(af.source, "trim_reference", "eq13 needs a 4x4 A_KF, 4 B_KF and "
                          f"the paper trim's theta, elevator, throttle (missing {missing})")
    blk = np.zeros((5, 5))
    blk[:4, :4], blk[:4, 4:], blk[4, 4] = A, B, 1.0
    cont = np.real(logm(blk)) / Ts
    state, surfaces = trim.state.copy(), trim.surfaces.copy()
    state[THETA] = t["theta_rad"]
    surfaces[ELEV], surfaces[THR] = t["elevator_rad"], t["throttle_nd"]
    x0 = lon.x0.copy()
    x0[LON_THETA] = t["theta_rad"]
    return (replace(trim, state=state, surfaces=surfaces),
            replace(lon, A=A, B=B, Ac=cont[:4, :4], Bc=cont[:4, 4:], x0=x0,
                    u0=surfaces[[ELEV]].copy()))


def design(af: Airframe, sc: Scenario) -> CloudDesign:
    """Trim and linearise the nominal airframe at the scenario's condition (or take eq.
    (13) as printed, ``design.lon_model``); gains."""
    f, act, loss = sc.flight, af.actuators, loss_strategy(sc)
    trim = solve_trim(af, airspeed_m_s=f.airspeed_mps, altitude_m=f.trim_altitude_m,
                      gamma_rad=f.gamma_rad)
    lon, lat = linearise(af, trim, Ts_s=f.Ts_s, altitude_form="paper")
    if sc.design.lon_model == "eq13":
        trim, lon = printed_lon(af, trim, lon)
    elif not sc.design.density_column:          # eq. (13)'s zeros in rows w, q, theta
        A = lon.A.copy()
        A[:LON_Z, LON_Z] = 0.0
        Ac = lon.Ac.copy()
        Ac[:LON_Z, LON_Z] = 0.0
        lon = replace(lon, A=A, Ac=Ac)
    d = CloudDesign(trim=trim, lon=lon, lat=lat, u0=trim.surfaces.copy(), loss=loss,
                    u_min_rad=act.position_min_rad, u_max_rad=act.position_max_rad,
                    du_max_rad=act.rate_limit_rad_s * f.Ts_s if sc.mpc.du_constraint else None,
                    rho_lon=None, rho_lat=None, rho_servo=None)
    if loss.law == "mpc":
        return d
    lq, m = sc.lqg, sc.mpc
    fixed = lq.match == "fixed"
    rho_lon = lq.rho_lon if fixed else _lq_rho(d, "lon", m, lq)
    rho_lat = lq.rho_lat if fixed else _lq_rho(d, "lat", m, lq)
    rho_servo = None
    if loss.law == "lq-servo":
        rho_servo = lq.rho_lon if fixed else _servo_rho(d, sc.outer.altitude, m, lq)
    return replace(d, rho_lon=rho_lon, rho_lat=rho_lat, rho_servo=rho_servo)


def design_key(af: Airframe, sc: Scenario) -> tuple:
    """Everything :func:`design` reads, by value (the airframe by its numbers)."""
    f = sc.flight
    law = CONTROLLER_LAWS[sc.controller][0]
    gains = () if law == "mpc" else (sc.mpc, sc.lqg, sc.outer.altitude if law == "lq-servo"
                                     else None)
    return (af.content_key(), f.airspeed_mps, f.trim_altitude_m, f.gamma_rad, f.Ts_s,
            loss_strategy(sc), sc.mpc.du_constraint, sc.design, gains)


class DesignCache:
    """Designs by :func:`design_key`; a campaign worker keeps one for all its flights."""

    def __init__(self) -> None:
        self._designs: dict[tuple, CloudDesign] = {}

    def get(self, af: Airframe, sc: Scenario) -> CloudDesign:
        key = design_key(af, sc)
        d = self._designs.get(key)
        if d is None:
            d = self._designs[key] = design(af, sc)
        return d

    def __len__(self) -> int:
        return len(self._designs)
