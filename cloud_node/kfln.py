"""Kalman filter for lossy networks (KFLN), eq. (11)-(12).

The correction is gated by the arrival indicator mu(k) in {0, 1}: with mu = 0 the filter
is pure prediction and P grows as A P A' + Q.  The input of the prediction is u_KF, the
input the controller buffer Bc says the actuator really applied (Algorithm 1).

Covariances follow the dimensions (paper-notes §1): the 4x4 process noise is the paper's
diag(5e-7, 5e-7, 5e-7, 1e-2), the 3x3 measurement noise diag(5e-7, 5e-7, 1e-2), whatever
the sentence in the paper calls them.  State is explicit: ``KflnState(x, P)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cloudwing.common.kernels import njit
from cloudwing.common.smallmat import (
    add_matvec,
    add_mul,
    add_mul_abt,
    inverse,
    matvec,
    mul,
    mul_abt,
    sub_matvec,
    sub_mul_abt,
    symmetrise,
)


class KflnState(NamedTuple):
    x: np.ndarray   # estimate (deviation from trim)
    P: np.ndarray   # its covariance


@njit(cache=True)
def _correct(x: np.ndarray, P: np.ndarray, y: np.ndarray, C: np.ndarray,
             R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (12) with mu = 1: K = P C' (C P C' + R)^-1, x + K (y - C x), P - K C P."""
    PCt = mul_abt(P, C)
    K = mul(PCt, inverse(add_mul(R, C, PCt)))
    x_new = add_matvec(x, K, sub_matvec(y, C, x))
    return x_new, symmetrise(sub_mul_abt(P, K, PCt))     # P - K (P C')'


@njit(cache=True)
def _predict(x: np.ndarray, P: np.ndarray, u: np.ndarray, A: np.ndarray, B: np.ndarray,
             Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (11): A x + B u, A P A' + Q."""
    return add_matvec(matvec(A, x), B, u), add_mul_abt(Q, mul(A, P), A)


class Kfln:
    """Model and noise of one axis; the estimate travels in ``KflnState``."""

    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, Q: np.ndarray,
                 R: np.ndarray) -> None:
        n, m, p = A.shape[0], B.shape[1], C.shape[0]
        if A.shape != (n, n) or B.shape != (n, m) or C.shape != (p, n):
            raise ValueError(f"inconsistent shapes A{A.shape} B{B.shape} C{C.shape}")
        if Q.shape != (n, n) or R.shape != (p, p):
            raise ValueError(f"process noise must be {n}x{n} and measurement noise {p}x{p}, "
                             f"got {Q.shape} and {R.shape} (paper-notes §1)")
        self.A = np.ascontiguousarray(A, dtype=np.float64)
        self.B = np.ascontiguousarray(B, dtype=np.float64)
        self.C = np.ascontiguousarray(C, dtype=np.float64)
        self.Q = np.ascontiguousarray(Q, dtype=np.float64)
        self.R = np.ascontiguousarray(R, dtype=np.float64)

    def initial(self, x0: np.ndarray | None = None, P0: np.ndarray | None = None) -> KflnState:
        n = self.A.shape[0]
        x = np.zeros(n) if x0 is None else np.array(x0, dtype=np.float64)
        P = self.Q.copy() if P0 is None else np.array(P0, dtype=np.float64)
        return KflnState(x, P)

    def correct(self, s: KflnState, y: np.ndarray | None, mu: int) -> KflnState:
        """Eq. (12): x(k|k) = x(k|k-1) + mu K (y - C x(k|k-1)); P(k|k) = (I - mu K C) P."""
        if not mu or y is None:
            return s
        x, P = _correct(s.x, s.P, y, self.C, self.R)
        return KflnState(x, P)

    def predict(self, s: KflnState, u_kf: np.ndarray) -> KflnState:
        """Eq. (11): x(k+1|k) = A x(k|k) + B u_KF(k); P(k+1|k) = A P A' + Q."""
        x, P = _predict(s.x, s.P, u_kf, self.A, self.B, self.Q)
        return KflnState(x, P)
