"""Steady wings-level trim of the 6-DOF model (the UMN ``trim_UAV.m`` problem, Table II).

Unknowns: alpha, theta, phi, elevator, aileron, rudder, throttle, propeller speed; fixed:
airspeed, flight-path angle, altitude, sideslip 0, heading, p = q = r = 0.  Equations:
the seven force/moment/propeller derivatives and the flight-path constraint.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import root

from cloudwing.common.airframe import Airframe
from cloudwing.common.errors import TrimError
from cloudwing.common.flight_model import (
    AIL,
    ELEV,
    N_STATES,
    OMEGA,
    PHI,
    PSI,
    RUD,
    THETA,
    THR,
    D,
    U,
    V,
    W,
    derivatives_py,
    pack_params,
)

# The linear aerodynamic model has no stall; a trim beyond this alpha is outside its range.
ALPHA_VALID_RAD = math.radians(20.0)


@dataclass(frozen=True)
class Trim:
    airspeed_m_s: float
    gamma_rad: float
    altitude_m: float
    psi_rad: float
    state: np.ndarray      # 13-state vector at trim
    surfaces: np.ndarray   # elevator, aileron, rudder [rad], throttle
    alpha_rad: float
    residual_norm: float

    @property
    def theta_rad(self) -> float:
        return float(self.state[THETA])

    @property
    def phi_rad(self) -> float:
        return float(self.state[PHI])

    @property
    def elevator_rad(self) -> float:
        return float(self.surfaces[ELEV])

    @property
    def aileron_rad(self) -> float:
        return float(self.surfaces[AIL])

    @property
    def rudder_rad(self) -> float:
        return float(self.surfaces[RUD])

    @property
    def throttle_nd(self) -> float:
        return float(self.surfaces[THR])

    def as_dict(self) -> dict[str, float]:
        return {
            "airspeed_m_s": self.airspeed_m_s, "gamma_rad": self.gamma_rad,
            "altitude_m": self.altitude_m, "psi_rad": self.psi_rad,
            "theta_rad": self.theta_rad, "phi_rad": self.phi_rad, "alpha_rad": self.alpha_rad,
            "elevator_rad": self.elevator_rad, "aileron_rad": self.aileron_rad,
            "rudder_rad": self.rudder_rad, "throttle_nd": self.throttle_nd,
            "u_m_s": float(self.state[U]), "w_m_s": float(self.state[W]),
            "omega_prop_rad_s": float(self.state[OMEGA]), "residual_norm": self.residual_norm,
        }


def _state(z: np.ndarray, va: float, alt: float, psi: float) -> tuple[np.ndarray, np.ndarray]:
    alpha, theta, phi, de, da, dr, dth, omega = z
    x = np.zeros(N_STATES)
    x[U], x[V], x[W] = va * math.cos(alpha), 0.0, va * math.sin(alpha)
    x[PHI], x[THETA], x[PSI] = phi, theta, psi
    x[D] = -alt
    x[OMEGA] = omega
    return x, np.array([de, da, dr, dth])


def equilibrium_residual(x: np.ndarray, s: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Derivatives that must vanish in steady straight flight (positions excluded)."""
    xd = derivatives_py(x, s, params)
    return np.concatenate([xd[U:PSI + 1], xd[OMEGA:OMEGA + 1]])


_CACHE: dict[tuple, Trim] = {}


def solve_trim(af: Airframe, airspeed_m_s: float, altitude_m: float, gamma_rad: float = 0.0,
               psi_rad: float | None = None) -> Trim:
    """Solve the trim; raise TrimError with a one-line reason when none exists (cached)."""
    key = (af.content_key(), airspeed_m_s, altitude_m, gamma_rad, psi_rad)
    hit = _CACHE.get(key)
    if hit is None:
        hit = _CACHE[key] = _solve_trim(af, airspeed_m_s, altitude_m, gamma_rad, psi_rad)
    return hit


def _check_condition(airspeed_m_s: float, altitude_m: float, gamma_rad: float) -> None:
    if not (airspeed_m_s > 0.0 and math.isfinite(airspeed_m_s)):
        raise TrimError(f"airspeed must be a positive number, got {airspeed_m_s}")
    if not abs(gamma_rad) < math.pi / 2:
        raise TrimError(f"flight-path angle must be within +-pi/2, got {gamma_rad}")
    if not (-500.0 <= altitude_m <= 11000.0):
        raise TrimError(f"altitude {altitude_m} m is outside the troposphere model (-500..11000 m)")


def _newton_polish(fun: Callable[[np.ndarray], np.ndarray], z: np.ndarray) -> np.ndarray:
    """Newton steps with a central-difference Jacobian: hybr stops near 1e-10."""
    for _ in range(6):
        f0 = fun(z)
        if np.linalg.norm(f0) < 1e-13:
            break
        jac = np.empty((8, 8))
        for i in range(8):
            h = 1e-7 * max(1.0, abs(z[i]))
            zp, zm = z.copy(), z.copy()
            zp[i] += h
            zm[i] -= h
            jac[:, i] = (fun(zp) - fun(zm)) / (2 * h)
        try:
            z = z - np.linalg.solve(jac, f0)
        except np.linalg.LinAlgError:
            break
    return z


def _solve_trim(af: Airframe, airspeed_m_s: float, altitude_m: float, gamma_rad: float,
                psi_rad: float | None) -> Trim:
    if psi_rad is None:
        psi_rad = af.trim_umn.get("psi_rad", 0.0)
    _check_condition(airspeed_m_s, altitude_m, gamma_rad)
    params = pack_params(af)

    def fun(z: np.ndarray) -> np.ndarray:
        x, s = _state(z, airspeed_m_s, altitude_m, psi_rad)
        xd = derivatives_py(x, s, params)
        res = np.empty(8)
        res[:6] = xd[U:U + 6]
        res[6] = xd[OMEGA] * af.propulsion.J_motor_prop_kgm2  # torque balance [N m]
        res[7] = -xd[D] / airspeed_m_s - math.sin(gamma_rad)
        return res

    z0 = np.array([0.05, 0.05 + gamma_rad, 0.0, -0.1, 0.0, 0.0, 0.5, 800.0])
    sol = root(fun, z0, method="hybr", options={"xtol": 1e-15, "maxfev": 4000})
    z = _newton_polish(fun, sol.x)
    x, s = _state(z, airspeed_m_s, altitude_m, psi_rad)
    resid = float(np.linalg.norm(equilibrium_residual(x, s, params)))
    where = f"at {airspeed_m_s:g} m/s, gamma {gamma_rad:g} rad, {altitude_m:g} m"
    if not np.all(np.isfinite(z)) or resid > 1e-8:
        raise TrimError(f"no trim {where}: the solver did not converge (residual {resid:.2e})")
    alpha = z[0]
    act, pr = af.actuators, af.propulsion
    if abs(alpha) > ALPHA_VALID_RAD:
        raise TrimError(f"no trim {where}: it needs alpha = {math.degrees(alpha):.1f} deg, "
                        f"beyond the +-{math.degrees(ALPHA_VALID_RAD):.0f} deg range of the "
                        "linear aero model")
    if not (pr.throttle_min_nd <= s[THR] <= pr.throttle_max_nd):
        raise TrimError(f"no trim {where}: it needs throttle {s[THR]:.3f}, outside "
                        f"[{pr.throttle_min_nd}, {pr.throttle_max_nd}]")
    for i, name in ((ELEV, "elevator"), (AIL, "aileron"), (RUD, "rudder")):
        if not (act.position_min_rad <= s[i] <= act.position_max_rad):
            raise TrimError(f"no trim {where}: it needs {name} {math.degrees(s[i]):.1f} deg, "
                            f"beyond the +-{act.position_max_deg:g} deg limit")
    if not (pr.omega_min_rad_s <= x[OMEGA] <= pr.omega_max_rad_s):
        raise TrimError(f"no trim {where}: propeller speed {x[OMEGA]:.0f} rad/s out of range")
    return Trim(airspeed_m_s=airspeed_m_s, gamma_rad=gamma_rad, altitude_m=altitude_m,
                psi_rad=psi_rad, state=x, surfaces=s, alpha_rad=float(alpha),
                residual_norm=resid)
