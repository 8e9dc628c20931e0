"""Numerical linearisation about trim and zero-order-hold discretisation (eq. (1), (2), (13)).

The Cloud designs every controller from what this module returns; it carries no
hand-typed matrix.  Longitudinal state ``(w, q, theta, z_down)`` with input elevator,
lateral ``(v, p, r, phi)`` with inputs ``(aileron, rudder)``; deviations from trim.

``altitude_form="paper"`` uses ``z_down_dot = -Va*theta`` (the row the paper's eq. (13)
was built with, paper-notes §2); ``"full"`` keeps the exact ``w*cos(theta) - u*sin(theta)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.linalg import expm

from cloudwing.common.airframe import Airframe
from cloudwing.common.flight_model import (
    AIL,
    ELEV,
    N_STATES,
    PHI,
    RUD,
    THETA,
    D,
    P,
    Q,
    R,
    V,
    W,
    derivatives_py,
    pack_params,
)
from cloudwing.common.trim import Trim

AltitudeForm = Literal["paper", "full"]
LON_STATES = (W, Q, THETA, D)
LON_STATE_NAMES = ("w_m_s", "q_rad_s", "theta_rad", "z_down_m")
LON_INPUTS = (ELEV,)
LAT_STATES = (V, P, R, PHI)
LAT_STATE_NAMES = ("v_m_s", "p_rad_s", "r_rad_s", "phi_rad")
LAT_INPUTS = (AIL, RUD)
# indices into the longitudinal and lateral (deviation) state vectors
LON_W, LON_Q, LON_THETA, LON_Z = range(4)
LAT_V, LAT_P, LAT_R, LAT_PHI = range(4)
# measured outputs of the KFLN (eq. (12)): lon (q, theta, h = -z_down), lat (p, r, phi)
C_LON = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, -1.0]])
C_LAT = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class LinearModel:
    """Discrete model x(k+1) = A x(k) + B u(k), y = C x, in deviations from ``x0``/``u0``."""
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Ac: np.ndarray
    Bc: np.ndarray
    Ts_s: float
    x0: np.ndarray           # trim values of the model's states
    u0: np.ndarray           # trim values of its inputs
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]


def jacobians(af: Airframe, trim: Trim) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference Jacobians of the 13-state model w.r.t. state and surfaces."""
    params = pack_params(af)
    x0, s0 = trim.state, trim.surfaces
    A = np.empty((N_STATES, N_STATES))
    B = np.empty((N_STATES, 4))
    for i in range(N_STATES):
        h = 1e-6 * max(1.0, abs(x0[i]))
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        A[:, i] = (derivatives_py(xp, s0, params) - derivatives_py(xm, s0, params)) / (2 * h)
    for j in range(4):
        h = 1e-6
        sp, sm = s0.copy(), s0.copy()
        sp[j] += h
        sm[j] -= h
        B[:, j] = (derivatives_py(x0, sp, params) - derivatives_py(x0, sm, params)) / (2 * h)
    return A, B


def zoh(Ac: np.ndarray, Bc: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation via the block matrix exponential."""
    n, m = Bc.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n], blk[:n, n:] = Ac, Bc
    e = expm(blk * Ts)
    return e[:n, :n], e[:n, n:]


def _model(A: np.ndarray, B: np.ndarray, states: tuple[int, ...], inputs: tuple[int, ...],
           C: np.ndarray, Ts: float, trim: Trim, names: tuple[str, ...],
           input_names: tuple[str, ...]) -> LinearModel:
    Ac = A[np.ix_(states, states)]
    Bc = B[np.ix_(states, inputs)]
    Ad, Bd = zoh(Ac, Bc, Ts)
    return LinearModel(A=Ad, B=Bd, C=C.copy(), Ac=Ac, Bc=Bc, Ts_s=Ts,
                       x0=trim.state[list(states)].copy(), u0=trim.surfaces[list(inputs)].copy(),
                       state_names=names, input_names=input_names)


def linearise(af: Airframe, trim: Trim, Ts_s: float,
              altitude_form: AltitudeForm = "paper") -> tuple[LinearModel, LinearModel]:
    """Longitudinal and lateral discrete models about ``trim``."""
    if altitude_form not in ("paper", "full"):
        raise ValueError(f"altitude_form must be 'paper' or 'full', got {altitude_form!r}")
    A, B = jacobians(af, trim)
    if altitude_form == "paper":
        A = A.copy()
        B = B.copy()
        A[D, :] = 0.0
        A[D, THETA] = -trim.airspeed_m_s
        B[D, :] = 0.0
    lon = _model(A, B, LON_STATES, LON_INPUTS, C_LON, Ts_s, trim, LON_STATE_NAMES,
                 ("elevator_rad",))
    lat = _model(A, B, LAT_STATES, LAT_INPUTS, C_LAT, Ts_s, trim, LAT_STATE_NAMES,
                 ("aileron_rad", "rudder_rad"))
    return lon, lat
