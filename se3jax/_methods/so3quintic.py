"""The rotational half of a product metric: quintic Hermite elements on SO(3).

The split solve (:mod:`se3jax._methods.split`) with ``scheme="quintic"``: per
node a rotation ``R_k``, a body angular velocity ``ω_k`` and its rate ``ω̇_k``;
on each step ``R_k exp(ξ(s))`` with ξ the quintic Hermite polynomial in ℝ³
matching ``ξ(0) = 0``, ``ξ̇(0) = ω_k``, ``ξ̈(0) = ω̇_k`` and ``ξ(h) = Δ =
log(R_kᵀR_{k+1})``, ``ξ̇(h) = m = J_r(Δ)⁻¹ω_{k+1}``,
``ξ̈(h) = J_r(Δ)⁻¹(ω̇_{k+1} − DJ_r(Δ)[m]m)`` (as on SE(3),
:mod:`se3jax._methods.quintic`, with J_r for Φ): the rotation is C², sixth
order. 5-point Gauss–Legendre quadrature.

Node variables (9 per node): ``(δ, dω, dω̇)`` with ``R ← R exp(δ)``,
``ω ← ω + dω``, ``ω̇ ← ω̇ + dω̇`` to first order. The Gauss–Newton residual at
a point is ``√(w h) R Lᵀ A_ω`` (``J = L Lᵀ``, R the rotation there), as for
the cubic elements (:mod:`se3jax._methods.so3hermite`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from se3jax._methods.hermite import (
    HermiteData,
    HermiteScheme,
    gauss_legendre,
    last_node,
    past_last,
    with_free_rates,
)
from se3jax._methods.quintic import (
    QUAD_POINTS,
    ElementMap,
    element_map,
    map_hessian,
    quintic_coeffs,
)
from se3jax._methods.so3hermite import (
    SO3HermiteScheme,
    _rate,
    jr_inv_apply,
    mixed_terms,
)
from se3jax.lie.phi import cross, rotate, so3_chart_rates
from se3jax.lie.so3 import skew, so3_exp, so3_log

__all__ = ["SO3QuinticScheme", "so3_end_data"]


def so3_end_data(delta, w1, a1):
    """``(m, n)``: ξ̇ and ξ̈ at a step's end with ``ξ(h) = Δ``, rate ω₁ and its rate ω̇₁.

    :func:`se3jax.lie.phi.so3_chart_rates`; broadcasts over leading axes.
    """
    return so3_chart_rates(delta, w1, a1)


class SO3QuinticScheme:
    """Element functions of the SO(3) quintic discretisation (static helper, no state).

    The interface of :class:`se3jax._methods.so3hermite.SO3HermiteScheme`, with
    state ``(R, ω, ω̇)``: ``(N, 3, 3)``, ``(N, 3)``, ``(N, 3)``.
    """

    nvar = 9  # per node: δ (3), dω (3), dω̇ (3)
    width = 2
    default_samples = 2
    order = 2  # the energy's integrand: the second derivative (acceleration)

    def __init__(self, quad_points: int = QUAD_POINTS):
        self.x, self.w = gauss_legendre(quad_points)

    # -- state ---------------------------------------------------------------
    @staticmethod
    def retract(state, x):
        """The step: as the cubic scheme's for (R, ω); ``ω̇ ← exp(−δ)ω̇ + dω̇ + δ × ω̇``.

        To first order :meth:`retract_local`; beyond it ω̇ is carried with
        the rotation, as ω is.
        """
        R, w, a = state
        R1, w1 = SO3HermiteScheme.retract((R, w), x[:, :6])
        d = x[:, :3]
        a1 = jnp.einsum("nji,nj->ni", so3_exp(d), a) + x[:, 6:] + cross(d, a)
        return R1, w1, a1

    @staticmethod
    def retract_local(state, x):
        """The chart of the element derivatives: ``R exp(δ)``, ``ω + dω``, ``ω̇ + dω̇``."""
        R, w, a = state
        return R @ so3_exp(x[..., :3]), w + x[..., 3:6], a + x[..., 6:]

    @staticmethod
    def windows(state):
        return tuple(jnp.stack([s[:-1], s[1:]], 1) for s in state)

    windows_vector = staticmethod(SO3HermiteScheme.windows_vector)

    # -- one element ---------------------------------------------------------
    def _points(self, y, h):
        """ξ, ξ̇, ξ̈ at the quadrature points, ``(q, d)`` each, y = (Δ, ω₀, ω̇₀, m, n) blocks.

        ``y``: ``(15,)`` or a tuple of five blocks of any trailing size d.
        """
        if not isinstance(y, tuple):
            y = tuple(y.reshape(5, 3))
        delta, w0, a0, m1, n1 = y
        c = quintic_coeffs(jnp.zeros_like(delta), w0, a0, delta, m1, n1, h)
        s = (h * jnp.asarray(self.x, h.dtype))[:, None]
        xi = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
        dxi = c[1] + s * (2 * c[2] + s * (3 * c[3] + s * (4 * c[4] + s * 5 * c[5])))
        ddxi = 2 * c[2] + s * (6 * c[3] + s * (12 * c[4] + s * 20 * c[5]))
        return xi, dxi, ddxi

    @staticmethod
    def _y(local):
        R, w, a = local
        delta = so3_log(jnp.swapaxes(R[0], -1, -2) @ R[1])
        m1, n1 = so3_end_data(delta, w[1], a[1])
        return delta, jnp.concatenate([delta, w[0], a[0], m1, n1])

    # The same point kernels, energy and residual as the cubic elements
    # (polymorphic in ``_y`` and ``_points``).
    _accel = SO3HermiteScheme._accel
    element_energy = SO3HermiteScheme.element_energy
    _scaled = SO3HermiteScheme._scaled
    element_residual = SO3HermiteScheme.element_residual
    _energy_y = SO3HermiteScheme._energy_y

    @staticmethod
    def _map(local) -> ElementMap:
        R, w, a = local
        delta = so3_log(jnp.swapaxes(R[0], -1, -2) @ R[1])
        return element_map(delta, w[0], a[0], w[1], a[1], jr_inv_apply, so3_end_data)

    def residual_jacobian(self, local, d: HermiteData, metric, U):
        """Residual and its Jacobian in the node increments at x = 0 (``(3q, 18)``, ``(3q,)``).

        Chain rule through y = (Δ, ω₀, ω̇₀, m, n)
        (:func:`se3jax._methods.quintic.element_map`), so
        no logarithm is differentiated; the base rotation ``R₀ exp(δ₀)`` adds
        ``−R₀ ẑ`` in the δ₀ columns. Equal to forward mode through
        :meth:`element_residual` after :meth:`retract_local` (tested).
        """
        R0 = local[0][0]
        em = self._map(local)
        y, M = em.y, em.M
        z, lin = jax.linearize(lambda t: self._scaled(t, d.h, metric, U), y)
        Jz = jax.vmap(lin, out_axes=-1)(jnp.eye(15, dtype=y.dtype))  # (q, 3, 15)
        J = jnp.einsum("ab,qbj->qaj", R0, Jz @ M)
        J = J.at[:, :, :3].add(-jnp.einsum("ab,qbc->qac", R0, skew(z)))
        r = rotate(R0, z)
        J, r = J.reshape(-1, 18), r.reshape(-1)
        if d.on is not None:
            J, r = d.on * J, d.on * r
        return J, r

    def energy_hessian(self, local, d: HermiteData, metric, mixed: bool = False):
        """Energy, gradient and exact Hessian in the node increments at x = 0.

        ``∇²e = Mᵀ ∇²F M + ∇²(∇F · Y)`` through the element map x → y = Y(x),
        F the element energy in y (15 variables, one forward-over-reverse
        pass), the map's curvature by
        :func:`se3jax._methods.quintic.map_hessian`. Equal to ``jax.hessian``
        of :meth:`element_energy` after :meth:`retract_local` (tested).

        Returns:
            ``(e, g, H)``: ``()``, ``(18,)``, ``(18, 18)``, variables
            ``(δ_k, dω_k, dω̇_k, δ_{k+1}, dω_{k+1}, dω̇_{k+1})``; with ``mixed``
            also ``(∂g/∂h, ∂g/∂J)``, ``(18,)`` and ``(18, 9)`` (J row-major).
        """
        h, J, iso = d.h, metric.J.astype(d.h.dtype), metric.isotropic
        em = self._map(local)
        y, M = em.y, em.M

        def grad_F(t):
            e, g = jax.value_and_grad(self._energy_y)(t, h, J, iso)
            return g, (e, g)

        Hy, (e, gy) = jax.vmap(
            lambda v: jax.jvp(grad_F, (y,), (v,), has_aux=True)[1:],
            out_axes=(0, None),
        )(jnp.eye(15, dtype=h.dtype))
        Hx = map_hessian(em, gy, Hy, jr_inv_apply, so3_end_data)
        gx = M.T @ gy
        on = 1 if d.on is None else d.on
        if not mixed:
            return on * e, on * gx, on * Hx
        Gh, Gw = mixed_terms(self, y, gy, Hy, M, h, metric, (0, 1, 2, 1, 2))
        return on * e, on * gx, on * Hx, on * Gh, on * Gw

    has_mixed_terms = staticmethod(SO3HermiteScheme.has_mixed_terms)

    @staticmethod
    def fixed_tangent(state, kf, dkf, key_idx):
        """The fixed variables' tangent in node increments ``(N, 9)`` (no rate is fixed)."""
        z = SO3HermiteScheme.fixed_tangent(state[:2], kf, dkf, key_idx)
        return jnp.concatenate([z, jnp.zeros((z.shape[0], 3), z.dtype)], 1)

    # -- problem set-up --------------------------------------------------------
    @staticmethod
    def initial_state(kf, m: int, key_idx):
        """The cubic scheme's warm start, with the rates of its elements.

        At a node the rate is that of the element starting there (at the last
        node, of a ragged member's last valid one too, that of the element
        ending there).
        """
        R, w = SO3HermiteScheme.initial_state(kf, m, key_idx)
        delta = so3_log(jnp.swapaxes(R[:-1], -1, -2) @ R[1:])
        h = jnp.diff(_node_times(kf, m))
        m1 = jr_inv_apply(delta, w[1:])
        # ξ̈ of each element's cubic at its start and its end (J_r(0) = I there).
        d_ = delta / h[:, None]
        c2 = (3 * d_ - 2 * w[:-1] - m1) / h[:, None]
        c3 = (w[:-1] + m1 - 2 * d_) / (h * h)[:, None]
        end = 2 * c2 + 6 * h[:, None] * c3
        _, a_end = _rate(delta, m1, end)
        a = jnp.concatenate([2 * c2, a_end[-1:]])
        past = past_last(kf, key_idx, R.shape[0])
        if past is not None:  # the last valid node: its left element's end
            last = last_node(kf, key_idx)
            a = a.at[last].set(a_end[last - 1])
            a = jnp.where(past[:, None], 0, a)
        return R, w, a

    @staticmethod
    def anchor(state, kf, key_idx):
        return (*SO3HermiteScheme.anchor(state[:2], kf, key_idx), state[2])

    @staticmethod
    def free_mask(kf, num_nodes, key_idx):
        m = SO3HermiteScheme.free_mask(kf, num_nodes, key_idx)
        return with_free_rates(m, kf, key_idx, 3)

    element_lengths = staticmethod(HermiteScheme.element_lengths)
    num_nodes = staticmethod(HermiteScheme.num_nodes)

    @staticmethod
    def coefficients(state, h):
        """``(E, 6, 3)`` quintic coefficients of ξ on every step (``c₀ = 0``)."""
        R, w, a = state
        delta = so3_log(jnp.swapaxes(R[:-1], -1, -2) @ R[1:])
        m1, n1 = so3_end_data(delta, w[1:], a[1:])
        return quintic_coeffs(jnp.zeros_like(delta), w[:-1], a[:-1], delta, m1, n1, h)


def _node_times(kf, m):
    from se3jax._methods.minaccel import node_times

    return node_times(kf.times, m)
