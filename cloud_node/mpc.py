"""Inner-loop MPC on the incremental model, eq. (3)-(9), solved with OSQP.

Augmented state x_bar(k) = (x(k), u(k-1)) with M = [[A, B], [0, I]], N = [B; I],
Q = [C, 0] (eq. (3)-(4)); prediction Y = F x_bar + H dU (eq. (5)) with
F = [QM; ...; QM^Np], H_ij = Q M^(i-j) N; disturbance term D = 1 d(k),
d(k) = y_p(k) - y_hat(k|k-1) (eq. (7)-(8)); cost ||Y_up - Y_ref||^2_Qy + ||dU||^2_R
under du_min <= dU <= du_max and u_min <= u <= u_max (eq. (9)).

OSQP is set up once; each step updates q, l, u and warm-starts.  With N_c = 1 the QP is
a box QP in m variables (paper-notes §5) and ``solver="auto"`` solves it exactly by active-set
enumeration instead (tested against OSQP).  The result is the whole input sequence over
the horizon: with N_c < N_p the last move is held (u(k+j) = u(k+N_c-1) for j >= N_c).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import osqp
import scipy.sparse as sp

from cloudwing.common.kernels import njit
from cloudwing.common.smallmat import matvec, solve

Solver = Literal["auto", "osqp", "closed_form"]
RHO0 = 0.1            # OSQP's initial ADMM step (its default), also a cold hand-over's


@dataclass(slots=True)      # made twice a tick; a frozen dataclass costs 5x to build
class MpcResult:
    u_seq: np.ndarray     # (Np, m) inputs u(k) .. u(k+Np-1), deviations from trim
    u_prev: np.ndarray    # the input the moves start from
    Nc: int
    status: str           # "solved_closed_form", or OSQP's status text
    iterations: int

    @property
    def du(self) -> np.ndarray:
        """(Nc, m) moves dU of eq. (5)."""
        u = np.vstack([self.u_prev[None, :], self.u_seq[: self.Nc]])
        return np.diff(u, axis=0)


def prediction_matrices(A: np.ndarray, B: np.ndarray, C: np.ndarray, Np: int,
                        Nc: int) -> tuple[np.ndarray, np.ndarray]:
    """F (Np*p x n+m) and H (Np*p x Nc*m) of eq. (5) for the incremental model (4)."""
    n, m = B.shape
    p = C.shape[0]
    M = np.block([[A, B], [np.zeros((m, n)), np.eye(m)]])
    Nn = np.vstack([B, np.eye(m)])
    Qo = np.hstack([C, np.zeros((p, m))])
    F = np.zeros((Np * p, n + m))
    H = np.zeros((Np * p, Nc * m))
    QMi = [Qo]                       # Q M^0, Q M^1, ...
    for _ in range(Np):
        QMi.append(QMi[-1] @ M)
    for i in range(Np):
        F[i * p:(i + 1) * p] = QMi[i + 1]
        for j in range(min(i + 1, Nc)):
            H[i * p:(i + 1) * p, j * m:(j + 1) * m] = QMi[i - j] @ Nn
    return F, H


@njit(cache=True)
def _within(z: np.ndarray, lb: np.ndarray, ub: np.ndarray, tol: float) -> bool:
    for i in range(z.shape[0]):
        if z[i] < lb[i] - tol or z[i] > ub[i] + tol:
            return False
    return True


@njit(cache=True)
def _active_set(code: int, n: int) -> np.ndarray:
    """Active set number ``code`` of 3^n: per variable 0 free, 1 at lb, 2 at ub."""
    state = np.empty(n, dtype=np.int64)
    for i in range(n):
        state[i] = code % 3
        code //= 3
    return state


@njit(cache=True)
def _solve_active(H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray,
                  state: np.ndarray) -> np.ndarray:
    """The minimiser with the active variables at their bounds, the free ones optimal."""
    n = g.shape[0]
    zc = np.empty(n)
    nf = 0
    for i in range(n):
        if state[i] == 1:
            zc[i] = lb[i]
        elif state[i] == 2:
            zc[i] = ub[i]
        else:
            nf += 1
    if nf == 0:
        return zc
    idx = np.empty(nf, dtype=np.int64)
    j = 0
    for i in range(n):
        if state[i] == 0:
            idx[j] = i
            j += 1
    Hf = np.empty((nf, nf))
    rhs = np.empty(nf)
    for a in range(nf):
        ia = idx[a]
        acc = -g[ia]
        for i in range(n):
            if state[i] != 0:
                acc -= H[ia, i] * zc[i]
        rhs[a] = acc
        for b in range(nf):
            Hf[a, b] = H[ia, idx[b]]
    zf = solve(Hf, rhs)
    for a in range(nf):
        zc[idx[a]] = zf[a]
    return zc


@njit(cache=True)
def _kkt(H: np.ndarray, g: np.ndarray, zc: np.ndarray, state: np.ndarray) -> bool:
    """The multipliers of the active bounds have the right sign."""
    grad = matvec(H, zc) + g
    for i in range(g.shape[0]):
        if state[i] == 1 and grad[i] < -1e-12 * (1.0 + abs(g[i])):
            return False
        if state[i] == 2 and grad[i] > 1e-12 * (1.0 + abs(g[i])):
            return False
    return True


@njit(cache=True)
def box_qp(H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """Exact minimiser of z'Hz + 2g'z on lb <= z <= ub (H > 0, few variables).

    Tries the unconstrained optimum first, then every active set (3^n) until the KKT
    conditions hold; a strictly convex QP has exactly one KKT point.
    """
    n = g.shape[0]
    z = solve(H, -g)
    if _within(z, lb, ub, 0.0):
        return z
    best = np.empty(n)
    for code in range(1, 3**n):
        state = _active_set(code, n)
        zc = _solve_active(H, g, lb, ub, state)
        if not _within(zc, lb, ub, 1e-12):
            continue
        if _kkt(H, g, zc, state):
            return zc
        best[:] = zc
    return best


@njit(cache=True)
def _solve_box(Hqp: np.ndarray, g: np.ndarray, u_prev: np.ndarray, u_min: np.ndarray,
               u_max: np.ndarray, du_max: np.ndarray, has_du: bool) -> np.ndarray:
    """N_c = 1: the box QP of paper-notes §5, bounds [max(du_min, u_min - u),
    min(du_max, u_max - u)]."""
    m = g.shape[0]
    lb = u_min - u_prev
    ub = u_max - u_prev
    for i in range(m):
        if has_du:
            lb[i] = max(lb[i], -du_max[i])
            ub[i] = min(ub[i], du_max[i])
        ub[i] = max(ub[i], lb[i])   # u_prev outside the limits: the nearest feasible move
    if m == 1:
        z = np.empty(1)
        z[0] = min(max(-g[0] / Hqp[0, 0], lb[0]), ub[0])
        return z
    return box_qp(Hqp, g, lb, ub)


@njit(cache=True)
def _gradient(Kx: np.ndarray, Ku: np.ndarray, Kr: np.ndarray, x: np.ndarray,
              u_prev: np.ndarray, y_ref: np.ndarray, d: np.ndarray) -> np.ndarray:
    return matvec(Kx, x) + matvec(Ku, u_prev) + matvec(Kr, d - y_ref)


@njit(cache=True)
def _closed_form_step(Kx: np.ndarray, Ku: np.ndarray, Kr: np.ndarray, Hqp: np.ndarray,
                      x: np.ndarray, u_prev: np.ndarray, y_ref: np.ndarray, d: np.ndarray,
                      u_min: np.ndarray, u_max: np.ndarray, du_max: np.ndarray, has_du: bool,
                      Np: int) -> np.ndarray:
    """Gradient, exact box-QP move and the held sequence (Np, m) in one compiled call."""
    g = matvec(Kx, x) + matvec(Ku, u_prev) + matvec(Kr, d - y_ref)
    z = _solve_box(Hqp, g, u_prev, u_min, u_max, du_max, has_du)
    m = u_prev.shape[0]
    seq = np.empty((Np, m))
    for j in range(Np):
        for i in range(m):
            seq[j, i] = u_prev[i] + z[i]
    return seq


@njit(cache=True)
def _osqp_bounds(u_prev: np.ndarray, u_min: np.ndarray, u_max: np.ndarray, du_max: np.ndarray,
                 has_du: bool, Nc: int) -> tuple[np.ndarray, np.ndarray]:
    """l, u of the rows [T; I without its first block]: deflections, then later moves."""
    m = u_prev.shape[0]
    rows = Nc * m + ((Nc - 1) * m if has_du else 0)
    lo, hi = np.empty(rows), np.empty(rows)
    for j in range(Nc):
        for i in range(m):
            lo[j * m + i] = u_min[i] - u_prev[i]
            hi[j * m + i] = u_max[i] - u_prev[i]
    if has_du:
        for i in range(m):   # first move: rate and deflection bounds share the row
            lo[i] = max(lo[i], -du_max[i])
            hi[i] = max(min(hi[i], du_max[i]), lo[i])
        for r in range(Nc * m, rows):
            i = (r - Nc * m) % m
            lo[r], hi[r] = -du_max[i], du_max[i]
    return lo, hi


@njit(cache=True)
def _project_moves(z: np.ndarray, u_prev: np.ndarray, u_min: np.ndarray, u_max: np.ndarray,
                   du_max: np.ndarray, has_du: bool, Nc: int) -> np.ndarray:
    """Clip OSQP's tolerance-level violations so no command leaves its limits."""
    m = u_prev.shape[0]
    out = np.empty(Nc * m)
    u = u_prev.copy()
    for j in range(Nc):
        for i in range(m):
            d = z[j * m + i]
            if has_du:
                d = min(max(d, -du_max[i]), du_max[i])
            nxt = min(max(u[i] + d, u_min[i]), u_max[i])
            out[j * m + i] = nxt - u[i]
            u[i] = nxt
    return out


class Mpc:
    """One axis of the inner loop: model, weights and constraints, OSQP workspace."""

    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, *, Np: int, Nc: int,
                 qy: np.ndarray, r_du: np.ndarray, u_min: np.ndarray, u_max: np.ndarray,
                 du_max: np.ndarray | None, solver: Solver = "auto",
                 eps: float = 1e-6) -> None:
        if Np < 1 or Nc < 1:
            raise ValueError(f"horizons must be >= 1, got Np={Np}, Nc={Nc}")
        if Nc > Np:
            raise ValueError(f"control horizon Nc={Nc} cannot exceed prediction horizon Np={Np}")
        if solver not in ("auto", "osqp", "closed_form"):
            raise ValueError(f"solver must be auto, osqp or closed_form, got {solver!r}")
        self.n, self.m = B.shape
        self.p = C.shape[0]
        self.Np, self.Nc = Np, Nc
        self.u_min = np.asarray(u_min, dtype=float).reshape(self.m)
        self.u_max = np.asarray(u_max, dtype=float).reshape(self.m)
        self.du_max = None if du_max is None else np.asarray(du_max, dtype=float).reshape(self.m)
        self._du = np.zeros(self.m) if self.du_max is None else self.du_max
        if solver == "closed_form" and Nc != 1:
            raise ValueError("the closed-form solver needs Nc = 1 (a box QP); use osqp")
        self.closed_form = solver == "closed_form" or (solver == "auto" and Nc == 1)
        self.F, self.H = prediction_matrices(A, B, C, Np, Nc)
        Qy = np.diag(np.tile(np.asarray(qy, dtype=float).reshape(self.p), Np))
        Rd = np.diag(np.tile(np.asarray(r_du, dtype=float).reshape(self.m), Nc))
        self.Hqp = self.H.T @ Qy @ self.H + Rd           # cost = dU'Hqp dU + 2 dU'g
        G = self.H.T @ Qy
        # g = G (F x_bar + 1 (d - y_ref)), split so a step is three small products
        self.Kx = np.ascontiguousarray(G @ self.F[:, : self.n])
        self.Ku = np.ascontiguousarray(G @ self.F[:, self.n:])
        self.Kr = np.ascontiguousarray(G @ np.tile(np.eye(self.p), (Np, 1)))
        nz = Nc * self.m
        # u(k+j) = u_prev + T_j dU: cumulative-sum rows for the deflection constraints.  The
        # first move's rate bound is on the same row as its deflection bound (T_0 = I); the
        # two are merged, because duplicate rows make OSQP's multipliers degenerate and slow.
        self.T = np.kron(np.tril(np.ones((Nc, Nc))), np.eye(self.m))
        rows = [self.T] if self.du_max is None else [self.T, np.eye(nz)[self.m:]]
        self.Acon = np.vstack(rows)
        # the closed form's arguments around (x, u_prev, y_ref, d), fixed from here on
        self._gains = (self.Kx, self.Ku, self.Kr, self.Hqp)
        self._limits = (self.u_min, self.u_max, self._du, self.du_max is not None, self.Np)
        self._osqp: osqp.OSQP | None = None
        self._last: object = None                  # OSQP's last result (the hand-over's)
        if not self.closed_form:
            self._osqp = osqp.OSQP()
            lo, hi = self._bounds(np.zeros(self.m))
            self._osqp.setup(sp.csc_matrix(np.triu(2.0 * self.Hqp)), np.zeros(nz),
                             sp.csc_matrix(self.Acon), lo, hi, verbose=False, warm_starting=True,
                             polishing=False, eps_abs=eps, eps_rel=eps, max_iter=20000,
                             rho=RHO0)

    def step_constants(self) -> tuple:
        """What :func:`_closed_form_step` takes besides the estimate, input, reference and
        d: (Kx, Ku, Kr, Hqp, u_min, u_max, du_max, has_du, Np), for a caller that fuses
        the step into its own compiled call (:mod:`cloud_node.cloud`)."""
        return (*self._gains, *self._limits)

    def _bounds(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _osqp_bounds(u_prev, self.u_min, self.u_max, self._du, self.du_max is not None,
                            self.Nc)

    def gradient(self, x_hat: np.ndarray, u_prev: np.ndarray, y_ref: np.ndarray,
                 d: np.ndarray) -> np.ndarray:
        """g of the cost dU'Hqp dU + 2 dU'g for this estimate, input and reference."""
        return _gradient(self.Kx, self.Ku, self.Kr, x_hat, u_prev, y_ref, d)

    def solve(self, x_hat: np.ndarray, u_prev: np.ndarray, y_ref: np.ndarray,
              d: np.ndarray) -> MpcResult:
        """Optimal moves for estimate ``x_hat``, previous input ``u_prev`` (deviations)."""
        if self._osqp is None:
            seq = _closed_form_step(*self._gains, x_hat, u_prev, y_ref, d, *self._limits)
            return MpcResult(u_seq=seq, u_prev=u_prev, Nc=1, status="solved_closed_form",
                             iterations=0)
        g = self.gradient(x_hat, u_prev, y_ref, d)
        lo, hi = self._bounds(u_prev)
        self._osqp.update(q=2.0 * g, l=lo, u=hi)
        res = self._osqp.solve(raise_error=False)
        status, iters = str(res.info.status), int(res.info.iter)
        self._last = res
        z = res.x
        if z is None or not np.all(np.isfinite(z)):
            z = np.zeros(self.Nc * self.m)   # hold the previous input rather than NaN
        z = self._project(z, u_prev)
        du = z.reshape(self.Nc, self.m)
        u_seq = np.empty((self.Np, self.m))
        u_seq[: self.Nc] = u_prev + np.cumsum(du, axis=0)
        u_seq[self.Nc:] = u_seq[self.Nc - 1]
        return MpcResult(u_seq=u_seq, u_prev=u_prev, Nc=self.Nc, status=status,
                         iterations=iters)

    @property
    def warm_sizes(self) -> tuple[int, int] | None:
        """The lengths of OSQP's (x, y); None for the closed form."""
        return None if self._osqp is None else (self.Nc * self.m, self.Acon.shape[0])

    def warm_state(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        """OSQP's warm start after the last solve: (x, y, rho); None for the closed form
        or before any solve (shard hand-over, issue #10)."""
        res: Any = self._last
        if self._osqp is None or res is None or isinstance(res, tuple):
            return res
        return (np.array(res.x, dtype=float), np.array(res.y, dtype=float),
                float(res.info.rho_estimate))

    def warm_start(self, warm: tuple[np.ndarray, np.ndarray, float] | None) -> None:
        """Start the next solve from ``warm`` (:meth:`warm_state`).  OSQP's own iterate
        also holds z and the rho it adapted; both ends of a hand-over call this with the
        same state, so they go on identically (a solve differs from one without the
        hand-over at OSQP's tolerance only)."""
        if self._osqp is None:
            return
        x, y, rho = warm if warm is not None else (     # none to hand on: both ends cold
            np.zeros(self.warm_sizes[0]), np.zeros(self.warm_sizes[1]), RHO0)  # type: ignore[index]
        if (len(x), len(y)) != self.warm_sizes:   # OSQP itself does not check (1.1.3)
            raise ValueError(f"warm start of sizes {(len(x), len(y))}, not "
                             f"{self.warm_sizes}")
        self._osqp.warm_start(x=x, y=y)
        self._osqp.update_settings(rho=rho)
        self._last = warm

    def _project(self, z: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        return _project_moves(np.ascontiguousarray(z, dtype=np.float64), u_prev, self.u_min,
                              self.u_max, self._du, self.du_max is not None, self.Nc)
