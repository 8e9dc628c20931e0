"""The Cloud's tick as two compiled calls over two packed vectors (Fig. 1, paper-notes §11).

A fleet Cloud spent most of a UAV-tick in numba's per-argument cost: three kernels with
14-28 array arguments each, and the Python between them.  Here everything a Cloud
designs is packed into one constants vector (rebuilt at a reconfiguration), everything
that changes from tick to tick into one state vector, and a tick is

- :func:`sensor_tick`: KFLN correction gated by mu(k) (eq. (12)), both outer PIDs, and
  for the N_c = 1 MPC the input sequence P(k) (eq. (3)-(9));
- :func:`ack_tick`: the KFLN prediction with u_KF(k) (eq. (11)) and the heading carried.

Each returns a new state vector (the ticks a caller keeps stay as they were: a caller
reads them and never writes; :meth:`Cloud.state` hands out copies), and reuses
the kernels and the PID and angle sources the Cloud flew with before, so a flight is the
same to the bit (the golden hashes).
"""

from __future__ import annotations

import math

import numpy as np

from cloudwing.cloud_node.kfln import Kfln, KflnState, _correct, _predict
from cloudwing.cloud_node.mpc import _closed_form_step
from cloudwing.cloud_node.pid import Pid, pid_update
from cloudwing.common.angles import wrap_angle
from cloudwing.common.flight_model import AIL, ELEV, RUD, THR
from cloudwing.common.kernels import njit
from cloudwing.common.linearisation import LAT_PHI, LAT_R, LON_Q, LON_THETA, LON_Z
from cloudwing.common.measurement import (
    N_MEASUREMENTS,
    Y_H,
    Y_P,
    Y_PHI,
    Y_PSI,
    Y_Q,
    Y_R,
    Y_THETA,
)

N_INPUTS = 4     # a control packet's row: elevator, aileron, rudder [rad], throttle


def _offsets(blocks: tuple[tuple[str, int], ...]) -> tuple[dict[str, int], int]:
    out, at = {}, 0
    for name, n in blocks:
        out[name] = at
        at += n
    return out, at


# ------------------------------------------------------------------ the state vector
_S, S_LEN = _offsets((("x_lon", 4), ("P_lon", 16), ("x_lat", 4), ("P_lat", 16),
                      ("d_lon", 1), ("d_lat", 2), ("u_kf", 4), ("pid_h", 2), ("pid_psi", 2),
                      ("psi", 1)))
S_X_LON, S_P_LON, S_X_LAT, S_P_LAT = _S["x_lon"], _S["P_lon"], _S["x_lat"], _S["P_lat"]
S_D_LON, S_D_LAT, S_U_KF = _S["d_lon"], _S["d_lat"], _S["u_kf"]
S_PID_H, S_PID_PSI, S_PSI = _S["pid_h"], _S["pid_psi"], _S["psi"]   # PID: integral, last
_AXES = {"lon": (S_X_LON, S_P_LON), "lat": (S_X_LAT, S_P_LAT)}    # kfln_view's

# ------------------------------------------------------------- the constants vector
# matrices row-major; the lateral MPC's are zeros when it is absent (LQ, OSQP, onboard)
SCALARS = ("theta0", "phi0", "h0", "Ts", "psi_ref", "kp_h", "ki_h", "kd_h", "lim_h",
           "kp_psi", "ki_psi", "kd_psi", "lim_psi", "lat_onboard", "use_d", "closed",
           "with_lat", "has_du_lon", "has_du_lat", "Np_lon", "Np_lat", "N_B")
SHAPES = {"A_lon": (4, 4), "B_lon": (4, 1), "Q_lon": (4, 4), "C_lon": (3, 4), "R_lon": (3, 3),
          "A_lat": (4, 4), "B_lat": (4, 2), "Q_lat": (4, 4), "C_lat": (3, 4), "R_lat": (3, 3),
          "u0": (4,), "Kx_lon": (1, 3), "Ku_lon": (1, 1), "Kr_lon": (1, 1), "H_lon": (1, 1),
          "umin_lon": (1,), "umax_lon": (1,), "du_lon": (1,), "Kx_lat": (2, 4),
          "Ku_lat": (2, 2), "Kr_lat": (2, 2), "H_lat": (2, 2), "umin_lat": (2,),
          "umax_lat": (2,), "du_lat": (2,), "scalars": (len(SCALARS),)}
_K, K_LEN = _offsets(tuple((n, math.prod(s)) for n, s in SHAPES.items()))
(K_A_LON, K_B_LON, K_Q_LON, K_C_LON, K_R_LON, K_A_LAT, K_B_LAT, K_Q_LAT, K_C_LAT, K_R_LAT,
 K_U0, K_KX_LON, K_KU_LON, K_KR_LON, K_H_LON, K_UMIN_LON, K_UMAX_LON, K_DU_LON, K_KX_LAT,
 K_KU_LAT, K_KR_LAT, K_H_LAT, K_UMIN_LAT, K_UMAX_LAT, K_DU_LAT, K_SC) = _K.values()
(C_THETA0, C_PHI0, C_H0, C_TS, C_PSI_REF, C_KP_H, C_KI_H, C_KD_H, C_LIM_H, C_KP_PSI,
 C_KI_PSI, C_KD_PSI, C_LIM_PSI, C_LAT_ONBOARD, C_USE_D, C_CLOSED, C_WITH_LAT, C_HAS_DU_LON,
 C_HAS_DU_LAT, C_NP_LON, C_NP_LAT, C_N_B) = (K_SC + i for i in range(len(SCALARS)))

NO_Y = (0.0,) * N_MEASUREMENTS     # y(k) of a tick whose sensor packet did not come


def constants(kf_lon: Kfln, kf_lat: Kfln, u0: np.ndarray, trim: tuple[float, float, float],
              Ts: float, psi_ref: float, pid_h: Pid, pid_psi: Pid, lat_onboard: bool,
              use_d: bool, closed: tuple | None, n_b: int) -> np.ndarray:
    """The constants vector; ``closed``: the MPCs' :meth:`step_constants` (lon, and lat or
    None without a lateral MPC) when they are the N_c = 1 closed form, else None (P(k) is
    the caller's)."""
    v = np.zeros(K_LEN)

    def put(name: str, a: object) -> None:
        a = np.asarray(a, dtype=np.float64)
        if a.shape != SHAPES[name]:
            raise ValueError(f"the Cloud's compiled tick needs {name} of shape "
                             f"{SHAPES[name]}, not {a.shape}")
        v[_K[name]:_K[name] + a.size] = a.ravel()
    for ax, kf in (("lon", kf_lon), ("lat", kf_lat)):
        for m in "ABQCR":
            put(f"{m}_{ax}", getattr(kf, m))
    put("u0", u0)
    sc = dict.fromkeys(SCALARS, 0.0)
    sc.update(theta0=trim[0], phi0=trim[1], h0=trim[2], Ts=Ts, psi_ref=psi_ref,
              lat_onboard=lat_onboard, use_d=use_d, closed=closed is not None, N_B=n_b)
    for ax, p in (("h", pid_h), ("psi", pid_psi)):
        sc.update({f"kp_{ax}": p.kp, f"ki_{ax}": p.ki, f"kd_{ax}": p.kd, f"lim_{ax}": p.bound})
    if closed is not None:
        lon, lat = closed
        sc["with_lat"] = lat is not None
        for ax, consts in (("lon", lon), ("lat", lat)):
            if consts is None:
                continue
            Kx, Ku, Kr, H, umin, umax, du, has_du, Np = consts
            for name, a in (("Kx", Kx), ("Ku", Ku), ("Kr", Kr), ("H", H), ("umin", umin),
                            ("umax", umax), ("du", du)):
                put(f"{name}_{ax}", a)
            sc[f"has_du_{ax}"], sc[f"Np_{ax}"] = has_du, Np
    put("scalars", [float(sc[n]) for n in SCALARS])
    return v


def state(x_lon: np.ndarray, P_lon: np.ndarray, x_lat: np.ndarray, P_lat: np.ndarray,
          d_lon: np.ndarray, d_lat: np.ndarray, u_kf: np.ndarray,
          pid_h: tuple[float, float], pid_psi: tuple[float, float], psi: float) -> np.ndarray:
    """The state vector of these parts (the kernels, which compile no bounds checks, read
    it by fixed offsets: its length is checked)."""
    s = np.concatenate([np.ravel(a) for a in (x_lon, P_lon, x_lat, P_lat, d_lon, d_lat,
                                              u_kf, pid_h, pid_psi, (psi,))]).astype(float)
    if s.shape != (S_LEN,):
        raise ValueError(f"the Cloud's state holds {S_LEN} numbers, not {s.size}")
    return s


def kfln_view(s: np.ndarray, axis: str) -> KflnState:
    """One axis's (``lon``, ``lat``) estimate and covariance in state vector ``s``: views."""
    x, P = _AXES[axis]
    return KflnState(s[x:x + 4], s[P:P + 16].reshape(4, 4))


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


_pid = njit(cache=True)(pid_update)
_wrap = njit(cache=True)(wrap_angle)


@njit(cache=True)
def _m(v: np.ndarray, at: int, r: int, c: int) -> np.ndarray:
    return v[at:at + r * c].reshape((r, c))


@njit(cache=True)
def _store_axes(s: np.ndarray, xl: np.ndarray, Pl: np.ndarray, xa: np.ndarray,
                Pa: np.ndarray) -> None:
    """Both axes' estimates and covariances into state vector ``s``."""
    s[S_X_LON:S_X_LON + 4] = xl
    s[S_P_LON:S_P_LON + 16] = Pl.ravel()
    s[S_X_LAT:S_X_LAT + 4] = xa
    s[S_P_LAT:S_P_LAT + 16] = Pa.ravel()


@njit(cache=True)
def sensor_tick(kc: np.ndarray, s0: np.ndarray, y: tuple, has_y: bool,
                h_ref: float) -> tuple:
    """The sensor half of a tick: (state, P(k) or an empty (0, 4) for a caller's own
    inner loop, theta_ref and phi_ref from trim, h_hat)."""
    s = s0.copy()
    theta0, phi0, h0, Ts = kc[C_THETA0], kc[C_PHI0], kc[C_H0], kc[C_TS]
    if has_y:
        xl, Pl, xa, Pa = _correct_axes(
            y, s[S_X_LON:S_X_LON + 4], _m(s, S_P_LON, 4, 4), _m(kc, K_C_LON, 3, 4),
            _m(kc, K_R_LON, 3, 3), s[S_X_LAT:S_X_LAT + 4], _m(s, S_P_LAT, 4, 4),
            _m(kc, K_C_LAT, 3, 4), _m(kc, K_R_LAT, 3, 3), s[S_D_LON:S_D_LON + 1],
            s[S_D_LAT:S_D_LAT + 2], theta0, phi0, h0)
        _store_axes(s, xl, Pl, xa, Pa)
        s[S_PSI] = y[Y_PSI]
    x_lon, x_lat = s[S_X_LON:S_X_LON + 4], s[S_X_LAT:S_X_LAT + 4]
    h_hat = h0 - x_lon[LON_Z]
    s[S_PID_H], s[S_PID_H + 1], theta_ref = _pid(
        kc[C_KP_H], kc[C_KI_H], kc[C_KD_H], Ts, kc[C_LIM_H], s[S_PID_H], s[S_PID_H + 1],
        h_ref - h_hat, h_hat)
    phi_ref = 0.0                                       # the UAV's own, when onboard
    if kc[C_LAT_ONBOARD] == 0.0:
        psi = s[S_PSI]
        s[S_PID_PSI], s[S_PID_PSI + 1], phi_ref = _pid(
            kc[C_KP_PSI], kc[C_KI_PSI], kc[C_KD_PSI], Ts, kc[C_LIM_PSI], s[S_PID_PSI],
            s[S_PID_PSI + 1], _wrap(kc[C_PSI_REF] - psi), psi)
    if kc[C_CLOSED] == 0.0:
        return s, np.empty((0, 4)), theta_ref, phi_ref, h_hat
    r_lon, r_lat = np.zeros(1), np.zeros(2)
    r_lon[0], r_lat[0] = theta_ref, phi_ref
    use_d = kc[C_USE_D] != 0.0
    d_lon = s[S_D_LON:S_D_LON + 1] if use_d else np.zeros(1)
    d_lat = s[S_D_LAT:S_D_LAT + 2] if use_d else np.zeros(2)
    seq = _mpc_sequence(
        kc[K_U0:K_U0 + 4], s[S_U_KF:S_U_KF + 4], int(kc[C_N_B]), x_lon, r_lon, d_lon,
        _m(kc, K_KX_LON, 1, 3), _m(kc, K_KU_LON, 1, 1), _m(kc, K_KR_LON, 1, 1),
        _m(kc, K_H_LON, 1, 1), kc[K_UMIN_LON:K_UMIN_LON + 1], kc[K_UMAX_LON:K_UMAX_LON + 1],
        kc[K_DU_LON:K_DU_LON + 1], kc[C_HAS_DU_LON] != 0.0, int(kc[C_NP_LON]),
        kc[C_WITH_LAT] != 0.0, x_lat, r_lat, d_lat, _m(kc, K_KX_LAT, 2, 4),
        _m(kc, K_KU_LAT, 2, 2), _m(kc, K_KR_LAT, 2, 2), _m(kc, K_H_LAT, 2, 2),
        kc[K_UMIN_LAT:K_UMIN_LAT + 2], kc[K_UMAX_LAT:K_UMAX_LAT + 2],
        kc[K_DU_LAT:K_DU_LAT + 2], kc[C_HAS_DU_LAT] != 0.0, int(kc[C_NP_LAT]))
    return s, seq, theta_ref, phi_ref, h_hat


@njit(cache=True)
def ack_tick(kc: np.ndarray, s0: np.ndarray, u_kf: np.ndarray) -> np.ndarray:
    """The ACK half: the prediction to k+1 with u_KF(k) (absolute), and the heading."""
    s = s0.copy()
    xl, Pl, xa, Pa, psi = _predict_axes(
        s[S_X_LON:S_X_LON + 4], _m(s, S_P_LON, 4, 4), _m(kc, K_A_LON, 4, 4),
        _m(kc, K_B_LON, 4, 1), _m(kc, K_Q_LON, 4, 4), s[S_X_LAT:S_X_LAT + 4],
        _m(s, S_P_LAT, 4, 4), _m(kc, K_A_LAT, 4, 4), _m(kc, K_B_LAT, 4, 2),
        _m(kc, K_Q_LAT, 4, 4), u_kf - kc[K_U0:K_U0 + 4], s[S_PSI], kc[C_TS], kc[C_THETA0],
        kc[C_PHI0])
    _store_axes(s, xl, Pl, xa, Pa)
    s[S_U_KF:S_U_KF + 4] = u_kf
    s[S_PSI] = _wrap(psi)
    return s
