"""Small linear algebra shared by the geometry solvers and the hand-eye calibration.

Tiny systems (3x3, 6x6, 2x2) solved element-wise instead of through LAPACK: batched over
thousands of problems, these forms run several times faster on CPU than ``jnp.linalg``'s
batched calls, and they never launch two LAPACK kernels at once (see ``after``). All
functions work on one problem (no batch dims unless said) and are meant for jitted code
under ``jax.vmap`` / ``jnp.vectorize``; none checks its input.

- ``safe_div``: a / b with 0 where b == 0.
- ``solve3`` / ``solve3_cond`` / ``solve3_or_zero``: a 3x3 system by the adjugate
  (Cramer's rule); a singular system gives non-finite output, non-finite output and a
  condition estimate, or 0.
- ``spd_solve``: a small symmetric positive (semi-)definite system by an unrolled
  Cholesky factorisation.
- ``gram``: the Gram matrix (normal equations) of stacked row blocks.
- ``eigh2``: the eigen-decomposition of a symmetric 2x2 matrix in closed form.
- ``after``: orders independent LAPACK calls one after the other.
- ``as_common_dtype``: arrays cast to their common floating dtype.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = [
    "adjugate3",
    "after",
    "as_common_dtype",
    "eigh2",
    "gram",
    "safe_div",
    "solve3",
    "solve3_cond",
    "solve3_or_zero",
    "spd_solve",
]


def safe_div(a, b):
    """a / b with 0 where b == 0 (no inf/NaN)."""
    ok = b != 0
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def as_common_dtype(*xs):
    """``xs`` as arrays of their common (promoted) dtype, in order."""
    dtype = jnp.result_type(*xs)
    return tuple(jnp.asarray(x, dtype) for x in xs)


def adjugate3(N):
    """``(adj N, det N)`` of one 3x3 matrix from the cross products of its columns
    (``N^-1 = adj N / det N``)."""
    c0, c1, c2 = N[:, 0], N[:, 1], N[:, 2]
    adj = jnp.stack([jnp.cross(c1, c2), jnp.cross(c2, c0), jnp.cross(c0, c1)])  # rows
    det = jnp.dot(c0, adj[0])
    return adj, det


def solve3(N, b):
    """x = N^-1 b for one 3x3 system by the adjugate (Cramer's rule).

    Batched over problems, this element-wise form runs several times faster on CPU than
    the LAPACK call behind ``jnp.linalg.solve``. A singular N gives a non-finite x, which
    the callers flag as invalid.
    """
    adj, det = adjugate3(N)
    return (adj @ b) / det


def solve3_cond(N, b):
    """``solve3`` and the condition estimate ||N||_F ||adj N||_F / |det N| (>= cond_2 N)."""
    adj, det = adjugate3(N)
    cond = jnp.sqrt(jnp.sum(N * N) * jnp.sum(adj * adj)) / jnp.abs(det)
    return (adj @ b) / det, cond


def solve3_or_zero(N, b):
    """``solve3``, but 0 where ``N`` is singular (no inf/NaN)."""
    adj, det = adjugate3(N)
    return safe_div(adj @ b, det)


def spd_solve(A, b):
    """Solve A x = b for a small symmetric positive (semi-)definite A (n, n), b (n,) or
    (n, k), by an unrolled Cholesky factorisation. Elementwise jnp ops only, so under
    ``vmap`` it is ~20x faster on CPU than a batched LAPACK call; a non-positive pivot is
    clamped to a tiny value (finite result, rejected downstream) instead of NaN."""
    n = A.shape[-1]
    tiny = jnp.finfo(A.dtype).tiny
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = jnp.sqrt(jnp.maximum(A[j, j] - sum(L[j][k] * L[j][k] for k in range(j)), tiny))
        L[j][j] = d
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / d
    y = []
    for i in range(n):
        y.append((b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return jnp.stack(x)


def gram(X, y=None):
    """sum_p X_p^T X_p (and sum_p X_p^T y_p) for stacked blocks X (P, r, n), y (P, r).

    Written as one contraction over the P*r stacked rows: XLA on CPU runs the equivalent
    two-index contraction (``einsum("pba,pbc->ac")``) batched over problems ~8x slower
    (measured, jax 0.10).
    """
    Xr = X.reshape(-1, X.shape[-1])
    G = Xr.T @ Xr
    return G if y is None else (G, Xr.T @ y.reshape(-1))


def eigh2(Q):
    """Eigen-decomposition of a symmetric 2x2 matrix in closed form (ascending), no LAPACK.

    The top eigenvector is whichever of (b, mu1 - a) and (mu1 - c, b) is longer, the other
    its perpendicular; a multiple of the identity gives the standard basis.
    """
    a, b, c = Q[0, 0], Q[0, 1], Q[1, 1]
    m, r = 0.5 * (a + c), jnp.sqrt((0.5 * (a - c)) ** 2 + b * b)
    mu1 = m + r
    v1, v2 = jnp.stack([b, mu1 - a]), jnp.stack([mu1 - c, b])
    n1, n2 = jnp.sum(v1 * v1), jnp.sum(v2 * v2)
    v, n = jnp.where(n1 >= n2, v1, v2), jnp.maximum(n1, n2)
    e1 = jnp.where(n > 0, v / jnp.sqrt(jnp.where(n > 0, n, 1.0)), jnp.array([1.0, 0.0], Q.dtype))
    e0 = jnp.stack([-e1[1], e1[0]])
    return jnp.stack([m - r, mu1]), jnp.stack([e0, e1], axis=-1)


def after(x, *deps):
    """``x``, but only once ``deps`` are computed (``lax.optimization_barrier``).

    Orders independent LAPACK calls (SVD, eigh, LU) one after the other. jaxlib's CPU
    LAPACK kernels split a batch over the intra-op thread pool; two of them running at
    once on a 2-core machine can each wait for the other's threads and deadlock (seen
    with ``method="shah"`` at 1000 problems). Costs nothing measurable.
    """
    return jax.lax.optimization_barrier((x, deps))[0]
