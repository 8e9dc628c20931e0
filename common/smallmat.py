"""Tiny dense linear algebra in explicit loops, for the per-tick kernels.

BLAS and LAPACK pick code paths by memory alignment, so the same product can differ in
the last bit between two processes; the in-process loop and the distributed nodes must
agree to the bit (issue #4's determinism test), so the per-tick math avoids them.
"""

from __future__ import annotations

import numpy as np
from numba import njit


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
