"""Tiny dense linear algebra in explicit loops, for the per-tick kernels.

BLAS and LAPACK pick code paths by memory alignment, so the same product can differ in
the last bit between two processes; the in-process loop and the distributed nodes must
agree to the bit (issue #4's determinism test), so the per-tick math avoids them.
"""

from __future__ import annotations

import numpy as np

from cloudwing.common.kernels import njit


@njit(cache=True)
def matvec(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    n, m = A.shape
    out = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(m):
            acc += A[i, j] * x[j]
        out[i] = acc
    return out


@njit(cache=True)
def solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with A x = b by Gaussian elimination with partial pivoting (A small, non-singular)."""
    n = b.shape[0]
    M = np.empty((n, n + 1))
    for i in range(n):
        for j in range(n):
            M[i, j] = A[i, j]
        M[i, n] = b[i]
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(M[r, c]) > abs(M[p, c]):
                p = r
        if p != c:
            for j in range(n + 1):
                M[c, j], M[p, j] = M[p, j], M[c, j]
        for r in range(c + 1, n):
            f = M[r, c] / M[c, c]
            for j in range(c, n + 1):
                M[r, j] -= f * M[c, j]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        acc = M[i, n]
        for j in range(i + 1, n):
            acc -= M[i, j] * x[j]
        x[i] = acc / M[i, i]
    return x


@njit(cache=True, inline="always")
def _gemm(C0: np.ndarray, A: np.ndarray, B: np.ndarray, b_transposed: bool,
          sign: float, from_zero: bool) -> np.ndarray:
    """C0 + sign A B (or A B'), each entry accumulated from C0's (or 0.0) in the order of
    k.  sign is +-1, so sign * a * b is exactly +-(a * b): the kernels below are the plain
    loops they read as, to the bit."""
    n, m = A.shape[0], A.shape[1]
    q = B.shape[0] if b_transposed else B.shape[1]
    out = np.empty((n, q))
    for i in range(n):
        for j in range(q):
            acc = 0.0 if from_zero else C0[i, j]
            for k in range(m):
                acc += sign * A[i, k] * (B[j, k] if b_transposed else B[k, j])
            out[i, j] = acc
    return out


@njit(cache=True, inline="always")
def mul(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A B."""
    return _gemm(A, A, B, False, 1.0, True)


@njit(cache=True, inline="always")
def mul_abt(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A B'."""
    return _gemm(A, A, B, True, 1.0, True)


@njit(cache=True, inline="always")
def add_mul(C0: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """C0 + A B."""
    return _gemm(C0, A, B, False, 1.0, False)


@njit(cache=True, inline="always")
def add_mul_abt(C0: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """C0 + A B'."""
    return _gemm(C0, A, B, True, 1.0, False)


@njit(cache=True, inline="always")
def sub_mul_abt(C0: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """C0 - A B'."""
    return _gemm(C0, A, B, True, -1.0, False)


@njit(cache=True, inline="always")
def add_matvec(x0: np.ndarray, A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """x0 + A v, each entry accumulated from x0's."""
    return _gemm(x0.reshape(-1, 1), A, v.reshape(-1, 1), False, 1.0, False).ravel()


@njit(cache=True, inline="always")
def sub_matvec(y0: np.ndarray, A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """y0 - A x, each entry accumulated from y0's."""
    return _gemm(y0.reshape(-1, 1), A, x.reshape(-1, 1), False, -1.0, False).ravel()


@njit(cache=True, inline="always")
def inverse(A: np.ndarray) -> np.ndarray:
    """A^-1 by Gauss-Jordan elimination without pivoting (A small, positive definite)."""
    n = A.shape[0]
    M = np.zeros((n, 2 * n))
    for i in range(n):
        for j in range(n):
            M[i, j] = A[i, j]
        M[i, n + i] = 1.0
    for c in range(n):
        piv = M[c, c]
        for j in range(2 * n):
            M[c, j] /= piv
        for r in range(n):
            if r != c:
                f = M[r, c]
                for j in range(2 * n):
                    M[r, j] -= f * M[c, j]
    return M[:, n:]


@njit(cache=True, inline="always")
def symmetrise(P: np.ndarray) -> np.ndarray:
    """(P + P') / 2, in place; P."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v
    return P
