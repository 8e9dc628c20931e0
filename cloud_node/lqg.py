"""LQG baseline (Schenato et al. 2007, the paper's ref. [5]): KFLN + LQ state feedback.

The LQ regulator tracks the inner-loop reference (theta_ref, or phi_ref with zero
sideslip) around the steady state that reference implies:
``u = u_ss(r) - K (x_hat - x_ss(r))``, K from the discrete Riccati equation.  It knows
no constraints: its commands saturate at the servo.  On a lost packet the actuator
holds the last input (hold-input) or returns to trim (zero-input); both are played by
the same buffers as the MPC, with sequences (u) and (u, 0).

Weights: ``Q = C' diag(w) C`` on the tracked outputs and ``R = rho I``; with
``match="rise_time"`` rho is chosen so that the nominal (loss-free, unconstrained)
reference step has the same 10-90 % rise time as the MPC's, which is what makes the
comparison fair: equal nominal speed, so any difference under loss comes from the
loss strategy and the constraint handling, not from a timid or aggressive tuning.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.linalg import solve_discrete_are

from cloudwing.common.kernels import njit
from cloudwing.common.smallmat import matvec


@njit(cache=True)
def _lq_control(K: np.ndarray, Sx: np.ndarray, Su: np.ndarray, x_hat: np.ndarray,
                r: np.ndarray) -> np.ndarray:
    return matvec(Su, r) - matvec(K, x_hat - matvec(Sx, r))


def dlqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    P = solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def steady_state_map(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Matrix S with (x_ss, u_ss) = S r: x = A x + B u, C x = r (least squares if not square)."""
    n, m = B.shape
    p = C.shape[0]
    big = np.block([[A - np.eye(n), B], [C, np.zeros((p, m))]])
    rhs = np.vstack([np.zeros((n, p)), np.eye(p)])
    return np.linalg.lstsq(big, rhs, rcond=None)[0]


class LqTracker:
    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, q_out: np.ndarray,
                 rho: float) -> None:
        if not rho > 0.0:
            raise ValueError(f"LQ input weight rho must be > 0, got {rho}")
        self.A, self.B, self.C = A, B, C
        self.n, self.m = B.shape
        self.rho = float(rho)
        Q = C.T @ np.diag(np.asarray(q_out, dtype=float)) @ C + 1e-9 * np.eye(self.n)
        self.K = dlqr(A, B, Q, self.rho * np.eye(self.m))
        S = steady_state_map(A, B, C)
        self.Sx, self.Su = np.ascontiguousarray(S[: self.n]), np.ascontiguousarray(S[self.n:])

    def control(self, x_hat: np.ndarray, r: np.ndarray) -> np.ndarray:
        """u = u_ss(r) - K (x_hat - x_ss(r)), in loops (see common.smallmat)."""
        return _lq_control(self.K, self.Sx, self.Su, x_hat, r)


class LqServo:
    """The servo reading of the baseline: LQ on the KFLN estimate tracking altitude directly.

    Augmented state (x, xi) with xi(k+1) = xi(k) + Ts (h_ref - h): integral action on the
    altitude error, no outer PID and no theta_ref limit, so a large altitude error asks
    for whatever pitch the LQ wants and its commands saturate only at the servo.
    ``u = u_ss(h_ref) - Kx (x_hat - x_ss(h_ref)) - Ki xi``.
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, C_h: np.ndarray, Ts: float,
                 q_h: float, q_int: float, rho: float) -> None:
        if not rho > 0.0:
            raise ValueError(f"LQ input weight rho must be > 0, got {rho}")
        n, m = B.shape
        self.n, self.m, self.Ts, self.rho = n, m, Ts, float(rho)
        Aa = np.zeros((n + 1, n + 1))
        Aa[:n, :n] = A
        Aa[n, :n] = -Ts * C_h.ravel()
        Aa[n, n] = 1.0
        Ba = np.vstack([B, np.zeros((1, m))])
        Q = np.zeros((n + 1, n + 1))
        Q[:n, :n] = q_h * C_h.T @ C_h + 1e-9 * np.eye(n)
        Q[n, n] = q_int
        K = dlqr(Aa, Ba, Q, self.rho * np.eye(m))
        self.Kx = np.ascontiguousarray(K[:, :n])
        self.Ki = np.ascontiguousarray(K[:, n:])
        S = steady_state_map(A, B, C_h)
        self.Sx, self.Su = np.ascontiguousarray(S[:n]), np.ascontiguousarray(S[n:])
        self.C_h = np.ascontiguousarray(C_h.reshape(1, n))

    def control(self, x_hat: np.ndarray, xi: float, h_ref: float) -> np.ndarray:
        r = np.array([h_ref])
        return _lq_control(self.Kx, self.Sx, self.Su, x_hat, r) - self.Ki[:, 0] * xi

    def integrate(self, xi: float, x_hat: np.ndarray, h_ref: float) -> float:
        return xi + self.Ts * (h_ref - float(matvec(self.C_h, x_hat)[0]))


def rise_time(y: np.ndarray, target: float, Ts: float) -> float:
    """10-90 % rise time of a step response ``y`` towards ``target``."""
    y = np.asarray(y) / target
    i10 = int(np.argmax(y >= 0.1))
    i90 = int(np.argmax(y >= 0.9))
    if y[i90] < 0.9:
        return float("inf")
    return (i90 - i10) * Ts


def match_rho(make: Callable[[float], LqTracker], step_of: Callable[[LqTracker], float],
              target_rise_s: float, lo: float = 1e-6, hi: float = 1e4) -> float:
    """Bisection on log(rho) so that the LQ step rise time equals ``target_rise_s``."""
    a, b = np.log(lo), np.log(hi)
    for _ in range(60):
        mid = 0.5 * (a + b)
        t = step_of(make(float(np.exp(mid))))
        if t > target_rise_s:      # too slow: cheaper input
            b = mid
        else:
            a = mid
    return float(np.exp(0.5 * (a + b)))
