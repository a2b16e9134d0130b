"""O(N) solvers for symmetric block-tridiagonal (and block-pentadiagonal) systems.

A symmetric block-tridiagonal matrix ``M`` of ``N x N`` blocks of size ``b`` is
stored as

* ``D``: diagonal blocks, shape ``(N, b, b)``, ``M[k, k] = D[k]``;
* ``L``: sub-diagonal blocks, shape ``(N-1, b, b)``, ``M[k+1, k] = L[k]``
  (the super-diagonal is ``M[k, k+1] = L[k].T``).

The dense ``(N b) x (N b)`` matrix is never formed: every routine is a
``jax.lax.scan`` (or vectorised) over the ``N`` blocks. All functions work for one
system; use ``jax.vmap`` for batches. They are ``jit``-able, differentiable, and
keep the floating dtype of their inputs.

Block-pentadiagonal systems are handled by regrouping pairs of nodes into blocks of
size ``2b`` with :func:`group_pairs`, which yields a block-tridiagonal matrix::

    D2, L2b = group_pairs(D, L1, L2)
    x2, ok = block_tridiag_solve_spd(D2, L2b, group_rhs(rhs))
    x = ungroup(x2, N)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.linalg import solve_triangular
from jaxtyping import Array, Bool, Float, Int

__all__ = [
    "block_tridiag_cholesky",
    "block_tridiag_cholesky_solve",
    "block_tridiag_inertia",
    "block_tridiag_ldl",
    "block_tridiag_ldl_solve",
    "block_tridiag_matvec",
    "block_tridiag_solve",
    "block_tridiag_solve_spd",
    "group_pairs",
    "group_rhs",
    "ungroup",
]


# Shape-annotated aliases (kept out of annotations so linters do not parse the
# jaxtyping dimension strings as forward references).
_Blocks = Float[Array, "n b b"]
_SubBlocks = Float[Array, "n-1 b b"]
_SubSubBlocks = Float[Array, "n2 b b"]
_Rhs = Float[Array, "n b *k"]
_PairBlocks = Float[Array, "m 2*b 2*b"]
_PairSubBlocks = Float[Array, "m-1 2*b 2*b"]
_PairRhs = Float[Array, "m 2*b *k"]
_PairRhsIn = Float[Array, "m b2 *k"]
_Flag = Bool[Array, ""]
_Count = Int[Array, ""]


def _mT(a: Array) -> Array:
    return jnp.swapaxes(a, -1, -2)


def _sym(a: Array) -> Array:
    return 0.5 * (a + _mT(a))


def _as_float(*arrays):
    dtype = jnp.result_type(*arrays)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    return tuple(jnp.asarray(a, dtype=dtype) for a in arrays)


def _check_blocks(D: Array, L: Array, dname: str = "D", lname: str = "L"):
    if D.ndim != 3 or D.shape[1] != D.shape[2] or D.shape[0] < 1:
        raise ValueError(
            f"{dname} must have shape (N, b, b) with N >= 1, got {D.shape}"
        )
    n, b = D.shape[0], D.shape[1]
    if L.shape != (n - 1, b, b):
        raise ValueError(
            f"{lname} must have shape (N-1, b, b) = {(n - 1, b, b)}, got {L.shape}"
        )
    return n, b


def _as_matrix_rhs(rhs: Array, n: int, b: int, name: str = "rhs"):
    """Return rhs as (N, b, k) and a flag telling whether it was a vector."""
    if rhs.ndim not in (2, 3) or rhs.shape[:2] != (n, b):
        raise ValueError(
            f"{name} must have shape (N, b) or (N, b, k) with (N, b) = {(n, b)}, "
            f"got {rhs.shape}"
        )
    return (rhs[..., None], True) if rhs.ndim == 2 else (rhs, False)


def block_tridiag_cholesky(
    D: _Blocks, L: _SubBlocks
) -> tuple[_Blocks, _SubBlocks, _Flag]:
    """Block Cholesky factorisation ``M = F F^T`` of an SPD block-tridiagonal matrix.

    ``F`` is lower block-bidiagonal with diagonal blocks ``C[k]`` (lower-triangular
    Cholesky factors of the Schur pivots ``P_k = D_k - S_{k-1} S_{k-1}^T``) and
    sub-diagonal blocks ``S[k] = L[k] C[k]^{-T}`` at block position ``(k+1, k)``.

    Args:
        D: diagonal blocks, shape ``(N, b, b)``.
        L: sub-diagonal blocks, shape ``(N-1, b, b)``; ``L[k]`` is block ``(k+1, k)``.

    Returns:
        ``(C, S, ok)``: ``C`` of shape ``(N, b, b)``, ``S`` of shape
        ``(N-1, b, b)`` and ``ok``, a boolean scalar that is True iff every pivot
        factorised (the matrix is numerically positive definite). If ``ok`` is
        False the factors contain NaN/garbage and must not be used.
    """
    D, L = _as_float(D, L)
    _check_blocks(D, L)
    C0 = jnp.linalg.cholesky(D[0])

    def step(C_prev, xs):
        D_k, L_prev = xs
        # S C_prev^T = L_prev  <=>  C_prev S^T = L_prev^T
        S_prev = _mT(solve_triangular(C_prev, _mT(L_prev), lower=True))
        C_k = jnp.linalg.cholesky(D_k - S_prev @ _mT(S_prev))
        return C_k, (C_k, S_prev)

    _, (C_rest, S) = jax.lax.scan(step, C0, (D[1:], L))
    C = jnp.concatenate([C0[None], C_rest], axis=0)
    diag = jnp.diagonal(C, axis1=-2, axis2=-1)
    ok = jnp.all(jnp.isfinite(C)) & jnp.all(jnp.isfinite(S)) & jnp.all(diag > 0)
    return C, S, ok


def block_tridiag_cholesky_solve(C: _Blocks, S: _SubBlocks, rhs: _Rhs) -> _Rhs:
    """Solve ``M x = rhs`` given the factors of :func:`block_tridiag_cholesky`.

    Args:
        C: Cholesky factors of the Schur pivots, shape ``(N, b, b)``.
        S: sub-diagonal factor blocks, shape ``(N-1, b, b)``.
        rhs: right-hand side, shape ``(N, b)`` or ``(N, b, k)``.

    Returns:
        ``x`` with the shape of ``rhs``.
    """
    C, S, rhs = _as_float(C, S, rhs)
    n, b = _check_blocks(C, S, "C", "S")
    r, vec = _as_matrix_rhs(rhs, n, b)

    # Forward: C_k y_k = r_k - S_{k-1} y_{k-1}.
    y0 = solve_triangular(C[0], r[0], lower=True)

    def fwd(y_prev, xs):
        C_k, S_prev, r_k = xs
        y_k = solve_triangular(C_k, r_k - S_prev @ y_prev, lower=True)
        return y_k, y_k

    _, y_rest = jax.lax.scan(fwd, y0, (C[1:], S, r[1:]))
    y = jnp.concatenate([y0[None], y_rest], axis=0)
    x = _cholesky_back(C, S, y)
    return x[..., 0] if vec else x


def _cholesky_back(C: _Blocks, S: _SubBlocks, y: Array) -> Array:
    """``Lᵀ x = y`` for the block factor ``L`` (diagonal ``C``, sub-diagonal ``S``)."""
    # C_k^T x_k = y_k - S_k^T x_{k+1}, from the last block up.
    x_last = solve_triangular(C[-1], y[-1], lower=True, trans=1)

    def bwd(x_next, xs):
        C_k, S_k, y_k = xs
        x_k = solve_triangular(C_k, y_k - _mT(S_k) @ x_next, lower=True, trans=1)
        return x_k, x_k

    _, x_rest = jax.lax.scan(bwd, x_last, (C[:-1], S, y[:-1]), reverse=True)
    return jnp.concatenate([x_rest, x_last[None]], axis=0)


def block_tridiag_cholesky_solve_t(C: _Blocks, S: _SubBlocks, rhs: _Rhs) -> _Rhs:
    """Solve ``Lᵀ x = rhs`` for the factor ``M = L Lᵀ`` of :func:`block_tridiag_cholesky`.

    The change of variables ``x = L⁻ᵀ z`` whitens ``M``: a quadratic form
    ``xᵀ M x`` becomes ``|z|²`` (a preconditioner for first-order methods).

    Args:
        C, S: the factors, ``(N, b, b)`` and ``(N-1, b, b)``.
        rhs: ``(N, b)`` or ``(N, b, k)``.

    Returns:
        ``x`` with the shape of ``rhs``.
    """
    C, S, rhs = _as_float(C, S, rhs)
    n, b = _check_blocks(C, S, "C", "S")
    r, vec = _as_matrix_rhs(rhs, n, b)
    x = _cholesky_back(C, S, r)
    return x[..., 0] if vec else x


def block_tridiag_solve_spd(D: _Blocks, L: _SubBlocks, rhs: _Rhs) -> tuple[_Rhs, _Flag]:
    """Solve an SPD block-tridiagonal system by block Cholesky.

    Args:
        D: diagonal blocks, shape ``(N, b, b)``.
        L: sub-diagonal blocks, shape ``(N-1, b, b)``.
        rhs: right-hand side, shape ``(N, b)`` or ``(N, b, k)``.

    Returns:
        ``(x, ok)``: solution with the shape of ``rhs`` and the positive-definiteness
        flag of :func:`block_tridiag_cholesky` (``x`` is garbage if ``ok`` is False).
    """
    C, S, ok = block_tridiag_cholesky(D, L)
    return block_tridiag_cholesky_solve(C, S, rhs), ok


def block_tridiag_ldl(D: _Blocks, L: _SubBlocks) -> tuple[_Blocks, _SubBlocks]:
    """Block LDL^T factorisation (no inter-block pivoting) of a symmetric matrix.

    ``M = U diag(P) U^T`` with ``U`` unit lower block-bidiagonal with blocks
    ``S[k] = L[k] P_k^{-1}`` at ``(k+1, k)`` and symmetric Schur pivots
    ``P_0 = D_0``, ``P_k = D_k - L_{k-1} P_{k-1}^{-1} L_{k-1}^T``. The pivot solves use
    LU with partial pivoting inside each block, so indefinite matrices are fine as
    long as no pivot ``P_k`` (k < N-1) is singular.

    Args:
        D: diagonal blocks, shape ``(N, b, b)``.
        L: sub-diagonal blocks, shape ``(N-1, b, b)``.

    Returns:
        ``(P, S)``: pivots of shape ``(N, b, b)`` and factor blocks ``(N-1, b, b)``.
    """
    D, L = _as_float(D, L)
    _check_blocks(D, L)
    P0 = _sym(D[0])

    def step(P_prev, xs):
        D_k, L_prev = xs
        S_prev = _mT(jnp.linalg.solve(P_prev, _mT(L_prev)))  # L P^{-1}, P symmetric
        P_k = _sym(D_k - S_prev @ _mT(L_prev))
        return P_k, (P_k, S_prev)

    _, (P_rest, S) = jax.lax.scan(step, P0, (D[1:], L))
    return jnp.concatenate([P0[None], P_rest], axis=0), S


def block_tridiag_ldl_solve(P: _Blocks, S: _SubBlocks, rhs: _Rhs) -> _Rhs:
    """Solve ``M x = rhs`` given the factors of :func:`block_tridiag_ldl`.

    Args:
        P: Schur pivots, shape ``(N, b, b)``.
        S: unit-lower factor blocks, shape ``(N-1, b, b)``.
        rhs: right-hand side, shape ``(N, b)`` or ``(N, b, k)``.

    Returns:
        ``x`` with the shape of ``rhs``.
    """
    P, S, rhs = _as_float(P, S, rhs)
    n, b = _check_blocks(P, S, "P", "S")
    r, vec = _as_matrix_rhs(rhs, n, b)

    # Forward: z_k = r_k - S_{k-1} z_{k-1}; w_k = P_k^{-1} z_k.
    def fwd(z_prev, xs):
        S_prev, r_k = xs
        z_k = r_k - S_prev @ z_prev
        return z_k, z_k

    _, z_rest = jax.lax.scan(fwd, r[0], (S, r[1:]))
    z = jnp.concatenate([r[0][None], z_rest], axis=0)
    w = jnp.linalg.solve(P, z)

    # Backward: x_k = w_k - S_k^T x_{k+1}.
    def bwd(x_next, xs):
        S_k, w_k = xs
        x_k = w_k - _mT(S_k) @ x_next
        return x_k, x_k

    _, x_rest = jax.lax.scan(bwd, w[-1], (S, w[:-1]), reverse=True)
    x = jnp.concatenate([x_rest, w[-1][None]], axis=0)
    return x[..., 0] if vec else x


def block_tridiag_solve(D: _Blocks, L: _SubBlocks, rhs: _Rhs) -> _Rhs:
    """Solve a symmetric (possibly indefinite) block-tridiagonal system by block LDL^T.

    Args:
        D: diagonal blocks, shape ``(N, b, b)``.
        L: sub-diagonal blocks, shape ``(N-1, b, b)``.
        rhs: right-hand side, shape ``(N, b)`` or ``(N, b, k)``.

    Returns:
        ``x`` with the shape of ``rhs``. Non-finite if a pivot is singular.
    """
    P, S = block_tridiag_ldl(D, L)
    return block_tridiag_ldl_solve(P, S, rhs)


def block_tridiag_inertia(
    D: _Blocks, L: _SubBlocks, rtol: float | None = None
) -> tuple[_Count, _Count, _Count]:
    """Sylvester inertia of a symmetric block-tridiagonal matrix.

    By Haynsworth inertia additivity the inertia of ``M`` is the sum of the inertias
    of the Schur pivots ``P_k`` of :func:`block_tridiag_ldl`. An eigenvalue counts as
    zero if ``|eig| <= rtol * max |eig|`` over all pivots, ``rtol`` defaulting to
    ``100 * eps`` of the dtype. If the LDL^T breaks down (singular pivot before the
    last one) the pivots are non-finite and the counts sum to less than ``N b``.

    Args:
        D: diagonal blocks, shape ``(N, b, b)``.
        L: sub-diagonal blocks, shape ``(N-1, b, b)``.
        rtol: relative zero threshold (optional).

    Returns:
        ``(n_pos, n_neg, n_zero)``, int32 scalars.
    """
    P, _ = block_tridiag_ldl(D, L)
    eig = jnp.linalg.eigvalsh(_sym(P))
    if rtol is None:
        rtol = 100 * jnp.finfo(eig.dtype).eps
    tol = jnp.asarray(rtol, eig.dtype) * jnp.max(jnp.abs(eig))
    n_pos = jnp.sum(eig > tol, dtype=jnp.int32)
    n_neg = jnp.sum(eig < -tol, dtype=jnp.int32)
    n_zero = jnp.sum(jnp.abs(eig) <= tol, dtype=jnp.int32)
    return n_pos, n_neg, n_zero


def block_tridiag_matvec(D: _Blocks, L: _SubBlocks, x: _Rhs) -> _Rhs:
    """Product ``y = M x`` with the symmetric block-tridiagonal matrix ``M``.

    Args:
        D: diagonal blocks, shape ``(N, b, b)``.
        L: sub-diagonal blocks, shape ``(N-1, b, b)``.
        x: shape ``(N, b)`` or ``(N, b, k)``.

    Returns:
        ``y`` with the shape of ``x``.
    """
    D, L, x = _as_float(D, L, x)
    n, b = _check_blocks(D, L)
    xm, vec = _as_matrix_rhs(x, n, b, "x")
    y = D @ xm
    y = y.at[1:].add(L @ xm[:-1])
    y = y.at[:-1].add(_mT(L) @ xm[1:])
    return y[..., 0] if vec else y


def group_pairs(
    D: _Blocks, L1: _SubBlocks, L2: _SubSubBlocks
) -> tuple[_PairBlocks, _PairSubBlocks]:
    """Regroup a symmetric block-pentadiagonal matrix into a block-tridiagonal one.

    Nodes ``(2j, 2j+1)`` become one block of size ``2b``; ``N`` is padded to even
    with an identity diagonal block and zero couplings (which adds ``b`` positive
    eigenvalues to the inertia for odd ``N``). Usage::

        D2, L2b = group_pairs(D, L1, L2)
        x2, ok = block_tridiag_solve_spd(D2, L2b, group_rhs(rhs))  # or _solve
        x = ungroup(x2, N)

    Args:
        D: diagonal blocks, shape ``(N, b, b)``.
        L1: first sub-diagonal, shape ``(N-1, b, b)``, ``L1[k]`` at ``(k+1, k)``.
        L2: second sub-diagonal, shape ``(max(N-2, 0), b, b)``, at ``(k+2, k)``.

    Returns:
        ``(D2, L2b)`` of shapes ``(m, 2b, 2b)`` and ``(m-1, 2b, 2b)``,
        ``m = ceil(N / 2)``.
    """
    D, L1, L2 = _as_float(D, L1, L2)
    n, b = _check_blocks(D, L1, "D", "L1")
    if L2.shape != (max(n - 2, 0), b, b):
        raise ValueError(
            f"L2 must have shape (max(N-2, 0), b, b) = {(max(n - 2, 0), b, b)}, "
            f"got {L2.shape}"
        )
    pad = n % 2
    m = (n + pad) // 2
    zero = jnp.zeros((pad, b, b), D.dtype)
    Dp = jnp.concatenate([D, jnp.broadcast_to(jnp.eye(b, dtype=D.dtype), (pad, b, b))])
    L1p = jnp.concatenate([L1, zero])  # length 2m - 1
    L2p = jnp.concatenate([L2, zero])[: max(2 * m - 2, 0)]  # length 2m - 2

    def block(a, b_, c, d):
        return jnp.concatenate(
            [jnp.concatenate([a, b_], -1), jnp.concatenate([c, d], -1)], -2
        )

    E = L1p[0::2]
    D2 = block(Dp[0::2], _mT(E), E, Dp[1::2])
    A, B = L2p[0::2], L2p[1::2]
    L2b = block(A, L1p[1::2], jnp.zeros_like(A), B)
    return D2, L2b


def group_rhs(rhs: _Rhs) -> _PairRhs:
    """Pad ``rhs`` of shape ``(N, b[, k])`` with zeros and group pairs: ``(m, 2b[, k])``.

    Args:
        rhs: shape ``(N, b)`` or ``(N, b, k)``.

    Returns:
        Shape ``(ceil(N/2), 2b)`` or ``(ceil(N/2), 2b, k)``.
    """
    rhs = jnp.asarray(rhs)
    if rhs.ndim not in (2, 3):
        raise ValueError(f"rhs must have shape (N, b) or (N, b, k), got {rhs.shape}")
    n = rhs.shape[0]
    padded = jnp.concatenate([rhs, jnp.zeros((n % 2, *rhs.shape[1:]), rhs.dtype)])
    return padded.reshape((padded.shape[0] // 2, 2 * rhs.shape[1], *rhs.shape[2:]))


def ungroup(x2: _PairRhsIn, N: int) -> _Rhs:
    """Map a grouped solution of shape ``(ceil(N/2), 2b[, k])`` back to ``(N, b[, k])``.

    Args:
        x2: grouped vector(s), shape ``(ceil(N/2), 2b)`` or ``(ceil(N/2), 2b, k)``.
        N: number of original nodes (static int).

    Returns:
        Shape ``(N, b)`` or ``(N, b, k)`` (the padding node is dropped).
    """
    x2 = jnp.asarray(x2)
    m = (N + 1) // 2
    if x2.ndim not in (2, 3) or x2.shape[0] != m or x2.shape[1] % 2:
        raise ValueError(
            f"x2 must have shape (ceil(N/2), 2b[, k]) with ceil(N/2) = {m}, "
            f"got {x2.shape}"
        )
    b = x2.shape[1] // 2
    return x2.reshape((2 * m, b, *x2.shape[2:]))[:N]
