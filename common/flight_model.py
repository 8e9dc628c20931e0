"""Nonlinear 6-DOF rigid-body model of the UltraStick-25e, as the UMN simulation defines it.

Flat earth, NED earth axes, body axes x forward / y right / z down, Euler 3-2-1.
Aerodynamic forces from wind-axis coefficients (CL, CD, CY) rotated to body axes;
moments from body-axis coefficients plus ``(r_point - r_cg) x F``; propeller with
CT/CP polynomials in advance ratio and motor power polynomial in throttle, the
propeller speed a state (see the TOML comments for every formula and its source).

The kernel is a plain function of ``(state, surfaces, params)`` compiled with numba,
because campaigns step it hundreds of millions of times; the Cloud reaches it only
through :mod:`common.linearisation`.  State (13): u v w p q r phi theta psi N E D omega.
Surfaces (4): elevator, aileron, rudder [rad], throttle [0..1].
"""

from __future__ import annotations

import math

import numpy as np

from cloudwing.common.airframe import Airframe
from cloudwing.common.atmosphere import density_kg_m3
from cloudwing.common.errors import AirframeError
from cloudwing.common.kernels import njit

# state indices
U, V, W, P, Q, R, PHI, THETA, PSI, N, E, D, OMEGA = range(13)
N_STATES = 13
STATE_NAMES = ("u_m_s", "v_m_s", "w_m_s", "p_rad_s", "q_rad_s", "r_rad_s", "phi_rad",
               "theta_rad", "psi_rad", "north_m", "east_m", "down_m", "omega_prop_rad_s")
# input indices
ELEV, AIL, RUD, THR = range(4)
INPUT_NAMES = ("elevator_rad", "aileron_rad", "rudder_rad", "throttle_nd")

# parameter vector layout (built once by pack_params; the kernel never sees a dataclass)
_FIELDS = (
    "mass", "ixx", "iyy", "izz", "ixz", "S", "b", "c", "AR",
    "cg_x", "cg_y", "cg_z", "ae_x", "ae_y", "ae_z", "pr_x", "pr_y", "pr_z",
    "CL0", "CLa", "CLq", "CLde", "CDmin", "CLminD", "e", "CDde", "CDda", "CDdr",
    "CYb", "CYp", "CYr", "CYdr", "CYda", "Clb", "Clp", "Clr", "Clda", "Cldr",
    "Cm0", "Cma", "Cmq", "Cmde", "Cnb", "Cnp", "Cnr", "Cnda", "Cndr",
    "Rprop", "Jmax", "Pmax", "Pmin", "wmax", "wmin", "Jmp", "g",
    "nCT", "nCP", "nPW",
)
IDX = {name: i for i, name in enumerate(_FIELDS)}
POLY_SLOTS = 8
CT0 = len(_FIELDS)
CP0 = CT0 + POLY_SLOTS
PW0 = CP0 + POLY_SLOTS
N_PARAMS = PW0 + POLY_SLOTS

(I_MASS, I_IXX, I_IYY, I_IZZ, I_IXZ, I_S, I_B, I_C, I_AR,
 I_CGX, I_CGY, I_CGZ, I_AEX, I_AEY, I_AEZ, I_PRX, I_PRY, I_PRZ,
 I_CL0, I_CLA, I_CLQ, I_CLDE, I_CDMIN, I_CLMIND, I_E, I_CDDE, I_CDDA, I_CDDR,
 I_CYB, I_CYP, I_CYR, I_CYDR, I_CYDA, I_CLB, I_CLP, I_CLR, I_CLDA, I_CLDR,
 I_CM0, I_CMA, I_CMQ, I_CMDE, I_CNB, I_CNP, I_CNR, I_CNDA, I_CNDR,
 I_RPROP, I_JMAX, I_PMAX, I_PMIN, I_WMAX, I_WMIN, I_JMP, I_G,
 I_NCT, I_NCP, I_NPW) = range(len(_FIELDS))


def pack_params(af: Airframe) -> np.ndarray:
    """Flatten an airframe into the kernel's parameter vector."""
    m, g, a, pr = af.mass, af.geometry, af.aero, af.propulsion
    for name, poly in (("CT_poly", pr.CT_poly), ("CP_poly", pr.CP_poly),
                       ("motor_power_poly_w", pr.motor_power_poly_w)):
        if len(poly) > POLY_SLOTS:
            raise AirframeError(af.source, f"propulsion.{name}",
                                f"has {len(poly)} coefficients; at most {POLY_SLOTS} are "
                                "supported")
    vals = [
        m.mass_kg, m.Ixx_kgm2, m.Iyy_kgm2, m.Izz_kgm2, m.Ixz_kgm2,
        g.wing_area_m2, g.wing_span_m, g.mean_chord_m, g.aspect_ratio,
        *m.r_cg_m, *g.r_aero_m, *pr.r_prop_m,
        a.CL0_nd, a.CL_alpha_per_rad, a.CL_q_per_rad, a.CL_delev_per_rad,
        a.CD_min_nd, a.CL_minD_nd, a.oswald_e_nd, a.CD_delev_per_rad, a.CD_dail_per_rad,
        a.CD_drud_per_rad,
        a.CY_beta_per_rad, a.CY_p_per_rad, a.CY_r_per_rad, a.CY_drud_per_rad, a.CY_dail_per_rad,
        a.Cl_beta_per_rad, a.Cl_p_per_rad, a.Cl_r_per_rad, a.Cl_dail_per_rad, a.Cl_drud_per_rad,
        a.Cm0_nd, a.Cm_alpha_per_rad, a.Cm_q_per_rad, a.Cm_delev_per_rad,
        a.Cn_beta_per_rad, a.Cn_p_per_rad, a.Cn_r_per_rad, a.Cn_dail_per_rad, a.Cn_drud_per_rad,
        pr.prop_radius_m, pr.advance_ratio_max_nd, pr.motor_power_max_w, pr.motor_power_min_w,
        pr.omega_max_rad_s, pr.omega_min_rad_s, pr.J_motor_prop_kgm2, af.gravity_m_s2,
        len(pr.CT_poly), len(pr.CP_poly), len(pr.motor_power_poly_w),
    ]
    out = np.zeros(N_PARAMS)
    out[: len(vals)] = vals
    out[CT0: CT0 + len(pr.CT_poly)] = pr.CT_poly
    out[CP0: CP0 + len(pr.CP_poly)] = pr.CP_poly
    out[PW0: PW0 + len(pr.motor_power_poly_w)] = pr.motor_power_poly_w
    return out


@njit(cache=True)
def _polyval(p: np.ndarray, start: int, n: int, x: float) -> float:
    acc = 0.0
    for i in range(n):
        acc = acc * x + p[start + i]
    return acc


@njit(cache=True)
def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


@njit(cache=True)
def air_data(x: np.ndarray) -> tuple[float, float, float]:
    """Airspeed, angle of attack and sideslip (no wind)."""
    va = math.sqrt(x[U] * x[U] + x[V] * x[V] + x[W] * x[W])
    alpha = math.atan2(x[W], x[U])
    beta = math.asin(x[V] / va) if va > 1e-9 else 0.0
    return va, alpha, beta


@njit(cache=True)
def derivatives(x: np.ndarray, s: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """Write dx/dt of the 13-state rigid body + propeller into ``out``."""
    u, v, w = x[U], x[V], x[W]
    pr, qr, rr = x[P], x[Q], x[R]
    phi, theta, psi = x[PHI], x[THETA], x[PSI]
    omega = x[OMEGA]
    de, da, dr, dth = s[ELEV], s[AIL], s[RUD], s[THR]

    rho = density_kg_m3(-x[D])
    va, alpha, beta = air_data(x)
    qbar = 0.5 * rho * va * va
    Sw, b, c = p[I_S], p[I_B], p[I_C]
    inv2v = 1.0 / (2.0 * va) if va > 1e-9 else 0.0
    ph, qh, rh = pr * b * inv2v, qr * c * inv2v, rr * b * inv2v

    # coefficients (combined aileron: daR = da, daL = -da; flaps zero)
    CL = p[I_CL0] + p[I_CLA] * alpha + p[I_CLQ] * qh + p[I_CLDE] * de
    dcl = CL - p[I_CLMIND]
    CD = (p[I_CDMIN] + dcl * dcl / (math.pi * p[I_AR] * p[I_E]) + abs(p[I_CDDE] * de)
          + abs(p[I_CDDR] * dr) + abs(p[I_CDDA] * da))
    CY = p[I_CYB] * beta + p[I_CYDR] * dr + p[I_CYP] * ph + p[I_CYR] * rh
    Cl = p[I_CLB] * beta + p[I_CLDR] * dr + p[I_CLDA] * da + p[I_CLP] * ph + p[I_CLR] * rh
    Cm = p[I_CM0] + p[I_CMA] * alpha + p[I_CMDE] * de + p[I_CMQ] * qh
    Cn = p[I_CNB] * beta + p[I_CNDR] * dr + p[I_CNDA] * da + p[I_CNP] * ph + p[I_CNR] * rh

    # wind-axis forces -> body axes
    xw, yw, zw = -qbar * Sw * CD, qbar * Sw * CY, -qbar * Sw * CL
    ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
    fx = ca * cb * xw - ca * sb * yw - sa * zw
    fy = sb * xw + cb * yw
    fz = sa * cb * xw - sa * sb * yw + ca * zw
    # body-axis aero moments + (r_aero - r_cg) x F
    rx, ry, rz = p[I_AEX] - p[I_CGX], p[I_AEY] - p[I_CGY], p[I_AEZ] - p[I_CGZ]
    ml = qbar * Sw * b * Cl + (ry * fz - rz * fy)
    mm = qbar * Sw * c * Cm + (rz * fx - rx * fz)
    mn = qbar * Sw * b * Cn + (rx * fy - ry * fx)

    # propulsion
    R_ = p[I_RPROP]
    wc = _clip(omega, p[I_WMIN], p[I_WMAX])
    adv = _clip(math.pi * va / (wc * R_), 0.0, p[I_JMAX])
    CT = _polyval(p, CT0, int(p[I_NCT]), adv)
    CP = _polyval(p, CP0, int(p[I_NCP]), adv)
    thrust = CT * (4.0 / (math.pi * math.pi)) * rho * omega * omega * R_**4
    q_prop = CP * (4.0 / (math.pi**3)) * rho * omega * omega * R_**5
    pw = _clip(_polyval(p, PW0, int(p[I_NPW]), dth), p[I_PMIN], p[I_PMAX])
    q_motor = pw / wc
    jmp = p[I_JMP]
    omega_dot = (q_motor - q_prop) / jmp
    fx += thrust
    # (r_prop - r_cg) x [T, 0, 0]: the x offset gives no moment
    ty, tz = p[I_PRY] - p[I_CGY], p[I_PRZ] - p[I_CGZ]
    mm += tz * thrust
    mn += -ty * thrust
    # motor reaction roll moment and gyroscopic term, as the UMN propulsion block adds them
    ml += q_motor + jmp * omega_dot
    h = jmp * omega
    mm += rr * h
    mn += -qr * h

    m, g = p[I_MASS], p[I_G]
    sphi, cphi = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    spsi, cpsi = math.sin(psi), math.cos(psi)
    out[U] = rr * v - qr * w - g * sth + fx / m
    out[V] = pr * w - rr * u + g * cth * sphi + fy / m
    out[W] = qr * u - pr * v + g * cth * cphi + fz / m

    ixx, iyy, izz, ixz = p[I_IXX], p[I_IYY], p[I_IZZ], p[I_IXZ]
    gam = ixx * izz - ixz * ixz
    out[P] = (izz * ml + ixz * mn + ixz * (ixx - iyy + izz) * pr * qr
              - (izz * (izz - iyy) + ixz * ixz) * qr * rr) / gam
    out[Q] = (mm + (izz - ixx) * pr * rr - ixz * (pr * pr - rr * rr)) / iyy
    out[R] = (ixz * ml + ixx * mn + (ixx * (ixx - iyy) + ixz * ixz) * pr * qr
              - ixz * (ixx - iyy + izz) * qr * rr) / gam

    tth = sth / cth
    out[PHI] = pr + (qr * sphi + rr * cphi) * tth
    out[THETA] = qr * cphi - rr * sphi
    out[PSI] = (qr * sphi + rr * cphi) / cth

    out[N] = (u * cth * cpsi + v * (sphi * sth * cpsi - cphi * spsi)
              + w * (cphi * sth * cpsi + sphi * spsi))
    out[E] = (u * cth * spsi + v * (sphi * sth * spsi + cphi * cpsi)
              + w * (cphi * sth * spsi - sphi * cpsi))
    out[D] = -u * sth + v * sphi * cth + w * cphi * cth
    out[OMEGA] = omega_dot


def derivatives_py(x: np.ndarray, s: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Allocating wrapper, for trim, linearisation and tests."""
    out = np.empty(N_STATES)
    derivatives(np.ascontiguousarray(x, dtype=np.float64),
                np.ascontiguousarray(s, dtype=np.float64), p, out)
    return out
