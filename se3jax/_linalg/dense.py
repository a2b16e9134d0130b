"""Small solves written in JAX operations, without LAPACK.

On CPU every LAPACK call lowers to a custom call whose first use in a process
loads SciPy's LAPACK (``jaxlib`` takes its routines from ``scipy.linalg``)
before anything is compiled. The exp-map spline needs only a tridiagonal
solve and ``d x d`` pivot solves, so it uses these and stays free of LAPACK.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["pivoted_solve", "tridiagonal_solve"]


def tridiagonal_solve(
    lower: Float[Array, " n"],
    diag: Float[Array, " n"],
    upper: Float[Array, " n"],
    rhs: Float[Array, "n k"],
) -> Float[Array, "n k"]:
    """Solve a tridiagonal system by the Thomas algorithm (no pivoting).

    Row i reads ``lower[i] x[i−1] + diag[i] x[i] + upper[i] x[i+1] = rhs[i]``
    (``lower[0]`` and ``upper[n−1]`` are ignored), as
    ``jax.lax.linalg.tridiagonal_solve``. Without pivoting it is stable for
    diagonally dominant systems, such as the spline conditions it is used for.
    Two ``lax.scan`` sweeps, O(n); differentiable.

    Args:
        lower, diag, upper: ``(n,)`` the three diagonals.
        rhs: ``(n, k)`` right-hand sides.

    Returns:
        ``(n, k)`` solution.

    Raises:
        ValueError: the diagonals and ``rhs`` disagree in length.
    """
    dt = jnp.result_type(lower, diag, upper, rhs)
    lower, diag, upper, rhs = (jnp.asarray(x, dt) for x in (lower, diag, upper, rhs))
    n = rhs.shape[0] if rhs.ndim else -1
    if not (lower.shape == diag.shape == upper.shape == (n,)) or rhs.ndim != 2:
        raise ValueError(
            "tridiagonal_solve: expected diagonals (n,) and rhs (n, k); got "
            f"{lower.shape}, {diag.shape}, {upper.shape} and rhs {rhs.shape}"
        )
    lower, upper = lower.at[0].set(0), upper.at[-1].set(0)

    def fwd(carry, row):
        c_prev, r_prev = carry
        lo, di, up, r = row
        denom = di - lo * c_prev
        c = up / denom
        rr = (r - lo * r_prev) / denom
        return (c, rr), (c, rr)

    zero = jnp.zeros((), rhs.dtype)
    init = (zero, jnp.zeros(rhs.shape[1:], rhs.dtype))
    _, (c, r) = jax.lax.scan(fwd, init, (lower, diag, upper, rhs))

    def bwd(x_next, row):
        ci, ri = row
        x = ri - ci * x_next
        return x, x

    _, x = jax.lax.scan(bwd, init[1], (c, r), reverse=True)
    return x


def pivoted_solve(
    A: Float[Array, "d d"], B: Float[Array, "d k"]
) -> Float[Array, "d k"]:
    """``A⁻¹B`` by Gauss–Jordan elimination with partial pivoting, for a small static d.

    A loop over the d columns (row exchanges as selects). For the ``d x d``
    pivots of a block-tridiagonal solve (d = 6): cheaper to compile than a
    LAPACK call, and no LAPACK to load.

    Args:
        A: ``(d, d)`` non-singular matrix.
        B: ``(d, k)`` right-hand sides.

    Returns:
        ``(d, k)``; non-finite where A is exactly singular, finite but
        meaningless where it is singular to working precision.

    Raises:
        ValueError: A is not square or B's rows differ from A's.
    """
    d = A.shape[0]
    if A.shape != (d, d) or B.ndim != 2 or B.shape[0] != d:
        raise ValueError(
            f"pivoted_solve: expected A (d, d) and B (d, k); got {A.shape}, {B.shape}"
        )
    rows = jnp.arange(d)

    def column(j, M):
        # The largest remaining entry of column j becomes the pivot row j.
        col = jax.lax.dynamic_index_in_dim(M, j, axis=1, keepdims=False)
        p = jnp.argmax(jnp.where(rows >= j, jnp.abs(col), -1))
        Mj = jax.lax.dynamic_index_in_dim(M, j, keepdims=False)
        Mp = jax.lax.dynamic_index_in_dim(M, p, keepdims=False)
        M = jnp.where((rows == j)[:, None], Mp, jnp.where((rows == p)[:, None], Mj, M))
        col = jnp.where(rows == j, col[p], jnp.where(rows == p, col[j], col))
        # Gauss–Jordan: clear column j above the pivot too (no back substitution).
        factor = jnp.where(rows != j, col / col[j], 0)
        return M - factor[:, None] * Mp

    # One loop body for every column: a small program for any d.
    M = jax.lax.fori_loop(0, d, column, jnp.concatenate([A, B], axis=1))
    return M[:, d:] / jnp.diagonal(M)[:, None]
