"""Trajectory: the common result type, a piecewise ``G_k exp(ξ_k(t − τ_k))``.

Every method in se3jax returns its curve in one representation: knots
``τ_0 < … < τ_K``, and on each piece ``[τ_k, τ_{k+1}]`` a base pose ``G_k`` and
a polynomial ``ξ_k(s) = c₀ + c₁ s + … + c_{D−1} s^{D−1}`` in ℝ⁶ (exp-map
coordinates: cubic for the splines and the cubic elements, degree 5 and 7
for the quintic and the minimum-jerk elements), so
that ``γ(t) = G_k exp(ξ_k(t − τ_k))``. The exp-map spline in the global chart
has one base ``A₁`` and ``c₀ = ξ_i``; the local chart, the piecewise geodesic
and the Hermite minimum-acceleration elements have ``G_k`` the pose at τ_k and
``c₀ = 0``.

A trajectory from a decoupled solve (a product metric, :mod:`se3jax._methods.split`)
carries its world position separately: ``positions`` holds a polynomial in
ℝ³ per piece (cubic, or quintic for minimum jerk), the bases have zero translation and ξ zero translational part, and
the pose is ``(G_k exp(ξ_k) rotation, p_k(t − τ_k))``.

Derivatives are exact: the body twist is ``V = Φ(ξ) ξ̇`` and its rate
``V̇ = Φ(ξ) ξ̈ + DΦ(ξ)[ξ̇] ξ̇`` (and V̈ the same once more), the directional
derivatives taken by forward-mode autodiff through the closed-form Φ.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from se3jax._model.metrics import Metric
from se3jax._solver.results import RESULTS, Statistics, result_item
from se3jax._util.checks import is_concrete
from se3jax._util.compile import entry_jit
from se3jax.lie.phi import cross, dexp_apply, twist_and_rate, twist_rate_jerk
from se3jax.lie.se3 import exp

__all__ = ["Trajectory"]


class Trajectory(eqx.Module):
    """A C⁰–C² curve on SE(3) as piecewise ``G_k exp(ξ_k(t − τ_k))``.

    Attributes:
        knots: ``(K+1,)`` (K1 = K + 1) increasing piece boundaries (keyframe times or finer).
        bases: ``(K, 4, 4)`` base pose of each piece.
        coeffs: ``(K, D, 6)`` polynomial coefficients ``c₀..c_{D−1}`` of each
            piece (D = 4: cubic; 6: the quintic scheme's; 8: min_jerk's).
        info: a dict of diagnostics (arrays): ``result`` (the code of
            :attr:`result`) for every method, and the solver's statistics
            (``iterations``, ``converged``, ...) for iterative ones;
            :attr:`stats` is the same, typed.
        method: the name of the method that produced it (static).
        num_pieces: number of valid pieces (a scalar int array), or None for
            all K. Set for members of a ragged batch (:func:`se3jax.stack`): the
            pieces past it are padding, never evaluated, and ``t1`` is
            ``knots[num_pieces]``.
        positions: ``(K, D', 3)`` polynomial coefficients of the world
            position on each piece (cubic; quintic for min_jerk), or None (the position is that of ``G_k exp(ξ_k)``).

    Outside ``[t0, t1]`` the end pieces' polynomials are extrapolated.
    """

    knots: Float[Array, " K1"]  # leading space: a shape, not a forward reference
    bases: Float[Array, "K 4 4"]
    coeffs: Float[Array, "K D 6"]
    info: dict = eqx.field(default_factory=dict)
    method: str = eqx.field(static=True, default="")
    num_pieces: Int[Array, ""] | None = None
    positions: Float[Array, "K Dp 3"] | None = None

    def _last_piece(self):
        if self.num_pieces is None:
            return self.knots.shape[0] - 2
        return self.num_pieces - 1

    def _locate(self, t: ArrayLike):
        t = jnp.asarray(t, dtype=self.knots.dtype)
        # Comparing every time with every knot is a single fused kernel, smaller
        # to compile than a binary search; the search where that would be large.
        small = self.knots.size * t.size <= _COMPARE_ALL_MAX
        method = "compare_all" if small else "scan"
        k = jnp.clip(
            jnp.searchsorted(self.knots, t, side="right", method=method) - 1,
            0,
            self._last_piece(),
        )
        return k, t - self.knots[k]

    def _coords(self, t: ArrayLike, order: int = 2):
        """The piece index at t, ξ and its derivatives to ``order``, and the position's (or None)."""
        k, s = self._locate(t)
        xi = _poly(self.coeffs[k], s, order)
        pos = None if self.positions is None else _poly(self.positions[k], s, order)
        return (k, *xi, pos)

    def _curve(self) -> Trajectory:
        # The curve alone (no diagnostics): what the jitted evaluations take.
        return Trajectory(
            self.knots,
            self.bases,
            self.coeffs,
            {},
            self.method,
            self.num_pieces,
            self.positions,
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

    def twist_rates(self, t: ArrayLike):
        """``(V, V̇, V̈)`` at t: the body twist and its first two rates, ``(*t.shape, 6)`` each."""
        return _twist_rates(self._curve(), jnp.asarray(t, self.knots.dtype))

    def jerk_energy(
        self, metric: Metric, points_per_piece: int = 16
    ) -> Float[Array, ""]:
        """``∫ ⟨J, J⟩_W dt`` over ``[knots[0], knots[-1]]``, J the covariant jerk.

        As :meth:`energy`, with :meth:`se3jax.Metric.covariant_jerk` for the
        acceleration.
        """
        return self._integrate(metric, points_per_piece, jerk=True)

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
        return self._integrate(metric, points_per_piece, jerk=False)

    def _integrate(self, metric: Metric, points_per_piece: int, jerk: bool):
        x, w = np.polynomial.legendre.leggauss(points_per_piece)
        dt = self.knots.dtype
        x, w = jnp.asarray(x, dt), jnp.asarray(w, dt)
        a, b = self.knots[:-1, None], self.knots[1:, None]
        h = b - a
        t = a + 0.5 * h * (x + 1)  # (K, q)
        if jerk:
            A = metric.covariant_jerk(*self.twist_rates(t))
        else:
            A = metric.covariant_accel(*self.twist_and_rate(t))
        density = metric.inner(A, A)
        if self.num_pieces is not None:  # padding pieces evaluate piece K-1's cubic
            density = jnp.where(
                jnp.arange(h.shape[0])[:, None] < self.num_pieces, density, 0
            )
        return jnp.sum(0.5 * h * w * density)

    @property
    def result(self) -> RESULTS:
        """How the call ended: a :class:`~se3jax.RESULTS` member (batched like ``info``).

        From ``info["result"]``; ``RESULTS.successful`` for a trajectory
        built by hand. Compare with ``==`` (``traj.result ==
        sj.RESULTS.successful`` is a boolean array under ``vmap``).
        """
        return result_item(self.info.get("result", 0))

    @property
    def stats(self) -> Statistics:
        """The run's statistics, typed: :class:`~se3jax.Statistics` (from ``info``)."""
        return Statistics.from_info(self.info)

    @property
    def message(self) -> str:
        """The sentence for :attr:`result` (empty on success); one concrete trajectory.

        Raises:
            ValueError: for a batch of trajectories or under a trace (use
                :attr:`result` there).
        """
        code = self.info.get("result", 0)
        if not is_concrete(code) or np.ndim(code) != 0:
            raise ValueError(
                "Trajectory.message: one concrete trajectory only; for a batch or "
                "under jit compare Trajectory.result with sj.RESULTS members"
            )
        return RESULTS[result_item(code)]

    @property
    def t0(self) -> Float[Array, ""]:
        """Start time."""
        return self.knots[0]

    @property
    def t1(self) -> Float[Array, ""]:
        """End time."""
        return self.knots[self._last_piece() + 1]


_COMPARE_ALL_MAX = 1 << 16  # knots x times below which _locate compares all


# One compiled program per evaluation (and shape) when called eagerly, instead
# of a dispatch per operation.
def _poly(c, s, order: int = 2):
    # Σ cⱼ sʲ (c: (..., D, k)) and its derivatives up to ``order``, by Horner.
    s = s[..., None]
    out = []
    for _ in range(order + 1):
        n = c.shape[-2]
        v = c[..., n - 1, :]
        for j in range(n - 2, -1, -1):
            v = c[..., j, :] + s * v
        out.append(v)
        # The derivative's coefficients (of a constant: zero).
        c = c[..., 1:, :] * jnp.arange(1, n, dtype=c.dtype)[:, None] if n > 1 else 0 * c
    return tuple(out)


def _body(R, x):
    # Rᵀx: a world vector in body axes.
    return jnp.sum(R * x[..., :, None], -2)


@entry_jit
def _pose(traj: Trajectory, t):
    k, xi, _, _, pos = traj._coords(t)
    g = traj.bases[k] @ exp(xi)
    if pos is None:
        return g
    return g.at[..., :3, 3].set(pos[0])


@entry_jit
def _twist(traj: Trajectory, t):
    k, xi, dxi, _, pos = traj._coords(t)
    V = dexp_apply(xi, dxi)
    if pos is None:
        return V
    R = (traj.bases[k] @ exp(xi))[..., :3, :3]
    return jnp.concatenate([V[..., :3], _body(R, pos[1])], -1)


@entry_jit
def _twist_rates(traj: Trajectory, t):
    k, xi, dxi, ddxi, dddxi, pos = traj._coords(t, 3)
    V, Vd, Vdd = twist_rate_jerk(xi, dxi, ddxi, dddxi)
    if pos is None:
        return V, Vd, Vdd
    # d/dt(Rᵀx) = Rᵀẋ − ω × Rᵀx: v = Rᵀṗ, v̇ = Rᵀp̈ − ω × v,
    # v̈ = Rᵀp⃛ − ω × Rᵀp̈ − ω̇ × v − ω × v̇.
    R = (traj.bases[k] @ exp(xi))[..., :3, :3]
    w, wd = V[..., :3], Vd[..., :3]
    v, a = _body(R, pos[1]), _body(R, pos[2])
    vd = a - cross(w, v)
    vdd = _body(R, pos[3]) - cross(w, a) - cross(wd, v) - cross(w, vd)
    return (
        jnp.concatenate([w, v], -1),
        jnp.concatenate([wd, vd], -1),
        jnp.concatenate([Vdd[..., :3], vdd], -1),
    )


@entry_jit
def _twist_and_rate(traj: Trajectory, t):
    k, xi, dxi, ddxi, pos = traj._coords(t)
    V, Vd = twist_and_rate(xi, dxi, ddxi)
    if pos is None:
        return V, Vd
    # v = Rᵀṗ, v̇ = Rᵀp̈ − ω × v (Ṙ = R ω̂).
    R = (traj.bases[k] @ exp(xi))[..., :3, :3]
    w = V[..., :3]
    v = _body(R, pos[1])
    vd = _body(R, pos[2]) - cross(w, v)
    return (
        jnp.concatenate([w, v], -1),
        jnp.concatenate([Vd[..., :3], vd], -1),
    )
