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
one kernel, so a factor and a solve are about n kernels each.  The columns (of L, of X) are
stacked once at the end: writing each into the result as it comes (``.at[:, j].set``) made XLA
emit about twice the kernels (a 7 x 7 factor: 25 fusions against 12; the whole filter program
of ``navjax run``: 482 fusions and 11 437 instructions against 430 and 10 312, and 400 against
374 kernels per epoch besides the strapdown; session 22).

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
    cols = []
    for j in range(n):
        c = jnp.where(below >= j, A[..., :, j] / jnp.sqrt(A[..., j, j, None]), 0.0)  # column j of L
        cols.append(c)
        if j < n - 1:
            A = A - c[..., :, None] * c[..., None, :]
    return jnp.stack(cols, axis=-1)  # one concatenation (module docstring)


def _substitute(T, B, order):
    """Column-oriented substitution with the triangular T (its other triangle exactly 0, as
    :func:`cholesky` gives): for j in ``order``, x_j = b_j / T_jj, then b -= T[:, j] x_j.  The
    update touches only the rows still to solve, as T's zeros leave the others (already solved,
    not read again) as they are: no mask needed."""
    vec = B.ndim == T.ndim - 1
    B = B[..., None] if vec else B
    X = [None] * T.shape[-1]
    for j in order:
        X[j] = B[..., j, :] / T[..., j, j, None]
        B = B - T[..., :, j, None] * X[j][..., None, :]
    X = jnp.stack(X, axis=-2)  # one concatenation (module docstring)
    return X[..., 0] if vec else X


def solve_lower(L, B):
    """X with L X = B, L lower triangular (..., n, n), its upper triangle 0; B (..., n) or (..., n, m)."""
    return _substitute(L, B, range(L.shape[-1]))


def solve_upper(U, B):
    """X with U X = B, U upper triangular (..., n, n), its lower triangle 0; B (..., n) or (..., n, m)."""
    return _substitute(U, B, reversed(range(U.shape[-1])))


def cho_solve(L, B):
    """X with (L L^T) X = B: two triangular solves with the Cholesky factor L."""
    return solve_upper(jnp.swapaxes(L, -1, -2), solve_lower(L, B))


def solve_spd(A, B):
    """X with A X = B for a symmetric positive definite A (..., n, n), through its Cholesky factor."""
    return cho_solve(cholesky(A), B)
