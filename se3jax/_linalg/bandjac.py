"""Banded Jacobians by colouring, and a general block-tridiagonal solve.

For a function ``F: (N, d) → (N, d)`` whose row i depends only on rows
``i−1, i, i+1`` of its argument, the whole block-tridiagonal Jacobian comes
from ``3d`` Jacobian-vector products: perturb every third node at once (nodes
of one colour never share a row), and read each block off the product of its
colour. This is how the local-chart spline's Newton iteration gets its
Jacobian without forming an ``Nd x Nd`` matrix.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from se3jax._linalg.dense import pivoted_solve

__all__ = ["block_thomas_solve", "tridiagonal_jacobian"]

_Nodes = Float[Array, "n d"]
_Blocks = Float[Array, "n d d"]
_SubBlocks = Float[Array, "n-1 d d"]


def tridiagonal_jacobian(
    fn, x: _Nodes
) -> tuple[_Nodes, _SubBlocks, _Blocks, _SubBlocks]:
    """Value and block-tridiagonal Jacobian of a nearest-neighbour map.

    Args:
        fn: ``(N, d) → (N, d)``, row i depending on rows i−1..i+1 only.
        x: ``(N, d)`` point.

    Returns:
        ``(fn(x), lower, diag, upper)`` with ``lower[i] = ∂F_{i+1}/∂x_i``,
        ``diag[i] = ∂F_i/∂x_i``, ``upper[i] = ∂F_i/∂x_{i+1}``.
    """
    n, d = x.shape
    colour = jnp.arange(n) % 3
    eye = jnp.eye(d, dtype=x.dtype)
    # tangents[c, e] perturbs component e of every node of colour c.
    tangents = (
        colour[None, None, :, None] == jnp.arange(3)[:, None, None, None]
    ) * eye[None, :, None, :]
    tangents = tangents.astype(x.dtype)  # (3, d, n, d)
    y, jvp = jax.linearize(fn, x)
    prods = jax.vmap(jax.vmap(jvp))(tangents)  # (3, d, n, d): [c, e, row, out]

    def block(rows, cols):
        # ∂F_rows/∂x_cols as (len, d_out, d_in).
        return jnp.swapaxes(prods[colour[cols], :, rows, :], -1, -2)

    i = jnp.arange(n)
    diag = block(i, i)
    lower = block(i[1:], i[:-1])
    upper = block(i[:-1], i[1:])
    return y, lower, diag, upper


def block_thomas_solve(
    lower: _SubBlocks, diag: _Blocks, upper: _SubBlocks, rhs: _Nodes
) -> _Nodes:
    """Solve a general (non-symmetric) block-tridiagonal system in O(N).

    Block LU without pivoting between blocks (partial pivoting inside each
    ``d x d`` pivot); adequate for the diagonally dominant-like systems of
    spline conditions. Two ``lax.scan`` sweeps.

    Args:
        lower: ``(N−1, d, d)``, block (i+1, i).
        diag: ``(N, d, d)``.
        upper: ``(N−1, d, d)``, block (i, i+1).
        rhs: ``(N, d)``.

    Returns:
        ``(N, d)`` solution.
    """
    n, d = rhs.shape
    if (
        diag.shape != (n, d, d)
        or lower.shape != (n - 1, d, d)
        or upper.shape != lower.shape
    ):
        raise ValueError(
            f"block_thomas_solve: expected diag {(n, d, d)}, lower/upper {(n - 1, d, d)}; "
            f"got {diag.shape}, {lower.shape}, {upper.shape}"
        )
    zero_blk = jnp.zeros((1, d, d), rhs.dtype)
    low = jnp.concatenate([zero_blk, lower])  # low[i] couples row i to i−1
    up = jnp.concatenate([upper, zero_blk])

    def fwd(carry, inp):
        u_prev, r_prev = carry
        lo, di, uu, r = inp
        piv = di - lo @ u_prev
        sol = pivoted_solve(
            piv, jnp.concatenate([uu, (r - lo @ r_prev)[:, None]], axis=1)
        )
        u, rr = sol[:, :d], sol[:, d]
        return (u, rr), (u, rr)

    init = (jnp.zeros((d, d), rhs.dtype), jnp.zeros((d,), rhs.dtype))
    _, (U, R) = jax.lax.scan(fwd, init, (low, diag, up, rhs))

    def bwd(x_next, inp):
        u, r = inp
        x = r - u @ x_next
        return x, x

    _, X = jax.lax.scan(bwd, jnp.zeros((d,), rhs.dtype), (U, R), reverse=True)
    return X
