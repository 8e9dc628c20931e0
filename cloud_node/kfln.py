"""Kalman filter for lossy networks (KFLN), eq. (11)-(12).

The correction is gated by the arrival indicator mu(k) in {0, 1}: with mu = 0 the filter
is pure prediction and P grows as A P A' + Q.  The input of the prediction is u_KF, the
input the controller buffer Bc says the actuator really applied (Algorithm 1).

Covariances follow the dimensions (NOTES §1): the 4x4 process noise is the paper's
diag(5e-7, 5e-7, 5e-7, 1e-2), the 3x3 measurement noise diag(5e-7, 5e-7, 1e-2), whatever
the sentence in the paper calls them.  State is explicit: ``KflnState(x, P)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class KflnState(NamedTuple):
    x: np.ndarray   # estimate (deviation from trim)
    P: np.ndarray   # its covariance


@njit(cache=True)
def _correct(x: np.ndarray, P: np.ndarray, y: np.ndarray, C: np.ndarray,
             R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (12) with mu = 1, in explicit loops (the matrices are 4x4 and 3x4)."""
    n, p = x.shape[0], y.shape[0]
    PCt = np.zeros((n, p))
    for i in range(n):
        for j in range(p):
            acc = 0.0
            for k in range(n):
                acc += P[i, k] * C[j, k]
            PCt[i, j] = acc
    # S = C P C' + R, then Sinv by Gauss-Jordan (S is symmetric positive definite)
    S = np.zeros((p, 2 * p))
    for i in range(p):
        for j in range(p):
            acc = R[i, j]
            for k in range(n):
                acc += C[i, k] * PCt[k, j]
            S[i, j] = acc
        S[i, p + i] = 1.0
    for c in range(p):
        piv = S[c, c]
        for j in range(2 * p):
            S[c, j] /= piv
        for r in range(p):
            if r != c:
                f = S[r, c]
                for j in range(2 * p):
                    S[r, j] -= f * S[c, j]
    K = np.zeros((n, p))
    for i in range(n):
        for j in range(p):
            acc = 0.0
            for k in range(p):
                acc += PCt[i, k] * S[k, p + j]
            K[i, j] = acc
    innov = np.empty(p)
    for j in range(p):
        acc = y[j]
        for k in range(n):
            acc -= C[j, k] * x[k]
        innov[j] = acc
    x_new = x.copy()
    for i in range(n):
        for j in range(p):
            x_new[i] += K[i, j] * innov[j]
    # P - K C P = P - K (P C')'
    P_new = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            acc = P[i, j]
            for k in range(p):
                acc -= K[i, k] * PCt[j, k]
            P_new[i, j] = acc
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P_new[i, j] + P_new[j, i])
            P_new[i, j] = v
            P_new[j, i] = v
    return x_new, P_new


@njit(cache=True)
def _predict(x: np.ndarray, P: np.ndarray, u: np.ndarray, A: np.ndarray, B: np.ndarray,
             Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (11) in explicit loops."""
    n, m = x.shape[0], u.shape[0]
    x_new = np.empty(n)
    for i in range(n):
        acc = 0.0
        for k in range(n):
            acc += A[i, k] * x[k]
        for k in range(m):
            acc += B[i, k] * u[k]
        x_new[i] = acc
    AP = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += A[i, k] * P[k, j]
            AP[i, j] = acc
    P_new = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            acc = Q[i, j]
            for k in range(n):
                acc += AP[i, k] * A[j, k]
            P_new[i, j] = acc
    return x_new, P_new


class Kfln:
    """Model and noise of one axis; the estimate travels in ``KflnState``."""

    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, Q: np.ndarray,
                 R: np.ndarray) -> None:
        n, m, p = A.shape[0], B.shape[1], C.shape[0]
        if A.shape != (n, n) or B.shape != (n, m) or C.shape != (p, n):
            raise ValueError(f"inconsistent shapes A{A.shape} B{B.shape} C{C.shape}")
        if Q.shape != (n, n) or R.shape != (p, p):
            raise ValueError(f"process noise must be {n}x{n} and measurement noise {p}x{p}, "
                             f"got {Q.shape} and {R.shape} (NOTES §1)")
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
