"""Lie-group quintic Hermite elements (``scheme="quintic"``, sixth order, C²).

Each node k carries a pose ``g_k``, a body twist ``V_k`` and a body twist rate
``V̇_k``. On the step from node k to k+1 (length h) the curve is
``g_k exp(ξ(s))``, ξ the quintic Hermite polynomial with

- ``ξ(0) = 0``, ``ξ̇(0) = V_k``, ``ξ̈(0) = V̇_k`` (at ξ = 0, Φ = I and
  ``DΦ(0)[u]u = −½ ad_u u = 0``, so the body twist rate there is ξ̈);
- ``ξ(h) = Δ = log(g_k⁻¹g_{k+1})``, ``ξ̇(h) = m = Φ(Δ)⁻¹V_{k+1}`` and
  ``ξ̈(h) = n = Φ(Δ)⁻¹(V̇_{k+1} − DΦ(Δ)[m]m)``, inverting
  ``V = Φ(ξ)ξ̇``, ``V̇ = Φ(ξ)ξ̈ + DΦ(ξ)[ξ̇]ξ̇`` at the step's end.

So pose, twist and twist rate are the node values at both ends of every
step: the curve is C² by construction and *is* the trajectory. The energy of
a step is 5-point Gauss–Legendre quadrature of ``⟨A, A⟩_W``
(``QUAD_POINTS``). The residual at each point is that of the cubic scheme
(:mod:`se3jax._methods.hermite`): ``√(w h) · blockdiag(R, R) · Uᵀ A``.

Node variables (18 per node): ``(δ, dV, dV̇)`` with ``g ← g exp(δ)``,
``V ← V + dV``, ``V̇ ← V̇ + dV̇`` to first order (the solvers' step also
transports V and V̇, see :meth:`QuinticScheme.retract`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from se3jax._methods.hermite import (
    HermiteData,
    HermiteScheme,
    element_terms_y,
    finish_rows,
    gauss_legendre,
    hermite_basis,
    past_last,
    with_free_rates,
)
from se3jax._methods.pointjac import point_jacobian
from se3jax._model.metrics import Metric
from se3jax._model.ragged import num_valid
from se3jax._model.trajectory import Trajectory
from se3jax.lie.phi import (
    chart_rates,
    cross,
    dexp_inv_apply,
    rotate,
    so3_exp_apply,
    twist_and_rate,
)
from se3jax.lie.se3 import exp, inverse, log

__all__ = [
    "ElementMap",
    "QuinticScheme",
    "element_map",
    "end_data",
    "map_hessian",
    "quintic_coeffs",
]

# Gauss–Legendre points per step. Five integrate degree 9 exactly; at about
# 1 rad per step they move the solution by ~1% of the elements' own error
# (four points: by about half of it), and 30 residuals per step
# over-determine a node's 18 free variables. The point kernel is vmapped: a
# point more costs run time, not compile time.
QUAD_POINTS = 5


def quintic_coeffs(p0, v0, a0, p1, v1, a1, h):
    """Quintic ``Σ cⱼ sʲ`` on [0, h] with value, slope and second derivative at both ends.

    Args:
        p0, v0, a0, p1, v1, a1: ``(..., d)``.
        h: ``(...)`` interval lengths.

    Returns:
        ``(..., 6, d)`` coefficients ``c₀..c₅``.
    """
    h = h[..., None]
    # The remainders after the degree-2 Taylor part at 0, at s = h.
    dp = (p1 - p0) / h - v0 - 0.5 * a0 * h  # c₃h² + c₄h³ + c₅h⁴
    dv = v1 - v0 - a0 * h  # 3c₃h² + 4c₄h³ + 5c₅h⁴
    da = (a1 - a0) * h  # 6c₃h² + 12c₄h³ + 20c₅h⁴
    h2 = h * h
    c3 = (10 * dp - 4 * dv + 0.5 * da) / h2
    c4 = (-15 * dp + 7 * dv - da) / (h2 * h)
    c5 = (6 * dp - 3 * dv + 0.5 * da) / (h2 * h2)
    return jnp.stack([p0, v0, 0.5 * a0, c3, c4, c5], axis=-2)


def end_data(delta, V1, A1):
    """``(m, n)``: ξ̇ and ξ̈ at the end of a step with ``ξ(h) = Δ``, twist V₁, rate V̇₁.

    ``m = Φ(Δ)⁻¹V₁``, ``n = Φ(Δ)⁻¹(V̇₁ − DΦ(Δ)[m]m)``
    (:func:`se3jax.lie.phi.chart_rates`); broadcasts over leading axes.
    """
    return chart_rates(delta, V1, A1)


class ElementMap(NamedTuple):
    """A quintic element's coordinates y and the first-order map x → y (d = 6 or 3).

    ``y = (Δ, V₀, V̇₀, m, n)`` with ``(m, n) = Ψ(Δ', V₁, V̇₁)`` (the end data);
    to first order ``Δ' ≈ Δ + Φ(Δ)⁻¹δ₁ − Φ(−Δ)⁻¹δ₀``. ``u = (Δ, V₁, V̇₁)`` are
    Ψ's arguments, ``Ju = ∂u/∂x`` (3d, 6d), ``dpsi = ∂Ψ/∂u`` (2d, 3d) and
    ``M = ∂y/∂x`` (5d, 6d), x ordered ``(δ₀, dV₀, dV̇₀, δ₁, dV₁, dV̇₁)``;
    ``P0, P1 = Φ(−Δ)⁻¹, Φ(Δ)⁻¹``.
    """

    y: Float[Array, " 5d"]
    M: Float[Array, "5d 6d"]
    u: Float[Array, " 3d"]
    Ju: Float[Array, "3d 6d"]
    dpsi: Float[Array, "2d 3d"]
    P0: Float[Array, "d d"]
    P1: Float[Array, "d d"]


def element_map(delta, V0, A0, V1, A1, inv_apply, end) -> ElementMap:
    """:class:`ElementMap` of an element, Φ⁻¹ acting by ``inv_apply`` and Ψ = ``end``.

    Ψ's derivatives along (Δ, V₁) by forward mode (2d directions in one
    trace); ``∂m/∂V̇₁ = 0``, ``∂n/∂V̇₁ = Φ(Δ)⁻¹``.
    """
    d = delta.shape[-1]
    dt = delta.dtype
    eye = jnp.eye(d, dtype=dt)
    z = jnp.zeros((d, d), dt)
    P1, P0 = jnp.swapaxes(
        inv_apply(jnp.stack([delta, -delta])[:, None], eye[None]), -1, -2
    )
    u = jnp.concatenate([delta, V1, A1])

    def psi(u):
        return jnp.concatenate(end(u[:d], u[d : 2 * d], u[2 * d :]))

    mn, dpsi = jax.vmap(lambda t: jax.jvp(psi, (u,), (t,)), out_axes=(None, -1))(
        jnp.eye(3 * d, 2 * d, dtype=dt).T
    )
    dpsi = jnp.concatenate([dpsi, jnp.concatenate([z, P1])], 1)
    Ju = jnp.block([[-P0, z, z, P1, z, z], [z, z, z, z, eye, z], [z, z, z, z, z, eye]])
    M = jnp.concatenate(
        [Ju[:d], jnp.block([[z, eye, z, z, z, z], [z, z, eye, z, z, z]]), dpsi @ Ju]
    )
    return ElementMap(jnp.concatenate([delta, V0, A0, mn]), M, u, Ju, dpsi, P0, P1)


def map_hessian(em: ElementMap, gy, Hy, inv_apply, end):
    """``∇²_x (e ∘ y)`` at x = 0 from ``g_y``, ``H_y``: ``Mᵀ H_y M`` plus the map's curvature.

    The map is curved through ``Δ' = log(exp(−δ₀) exp(Δ) exp(δ₁))`` (closed
    form: the rows of ``Φ(±Δ)⁻¹`` differentiated, contracted with
    ``q = ∂(g_y · y)/∂Δ'``, polarised on each node; no matrix log is
    differentiated) and through Ψ (``∇²(g_{mn} · Ψ)`` in u by forward over
    forward, a smaller program than ``jax.hessian``'s reverse pass).
    """
    d = em.P0.shape[0]
    eye = jnp.eye(d, dtype=gy.dtype)
    g_mn = gy[3 * d :]
    q = gy[:d] + em.dpsi[:, :d].T @ g_mn

    def psi(u):
        return jnp.concatenate(end(u[:d], u[d : 2 * d], u[2 * d :]))

    H_psi = jax.jacfwd(jax.jacfwd(lambda u: g_mn @ psi(u)))(em.u)
    Kp, Km = jax.vmap(lambda t: jax.jacfwd(lambda s: inv_apply(s, eye) @ q)(t))(
        jnp.stack([em.u[:d], -em.u[:d]])
    )
    B1, B0, Mx = (Kp @ em.P1).T, -(Km @ em.P0).T, Km @ em.P1
    Hd = jnp.block([[0.5 * (B0 + B0.T), Mx], [Mx.T, 0.5 * (B1 + B1.T)]])
    idx = np.r_[0:d, 3 * d : 4 * d]
    H = em.M.T @ Hy @ em.M + em.Ju.T @ H_psi @ em.Ju
    return H.at[np.ix_(idx, idx)].add(Hd)


def _moved(T, x):
    # Ad_{T⁻¹} x: a body twist seen from the pose g T (T = exp(δ)).
    R, p = T[..., :3, :3], T[..., :3, 3]
    Rt = jnp.swapaxes(R, -1, -2)
    w, v = x[..., :3], x[..., 3:]
    return jnp.concatenate([rotate(Rt, w), rotate(Rt, v - cross(p, w))], -1)


def _ad(a, x):
    # ad_a x for twists a = (a_ω, a_v), x = (x_ω, x_v).
    return jnp.concatenate(
        [
            cross(a[..., :3], x[..., :3]),
            cross(a[..., :3], x[..., 3:]) + cross(a[..., 3:], x[..., :3]),
        ],
        -1,
    )


class QuinticScheme:
    """Element functions of the quintic discretisation (static helper, no state)."""

    nvar = 18  # per node: δ (6), dV (6), dV̇ (6)
    width = 2  # an element couples nodes k and k+1
    default_samples = 2
    order = 2  # the energy's integrand: the second derivative (acceleration)

    def __init__(self, quad_points: int = QUAD_POINTS):
        self.x, self.w = gauss_legendre(quad_points)

    # -- state ---------------------------------------------------------------
    @staticmethod
    def retract(state, x):
        """The step: ``g exp(δ)``, and V, V̇ moved with the pose, then incremented.

        ``V ← Ad_{exp(−δ)}V + Φ(δ)(dV + ad_δ V)`` (as the cubic scheme) and
        ``V̇ ← Ad_{exp(−δ)}V̇ + dV̇ + ad_δ V̇``: to first order
        :meth:`retract_local`, beyond it the node's twist and rate follow its
        pose, so a long step keeps them consistent with it.
        """
        g, V, A = state
        delta, dA = x[:, :6], x[:, 12:]
        g1, V1 = HermiteScheme.retract((g, V), x[:, :12])
        return g1, V1, _moved(exp(delta), A) + dA + _ad(delta, A)

    @staticmethod
    def retract_local(state, x):
        """The chart of the element derivatives: ``g exp(δ)``, ``V + dV``, ``V̇ + dV̇``."""
        g, V, A = state
        return g @ exp(x[..., :6]), V + x[..., 6:12], A + x[..., 12:]

    @staticmethod
    def windows(state):
        """Per-element local states: nodes (k, k+1) of g, V and V̇."""
        return tuple(jnp.stack([s[:-1], s[1:]], 1) for s in state)

    @staticmethod
    def windows_vector(x):
        """Per-element stacks ``(E, 36)`` of node vectors ``(N, 18)`` (nodes k, k+1)."""
        return jnp.concatenate([x[:-1], x[1:]], -1)

    # -- one element ---------------------------------------------------------
    def _points(self, y, h):
        """ξ, ξ̇, ξ̈ at the quadrature points, ``(q, d)`` each, for y = (Δ, V₀, V̇₀, m, n).

        Linear in y; works for any trailing size d.
        """
        delta, V0, A0, m1, n1 = y
        c = quintic_coeffs(jnp.zeros_like(delta), V0, A0, delta, m1, n1, h)
        s = (h * jnp.asarray(self.x, h.dtype))[:, None]
        xi = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
        dxi = c[1] + s * (2 * c[2] + s * (3 * c[3] + s * (4 * c[4] + s * 5 * c[5])))
        ddxi = 2 * c[2] + s * (6 * c[3] + s * (12 * c[4] + s * 20 * c[5]))
        return xi, dxi, ddxi

    def _basis(self, h):
        """``(3, q, 5)``: d(order-k derivative at point q) / d(block j of y)."""
        return hermite_basis(self, 5, h)

    @staticmethod
    def _y(local):
        g, V, A = local
        delta = log(inverse(g[0]) @ g[1])
        m1, n1 = end_data(delta, V[1], A[1])
        return delta, V[0], A[0], m1, n1

    @staticmethod
    def _map(local) -> ElementMap:
        g, V, A = local
        delta = log(inverse(g[0]) @ g[1])
        return element_map(delta, V[0], A[0], V[1], A[1], dexp_inv_apply, end_data)

    def _accel(self, y, h, metric: Metric):
        xi, dxi, ddxi = self._points(y, h)
        return metric.covariant_accel(*twist_and_rate(xi, dxi, ddxi)), xi

    def element_energy(self, local, d: HermiteData, metric: Metric) -> Float[Array, ""]:
        A, _ = self._accel(self._y(local), d.h, metric)
        e = jnp.sum(d.h * jnp.asarray(self.w, d.h.dtype) * metric.inner(A, A))
        return e if d.on is None else d.on * e

    def _weights(self, h):
        return jnp.sqrt(h * jnp.asarray(self.w, h.dtype))

    def element_residual(
        self, local, d: HermiteData, metric: Metric, U
    ) -> Float[Array, " m"]:
        A, xi = self._accel(self._y(local), d.h, metric)
        R0 = local[0][0, :3, :3]
        r = jnp.einsum("ji,qj->qi", U, A)  # Uᵀ A
        r = jnp.concatenate(
            [
                rotate(R0, so3_exp_apply(xi[:, :3], r[:, :3])),
                rotate(R0, so3_exp_apply(xi[:, :3], r[:, 3:])),
            ],
            -1,
        )
        r = (self._weights(d.h)[:, None] * r).reshape(-1)
        return r if d.on is None else d.on * r

    def residual_jacobian(self, local, d: HermiteData, metric: Metric, U):
        """Residual and its Jacobian in the node increments x, at x = 0.

        By the chain rule through the element's structure, as the cubic
        scheme's: x → y = (Δ, V₀, V̇₀, m, n) (``Δ' ≈ Δ + Φ(Δ)⁻¹δ₁ −
        Φ(−Δ)⁻¹δ₀``, and ``(m, n)`` of ``(Δ', V₁, V̇₁)`` by forward mode along
        12 directions, ``∂/∂V̇₁ = Φ(Δ)⁻¹``), y → (ξ, ξ̇, ξ̈) at each point (the
        quintic Hermite basis, scalars), and the point residual's closed-form
        Jacobian (:func:`se3jax._methods.pointjac.point_jacobian`).

        Returns:
            ``(J, r)``: ``(6q, 36)`` and ``(6q,)``, columns ordered
            ``(δ_k, dV_k, dV̇_k, δ_{k+1}, dV_{k+1}, dV̇_{k+1})``; r equals
            :meth:`element_residual`.
        """
        h = d.h
        em = self._map(local)
        R0 = local[0][0, :3, :3]
        basis = self._basis(h)  # (3, q, 5)
        r, z, Jp = jax.vmap(lambda a, b, c: point_jacobian(a, b, c, metric, U, R0))(
            *self._points(tuple(em.y.reshape(5, 6)), h)
        )  # (q, 6), (q, 2, 3), (q, 3, 6, 6)
        bq = jnp.transpose(basis, (1, 0, 2))[:, :, None, :, None]  # (q, k, 1, j, 1)
        Jy = jnp.sum(bq * Jp[:, :, :, None, :], 1).reshape(-1, 30)
        J = (Jy @ em.M).reshape(-1, 6, 36)
        return finish_rows(J, r, z, R0, self._weights(h), d.on)

    def energy_hessian(
        self, local, d: HermiteData, metric: Metric, mixed: bool = False
    ):
        """Energy, gradient and exact Hessian in the node increments x, at x = 0.

        Equal to ``jax.hessian`` of :meth:`element_energy` after
        ``retract_local`` (tested), by the chain rule through the element's
        structure, as the cubic scheme's: x → y = (Δ, V₀, V̇₀, m, n), the
        quintic basis to (ξ, ξ̇, ξ̈) at each point, and the point density
        (:func:`se3jax._methods.hermite.element_terms_y`). The map x → y is
        curved through ``Δ' = log(exp(−δ₀) exp(Δ) exp(δ₁))`` (in closed form,
        contracted with ``q = ∂(g_y · y)/∂Δ'``; no matrix log is
        differentiated) and through ``(m, n) = Ψ(Δ', V₁, V̇₁)``
        (:func:`end_data`; the Hessian of ``g_{mn} · Ψ`` in its 18 variables by
        forward mode).

        Args:
            local: ``((2, 4, 4), (2, 6), (2, 6))`` poses, twists and twist
                rates of nodes k, k+1.
            d: the element's data (step length, ragged flag).
            metric: the metric W.
            mixed: also return the gradient's derivatives in the step length
                and in the metric's parameters (static; ``ParkBrockett`` or
                ``Klein`` only).

        Returns:
            ``(e, g, H)``: ``()``, ``(36,)``, ``(36, 36)``, variables ordered
            ``(δ_k, dV_k, dV̇_k, δ_{k+1}, dV_{k+1}, dV̇_{k+1})``; with ``mixed``
            also ``(∂g/∂h, ∂g/∂θ)``, ``(36,)`` and ``(36, P)``.
        """
        em = self._map(local)
        e, gy, Hy, mixed_y = element_terms_y(
            self, em.y.reshape(5, 6), d.h, metric, mixed
        )
        Hx = map_hessian(em, gy, Hy, dexp_inv_apply, end_data)
        M = em.M
        on = 1 if d.on is None else d.on
        if not mixed:
            return on * e, on * (M.T @ gy), on * Hx
        dgy_h, Gw_y = mixed_y
        return on * e, on * (M.T @ gy), on * Hx, on * (M.T @ dgy_h), on * (M.T @ Gw_y)

    @staticmethod
    def fixed_tangent(state, kf, dkf, key_idx):
        """The fixed variables' tangent along ``dkf`` in node increments ``(N, 18)``.

        As the cubic scheme's (keyframe poses, end twists); no twist rate is fixed.
        """
        z = HermiteScheme.fixed_tangent(state[:2], kf, dkf, key_idx)
        return jnp.concatenate([z, jnp.zeros((z.shape[0], 6), z.dtype)], 1)

    # -- problem set-up --------------------------------------------------------
    @staticmethod
    def initial_state(kf, warm: Trajectory, node_times, key_idx):
        g, V = HermiteScheme.initial_state(kf, warm, node_times, key_idx)
        A = warm.twist_and_rate(node_times)[1]
        past = past_last(kf, key_idx, node_times.shape[0])
        if past is not None:
            A = jnp.where(past[:, None], 0, A)
        return g, V, A

    @staticmethod
    def anchor(state, kf, key_idx):
        """``state`` with the fixed variables (keyframe poses, end twists) from kf."""
        return (*HermiteScheme.anchor(state[:2], kf, key_idx), state[2])

    @staticmethod
    def free_mask(kf, num_nodes, key_idx):
        """Free variables: as the cubic scheme's, and every node's twist rate but padding's."""
        m = HermiteScheme.free_mask(kf, num_nodes, key_idx)
        return with_free_rates(m, kf, key_idx, 6)

    element_lengths = staticmethod(HermiteScheme.element_lengths)
    num_nodes = staticmethod(HermiteScheme.num_nodes)

    has_mixed_terms = staticmethod(HermiteScheme.has_mixed_terms)

    @staticmethod
    def trajectory(state, node_times, info, kf) -> Trajectory:
        g, V, A = state
        delta = log(inverse(g[:-1]) @ g[1:])
        m1, n1 = end_data(delta, V[1:], A[1:])
        h = jnp.diff(node_times)
        coeffs = quintic_coeffs(jnp.zeros_like(delta), V[:-1], A[:-1], delta, m1, n1, h)
        pieces = None
        if kf is not None and kf.valid is not None:
            pieces = (num_valid(kf) - 1) * (h.shape[0] // (kf.n - 1))
        return Trajectory(node_times, g[:-1], coeffs, info, "min_accel-quintic", pieces)
