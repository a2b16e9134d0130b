"""The rotational half of a product metric for minimum-jerk motions: septic elements on SO(3).

The split solve (:mod:`se3jax._methods.split`) of :func:`se3jax.min_jerk`: per
node a rotation ``R_k``, a body angular velocity ``ω_k``, its rate ``ω̇_k``
and second rate ``ω̈_k``; on each step ``R_k exp(ξ(s))`` with ξ the degree-7
Hermite polynomial in ℝ³ with ``(ξ, ξ̇, ξ̈, ξ⃛)(0) = (0, ω_k, ω̇_k, ω̈_k + ½ ω_k × ω̇_k)``
and at ``s = h`` the exp-map rates of ``(ω, ω̇, ω̈)_{k+1}`` at
``Δ = log(R_kᵀR_{k+1})`` (as on SE(3), :mod:`se3jax._methods.septic`, with
J_r for Φ): the rotation is C³. The energy is 5-point Gauss–Legendre
quadrature of ``|∇_ω A|²_J`` (:meth:`RotationMetric.covariant_jerk`), the
Gauss–Newton residual at a point ``√(w h) R Lᵀ J_ω`` (``J = L Lᵀ``).
Derivatives by automatic differentiation of the element.

Node variables (12 per node): ``(δ, dω, dω̇, dω̈)`` with ``R ← R exp(δ)`` and
the rates incremented to first order.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from se3jax._methods.hermite import (
    HermiteData,
    HermiteScheme,
    forward_hessian,
    gauss_legendre,
    last_node,
)
from se3jax._methods.septic import (
    QUAD_POINTS,
    chart_derivatives,
    septic_coeffs,
    septic_mask,
    with_end_rates,
)
from se3jax._methods.so3hermite import RotationMetric, SO3HermiteScheme
from se3jax._methods.so3quintic import SO3QuinticScheme
from se3jax.lie.phi import (
    cross,
    jr_series,
    rotate,
    so3_chart_rates,
    so3_exp_apply,
    so3_relative_log_quadratic,
)
from se3jax.lie.so3 import so3_exp, so3_log

__all__ = ["SO3SepticScheme"]


def _rate_jerk(xi, dxi, ddxi, dddxi):
    # ω, ω̇, ω̈ of R exp(ξ): ω = J_r(ξ)ξ̇ differentiated twice along the curve.
    return jr_series([xi, dxi, ddxi], [dxi, ddxi, dddxi])


def _coefficients(R, w, a, b, h, delta=None):
    # (E, 8, 3) septic coefficients of ξ on every step (c₀ = 0), R ... b per
    # node; delta, log(R_kᵀR_{k+1}), where the caller has it.
    if delta is None:
        delta = so3_log(jnp.swapaxes(R[:-1], -1, -2) @ R[1:])
    end = (delta, *so3_chart_rates(delta, w[1:], a[1:], b[1:]))
    w0, a0 = w[:-1], a[:-1]
    start = (jnp.zeros_like(delta), w0, a0, b[:-1] + 0.5 * cross(w0, a0))
    return septic_coeffs(start, end, h)


class SO3SepticScheme:
    """Element functions of the SO(3) septic discretisation (static helper, no state).

    The interface of :class:`se3jax._methods.so3hermite.SO3HermiteScheme`, with
    state ``(R, ω, ω̇, ω̈)``: ``(N, 3, 3)``, ``(N, 3)``, ``(N, 3)``, ``(N, 3)``.
    """

    nvar = 12  # per node: δ (3), dω (3), dω̇ (3), dω̈ (3)
    width = 2
    default_samples = 2
    order = 3  # the energy's integrand: the third derivative (jerk)

    def __init__(self, quad_points: int = QUAD_POINTS):
        self.x, self.w = gauss_legendre(quad_points)

    # -- state ---------------------------------------------------------------
    @staticmethod
    def retract(state, x):
        """The step: as the quintic scheme's for (R, ω, ω̇); ω̈ carried as ω̇ is."""
        R, w, a, b = state
        R1, w1, a1 = SO3QuinticScheme.retract((R, w, a), x[:, :9])
        d = x[:, :3]
        b1 = jnp.einsum("nji,nj->ni", so3_exp(d), b) + x[:, 9:] + cross(d, b)
        return R1, w1, a1, b1

    @staticmethod
    def retract_local(state, x):
        """The chart of the element derivatives: ``R exp(δ)`` and the rates incremented."""
        R, w, a, b = state
        return R @ so3_exp(x[..., :3]), w + x[..., 3:6], a + x[..., 6:9], b + x[..., 9:]

    windows = staticmethod(SO3QuinticScheme.windows)
    windows_vector = staticmethod(SO3HermiteScheme.windows_vector)

    # -- one element ---------------------------------------------------------
    def _jerk(self, local, h, metric: RotationMetric, delta=None):
        """Covariant jerk and exp-map coordinates at the quadrature points, ``(q, 3)``."""
        c = _coefficients(*local, h[None], delta)[0]  # local: nodes k, k+1
        derivs = chart_derivatives(c, h, self.x)
        return metric.covariant_jerk(*_rate_jerk(*derivs)), derivs[0]

    def _jerk_near(self, local, x, h, metric: RotationMetric):
        """:meth:`_jerk` after the node increments ``x`` ``(2, 12)``, to second order at 0.

        :meth:`retract_local` with ``Δ`` from
        :func:`~se3jax.lie.phi.so3_relative_log_quadratic`: the same value,
        gradient and Hessian at ``x = 0``, and no logarithm differentiated.
        """
        R = local[0]
        delta = so3_relative_log_quadratic(R[0], R[1], x[0, :3], x[1, :3])
        rates = [r + x[:, 3 * i + 3 : 3 * i + 6] for i, r in enumerate(local[1:])]
        return self._jerk((R, *rates), h, metric, delta[None])

    def element_energy(self, local, d: HermiteData, metric) -> Float[Array, ""]:
        J, _ = self._jerk(local, d.h, metric)
        e = jnp.sum(d.h * jnp.asarray(self.w, d.h.dtype) * metric.inner(J, J))
        return e if d.on is None else d.on * e

    def element_residual(self, local, d: HermiteData, metric, U) -> Float[Array, " m"]:
        J, xi = self._jerk(local, d.h, metric)
        r = rotate(local[0][0], self._weighted(J, xi, d.h, U)).reshape(-1)
        return r if d.on is None else d.on * r

    def _weighted(self, J, xi, h, U):
        # √(w h) exp(ξ) Uᵀ J at the quadrature points (body frame of R₀), (q, 3).
        r = so3_exp_apply(xi, jnp.einsum("ji,qj->qi", U, J))
        return jnp.sqrt(h * jnp.asarray(self.w, h.dtype))[:, None] * r

    def residual_jacobian(self, local, d: HermiteData, metric, U):
        """Residual and its Jacobian in the node increments at x = 0 (``(3q, 24)``, ``(3q,)``).

        Forward mode through :meth:`element_residual` after :meth:`retract_local`
        (tested), with the chart's logarithm and the base rotation
        ``R₀ exp(δ₀)`` replaced by their expansions at x = 0
        (:meth:`_jerk_near`, ``R₀(I + δ̂₀)``): the same Jacobian.
        """

        def res(x):
            x = x.reshape(2, 12)
            J, xi = self._jerk_near(local, x, d.h, metric)
            r = self._weighted(J, xi, d.h, U)
            r = rotate(local[0][0], r + cross(x[0, :3], r)).reshape(-1)
            return r, r

        Jx, r = jax.jacfwd(res, has_aux=True)(jnp.zeros(24, d.h.dtype))
        return (Jx, r) if d.on is None else (d.on * Jx, d.on * r)

    def energy_hessian(self, local, d: HermiteData, metric, mixed: bool = False):
        """Energy, gradient and exact Hessian in the node increments x, at x = 0.

        Forward over forward mode through the element after the increments,
        to second order (:meth:`_jerk_near`: no logarithm differentiated; a
        smaller program than ``jax.hessian``'s reverse pass). With ``mixed`` (isotropic J only,
        :meth:`has_mixed_terms`) also the gradient's derivatives in the step
        length and in J, from the element's scaling: the same curve at
        ``h/λ`` with rates ``(λω, λ²ω̇, λ³ω̈)`` has λ⁵ times the energy, so
        ``∂g/∂h = (H t − (5 − p) ∘ g)/h`` with ``t = (0, ω, 2ω̇, 3ω̈)`` per node
        and p the variables' orders; the energy is linear in J = αI and
        its optimum independent of α: ``∂g/∂J = g ⊗ I / tr J`` (the
        derivative along isotropic J, the only one the metric has).

        Returns:
            ``(e, g, H)``: ``()``, ``(24,)``, ``(24, 24)``, variables ordered
            ``(δ_k, dω_k, dω̇_k, dω̈_k, δ_{k+1}, …)``; with ``mixed`` also
            ``(∂g/∂h, ∂g/∂J)``, ``(24,)`` and ``(24, 9)`` (J row-major).
        """
        h = d.h
        wq = h * jnp.asarray(self.w, h.dtype)

        def en(x):
            J, _ = self._jerk_near(local, x.reshape(2, 12), h, metric)
            return jnp.sum(wq * metric.inner(J, J))

        e, g, H = forward_hessian(en, jnp.zeros(24, h.dtype))
        on = 1 if d.on is None else d.on
        if not mixed:
            return on * e, on * g, on * H
        _, w, a, b = local
        z = jnp.zeros_like(w)
        t = jnp.concatenate([z, w, 2 * a, 3 * b], -1).reshape(-1)
        p = jnp.tile(jnp.repeat(jnp.arange(4, dtype=h.dtype), 3), 2)
        Gh = (H @ t - (5 - p) * g) / h
        J = metric.J.astype(h.dtype)
        Gw = g[:, None] * jnp.eye(3, dtype=h.dtype).reshape(1, 9) / jnp.trace(J)
        return on * e, on * g, on * H, on * Gh, on * Gw

    @staticmethod
    def has_mixed_terms(metric) -> bool:
        """Whether ``energy_hessian(mixed=True)`` has this metric's mixed terms (isotropic J)."""
        return bool(metric.isotropic)

    @staticmethod
    def fixed_tangent(state, kf, dkf, key_idx):
        """The fixed variables' tangent in node increments ``(N, 12)``: poses, twists, end rates."""
        z = SO3HermiteScheme.fixed_tangent(state[:2], kf, dkf, key_idx)
        rate = jnp.zeros((z.shape[0], 3), z.dtype)
        if kf.twist_rate_start is not None:
            rate = rate.at[0].add(dkf.twist_rate_start[:3])
        if kf.twist_rate_end is not None:
            rate = rate.at[last_node(kf, key_idx)].add(dkf.twist_rate_end[:3])
        return jnp.concatenate([z, rate, jnp.zeros_like(rate)], 1)

    # -- problem set-up --------------------------------------------------------
    @staticmethod
    def initial_state(kf, m: int, key_idx):
        """The quintic scheme's warm start (its cubic and rates), ω̈ = 0, the end rates from kf."""
        R, w, a = SO3QuinticScheme.initial_state(kf, m, key_idx)
        return R, w, with_end_rates(kf, key_idx, a), jnp.zeros_like(a)

    @staticmethod
    def anchor(state, kf, key_idx):
        R, w = SO3HermiteScheme.anchor(state[:2], kf, key_idx)
        return R, w, with_end_rates(kf, key_idx, state[2]), state[3]

    @staticmethod
    def free_mask(kf, num_nodes, key_idx):
        m = SO3QuinticScheme.free_mask(kf, num_nodes, key_idx)
        return septic_mask(m, kf, key_idx)

    element_lengths = staticmethod(HermiteScheme.element_lengths)
    num_nodes = staticmethod(HermiteScheme.num_nodes)

    @staticmethod
    def coefficients(state, h):
        """``(E, 8, 3)`` septic coefficients of ξ on every step (``c₀ = 0``)."""
        return _coefficients(*state, h)
