"""A symmetric block-banded operator that owns its structure.

:class:`BandedOperator` holds the diagonal blocks and one or two sub-diagonals
of a symmetric matrix over ``N`` nodes of ``b`` variables (block-tridiagonal
or block-pentadiagonal) and offers what the solvers need of it: the product,
a Cholesky factorisation, an LDLᵀ solve for indefinite matrices, the
Sylvester inertia and a relative diagonal damping. A pentadiagonal matrix is
regrouped into a tridiagonal one over pairs of nodes (``banded.group_pairs``)
in one place, :meth:`BandedOperator._tridiagonal`, so callers never see the
regrouping. The dense ``(N b) x (N b)`` matrix is never formed.

It is a pytree (an ``equinox.Module``): it crosses ``jit``, ``vmap``,
``lax.while_loop`` carries and ``jnp.where`` selections like an array.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from se3jax._linalg import banded as bd

__all__ = ["BandedOperator", "Factorisation"]


class Factorisation(eqx.Module):
    """A factorised :class:`BandedOperator`: ``solve`` for any right-hand side.

    ``ok`` is False where the factorisation broke down (a Cholesky of a matrix
    that is not numerically positive definite); ``solve`` then returns garbage.
    For a Cholesky factorisation ``M = L Lᵀ``, ``solve_t`` maps ``z`` to
    ``L⁻ᵀ z`` (None otherwise).
    """

    solve: Callable[[Array], Array] = eqx.field(static=True)
    ok: Bool[Array, ""]
    solve_t: Callable[[Array], Array] | None = eqx.field(static=True, default=None)


class BandedOperator(eqx.Module):
    """Symmetric block-banded matrix: ``M[k, k] = diagonal[k]``, ``M[k+j, k] = lower[j-1][k]``.

    Attributes:
        diagonal: ``(N, b, b)`` diagonal blocks.
        lower: ``((N-1, b, b),)`` for a block-tridiagonal matrix, or
            ``((N-1, b, b), (N-2, b, b))`` for a block-pentadiagonal one.
    """

    diagonal: Float[Array, "N b b"]
    lower: tuple[Array, ...]

    def __check_init__(self):
        n, b = self.diagonal.shape[0], self.diagonal.shape[-1]
        if not 1 <= len(self.lower) <= 2:
            raise ValueError(
                f"BandedOperator: lower must hold 1 or 2 sub-diagonals, got {len(self.lower)}"
            )
        for j, Lj in enumerate(self.lower, 1):
            if Lj.shape[-3:] != (max(n - j, 0), b, b):
                raise ValueError(
                    f"BandedOperator: lower[{j - 1}] must have shape "
                    f"{(max(n - j, 0), b, b)}, got {Lj.shape}"
                )

    @classmethod
    def from_elements(
        cls, H: Float[Array, "E wb wb"], width: int, mask: Bool[Array, "N b"]
    ) -> BandedOperator:
        """Assemble element matrices coupling ``width`` consecutive nodes, masked.

        Element ``e`` couples nodes ``e … e + width − 1``; its matrix is
        ``(width·b, width·b)`` in node-major order. Variables where ``mask`` is
        False (fixed) get identity rows and columns, so a solve leaves them at
        zero for a zero right-hand side.
        """
        N, b = mask.shape
        E = H.shape[0]
        H = H.reshape(E, width, b, width, b)
        e = jnp.arange(E)
        D = jnp.zeros((N, b, b), H.dtype)
        lower = [jnp.zeros((N - j, b, b), H.dtype) for j in range(1, width)]
        for i in range(width):
            D = D.at[e + i].add(H[:, i, :, i, :])
            for j in range(1, width - i):
                lower[j - 1] = lower[j - 1].at[e + i].add(H[:, i + j, :, i, :])
        m = mask.astype(H.dtype)
        D = D * m[:, :, None] * m[:, None, :] + jax.vmap(jnp.diag)(1 - m)
        lower = tuple(
            Lj * m[j:, :, None] * m[: N - j, None, :] for j, Lj in enumerate(lower, 1)
        )
        return cls(D, lower)

    @property
    def num_nodes(self) -> int:
        return self.diagonal.shape[0]

    def _tridiagonal(self):
        """``(D, L, pack, unpack, pad)``: the tridiagonal form and its vector maps.

        ``pad`` is the number of identity rows the regrouping added (one node's
        worth for a pentadiagonal matrix over an odd number of nodes).
        """
        D, lower = self.diagonal, self.lower
        if len(lower) == 1:
            same = lambda x: x  # noqa: E731
            return D, lower[0], same, same, 0
        n, b = D.shape[0], D.shape[-1]
        D2, L2 = bd.group_pairs(D, lower[0], lower[1])
        unpack = lambda x: bd.ungroup(x, n)  # noqa: E731
        return D2, L2, bd.group_rhs, unpack, (n % 2) * b

    def mv(self, x: Float[Array, "N b"]) -> Float[Array, "N b"]:
        """``M x``."""
        D, L, pack, unpack, _ = self._tridiagonal()
        return unpack(bd.block_tridiag_matvec(D, L, pack(x)))

    def damped(self, mu) -> BandedOperator:
        """``M + mu · diag(max(|M_ii|, tiny/eps))``: each variable damped by its own curvature.

        Relative damping leaves a step invariant to the units of the variables;
        the floor keeps an exactly zero diagonal damped by a normal number.
        """
        fi = jnp.finfo(self.diagonal.dtype)
        d = jnp.maximum(
            jnp.abs(jax.vmap(jnp.diagonal)(self.diagonal)), fi.tiny / fi.eps
        )
        return BandedOperator(self.diagonal + mu * jax.vmap(jnp.diag)(d), self.lower)

    def cholesky(self) -> Factorisation:
        """Banded Cholesky (SPD); ``ok`` False if a pivot is not positive definite."""
        D, L, pack, unpack, _ = self._tridiagonal()
        C, S, ok = bd.block_tridiag_cholesky(D, L)
        return Factorisation(
            lambda r: unpack(bd.block_tridiag_cholesky_solve(C, S, pack(r))),
            ok,
            lambda z: unpack(bd.block_tridiag_cholesky_solve_t(C, S, pack(z))),
        )

    def solve(self, rhs: Float[Array, "N b"]) -> tuple[Array, Bool[Array, ""]]:
        """``M⁻¹ rhs`` by block LDLᵀ (indefinite allowed); ``ok``: the result is finite."""
        D, L, pack, unpack, _ = self._tridiagonal()
        x = unpack(bd.block_tridiag_solve(D, L, pack(rhs)))
        return x, jnp.all(jnp.isfinite(x))

    def inertia(self) -> tuple[Int[Array, ""], Int[Array, ""], Int[Array, ""]]:
        """Sylvester inertia ``(n_pos, n_neg, n_zero)`` of the ``N b`` rows.

        Rows the pentadiagonal regrouping added are not counted; masked
        (identity) rows are, as positive.
        """
        D, L, _, _, pad = self._tridiagonal()
        n_pos, n_neg, n_zero = bd.block_tridiag_inertia(D, L)
        return n_pos - pad, n_neg, n_zero
