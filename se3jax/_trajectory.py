"""Trajectory: the common result type, a piecewise ``G_k exp(ξ_k(t − τ_k))``.

Every method in se3jax returns its curve in one representation: knots
``τ_0 < … < τ_K``, and on each piece ``[τ_k, τ_{k+1}]`` a base pose ``G_k`` and
a cubic ``ξ_k(s) = c₀ + c₁ s + c₂ s² + c₃ s³`` in ℝ⁶ (exp-map coordinates), so
that ``γ(t) = G_k exp(ξ_k(t − τ_k))``. The exp-map spline in the global chart
has one base ``A₁`` and ``c₀ = ξ_i``; the local chart, the piecewise geodesic
and the Hermite minimum-acceleration elements have ``G_k`` the pose at τ_k and
``c₀ = 0``.

Derivatives are exact: the body twist is ``V = Φ(ξ) ξ̇`` and its rate
``V̇ = Φ(ξ) ξ̈ + DΦ(ξ)[ξ̇] ξ̇``, the directional derivative taken by forward-mode
autodiff through the closed-form Φ.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from se3jax._compile import entry_jit
from se3jax._metrics import Metric
from se3jax._phi import dexp_apply, twist_and_rate
from se3jax._se3 import exp

__all__ = ["Trajectory"]


class Trajectory(eqx.Module):
    """A C⁰–C² curve on SE(3) as piecewise ``G_k exp(ξ_k(t − τ_k))``.

    Attributes:
        knots: ``(K+1,)`` (K1 = K + 1) increasing piece boundaries (keyframe times or finer).
        bases: ``(K, 4, 4)`` base pose of each piece.
        coeffs: ``(K, 4, 6)`` cubic coefficients ``c₀..c₃`` of each piece.
        info: a dict of solver diagnostics (arrays), e.g. ``iterations``,
            ``converged``; empty for closed-form methods.
        method: the name of the method that produced it (static).
        num_pieces: number of valid pieces (a scalar int array), or None for
            all K. Set for members of a ragged batch (:func:`se3jax.stack`): the
            pieces past it are padding, never evaluated, and ``t1`` is
            ``knots[num_pieces]``.

    Outside ``[t0, t1]`` the end pieces' polynomials are extrapolated.
    """

    knots: Float[Array, " K1"]  # leading space: a shape, not a forward reference
    bases: Float[Array, "K 4 4"]
    coeffs: Float[Array, "K 4 6"]
    info: dict = eqx.field(default_factory=dict)
    method: str = eqx.field(static=True, default="")
    num_pieces: Int[Array, ""] | None = None

    def _last_piece(self):
        if self.num_pieces is None:
            return self.knots.shape[0] - 2
        return self.num_pieces - 1

    def _locate(self, t: ArrayLike):
        t = jnp.asarray(t, dtype=self.knots.dtype)
        k = jnp.clip(
            jnp.searchsorted(self.knots, t, side="right") - 1, 0, self._last_piece()
        )
        return k, t - self.knots[k]

    def _coords(self, t: ArrayLike):
        """ξ, ξ̇, ξ̈ at t, and the piece index."""
        k, s = self._locate(t)
        c = self.coeffs[k]  # (..., 4, 6)
        s_ = s[..., None]
        xi = c[..., 0, :] + s_ * (
            c[..., 1, :] + s_ * (c[..., 2, :] + s_ * c[..., 3, :])
        )
        dxi = c[..., 1, :] + s_ * (2 * c[..., 2, :] + 3 * s_ * c[..., 3, :])
        ddxi = 2 * c[..., 2, :] + 6 * s_ * c[..., 3, :]
        return k, xi, dxi, ddxi

    def _curve(self) -> Trajectory:
        # The curve alone (no diagnostics): what the jitted evaluations take.
        return Trajectory(
            self.knots, self.bases, self.coeffs, {}, self.method, self.num_pieces
        )

    def pose(self, t: ArrayLike) -> Float[Array, "*t 4 4"]:
        """Pose γ(t), shape ``(*t.shape, 4, 4)``."""
        return _pose(self._curve(), jnp.asarray(t, self.knots.dtype))

    def twist(self, t: ArrayLike) -> Float[Array, "*t 6"]:
        """Body twist ``γ(t)⁻¹ γ̇(t)``, ``(ω, v)``, shape ``(*t.shape, 6)``."""
        return _twist(self._curve(), jnp.asarray(t, self.knots.dtype))

    def twist_rate(self, t: ArrayLike) -> Float[Array, "*t 6"]:
        """Time derivative of the body twist, shape ``(*t.shape, 6)``."""
        return self.twist_and_rate(t)[1]

    def twist_and_rate(self, t: ArrayLike):
        """``(twist(t), twist_rate(t))`` sharing one evaluation of Φ."""
        return _twist_and_rate(self._curve(), jnp.asarray(t, self.knots.dtype))

    def energy(self, metric: Metric, points_per_piece: int = 16) -> Float[Array, ""]:
        """``∫ ⟨A, A⟩_W dt`` over ``[knots[0], knots[-1]]``, A the covariant acceleration.

        Gauss–Legendre quadrature on every piece; each piece is analytic, so
        16 points give ~1e-12 relative accuracy for pieces that turn by up to a
        few radians (raise ``points_per_piece`` for longer pieces).

        Args:
            metric: the metric W (``ParkBrockett``, ``Klein``, ``LeftInvariant``).
            points_per_piece: quadrature points per piece (static).

        Returns:
            scalar energy (may be negative for the indefinite Klein form).
        """
        x, w = np.polynomial.legendre.leggauss(points_per_piece)
        dt = self.knots.dtype
        x, w = jnp.asarray(x, dt), jnp.asarray(w, dt)
        a, b = self.knots[:-1, None], self.knots[1:, None]
        h = b - a
        t = a + 0.5 * h * (x + 1)  # (K, q)
        V, Vd = self.twist_and_rate(t)
        A = metric.covariant_accel(V, Vd)
        density = metric.inner(A, A)
        if self.num_pieces is not None:  # padding pieces evaluate piece K-1's cubic
            density = jnp.where(
                jnp.arange(h.shape[0])[:, None] < self.num_pieces, density, 0
            )
        return jnp.sum(0.5 * h * w * density)

    @property
    def t0(self) -> Float[Array, ""]:
        """Start time."""
        return self.knots[0]

    @property
    def t1(self) -> Float[Array, ""]:
        """End time."""
        return self.knots[self._last_piece() + 1]


# One compiled program per evaluation (and shape) when called eagerly, instead
# of a dispatch per operation.
@entry_jit
def _pose(traj: Trajectory, t):
    k, xi, _, _ = traj._coords(t)
    return traj.bases[k] @ exp(xi)


@entry_jit
def _twist(traj: Trajectory, t):
    _, xi, dxi, _ = traj._coords(t)
    return dexp_apply(xi, dxi)


@entry_jit
def _twist_and_rate(traj: Trajectory, t):
    _, xi, dxi, ddxi = traj._coords(t)
    return twist_and_rate(xi, dxi, ddxi)
