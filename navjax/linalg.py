"""Small dense linear algebra as plain XLA operations: Cholesky, triangular solves, SPD solves.

The filter's matrices are small (an innovation covariance S is at most 10 x 10, the error state
19 + 1), and its programs are batched (vmap over Monte Carlo runs and configurations).  On CPU,
``jnp.linalg.cholesky`` and ``jax.scipy.linalg.solve_triangular`` are LAPACK custom calls, and
jaxlib 0.10's LAPACK kernels fan a batch out over XLA's intra-op thread pool and wait on it from a
thread of that pool.  Two such calls running at once -- two devices of a sharded Monte Carlo, or
two independent calls of one program -- can then wait on each other for good (a 2-device study
at 64 runs per device hung at zero load; gdb showed both device threads in ``ParallelBatchMap``
of ``lapack_dtrsm_ffi``).  These functions unroll the textbook algorithms over the (static)
matrix size instead, so a program that uses them has no custom call: nothing to deadlock, and
XLA fuses the arithmetic with its neighbours.

    A = L L^T:  for j = 0..n-1:  l_j = A[:, j] / sqrt(A[j, j]) (rows >= j),  A -= l_j l_j^T
    L x = b:    for j = 0..n-1:  x_j = b_j / L[j, j],  b[j+1:] -= L[j+1:, j] x_j
    U x = b:    the same from the last row up

Each step is one fixed-shape elementwise expression over the whole matrix, which XLA fuses into
one kernel, so a factor and a solve are n kernels each.

A matrix that is not positive definite gives a factor with NaN entries (as LAPACK's does), so
``all(isfinite(L))`` tells a failed factorization.  The cost grows as n^3 in operations unrolled
at trace time: meant for n up to a few tens.  Differentiable by ordinary autodiff.
"""

from __future__ import annotations

import jax.numpy as jnp


def cholesky(A):
    """Lower Cholesky factor L of a symmetric positive definite ``A`` (..., n, n), A = L L^T, by
    n rank-one downdates; NaN entries where A is not positive definite."""
    n = A.shape[-1]
    below = jnp.arange(n)
    L = jnp.zeros_like(A)
    for j in range(n):
        c = jnp.where(below >= j, A[..., :, j] / jnp.sqrt(A[..., j, j, None]), 0.0)  # column j of L
        L = L.at[..., :, j].set(c)
        A = A - c[..., :, None] * c[..., None, :]
    return L


def _substitute(T, B, order, later):
    """Column-oriented substitution with the triangular T: for j in ``order``, x_j = b_j / T_jj,
    then b -= T[:, j] x_j on the rows ``later(j)`` still to solve."""
    vec = B.ndim == T.ndim - 1
    B = B[..., None] if vec else B
    rows = jnp.arange(T.shape[-1])[:, None]
    X = jnp.zeros_like(B)
    for j in order:
        x = B[..., j, :] / T[..., j, j, None]
        X = X.at[..., j, :].set(x)
        B = B - jnp.where(later(rows, j), T[..., :, j, None] * x[..., None, :], 0.0)
    return X[..., 0] if vec else X


def solve_lower(L, B):
    """X with L X = B, L lower triangular (..., n, n); B (..., n) or (..., n, m)."""
    return _substitute(L, B, range(L.shape[-1]), lambda r, j: r > j)


def solve_upper(U, B):
    """X with U X = B, U upper triangular (..., n, n); B (..., n) or (..., n, m)."""
    return _substitute(U, B, reversed(range(U.shape[-1])), lambda r, j: r < j)


def cho_solve(L, B):
    """X with (L L^T) X = B: two triangular solves with the Cholesky factor L."""
    return solve_upper(jnp.swapaxes(L, -1, -2), solve_lower(L, B))


def solve_spd(A, B):
    """X with A X = B for a symmetric positive definite A (..., n, n), through its Cholesky factor."""
    return cho_solve(cholesky(A), B)
