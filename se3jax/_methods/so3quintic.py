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
import numpy as np
from jaxtyping import Array, Float

from se3jax._methods.hermite import HermiteData, HermiteScheme, last_node, past_last
from se3jax._methods.quintic import QUAD_POINTS, quintic_coeffs
from se3jax._methods.so3hermite import (
    RotationMetric,
    SO3HermiteScheme,
    _rate,
    jr_apply,
    jr_inv_apply,
)
from se3jax.lie.phi import cross, rotate, so3_exp_apply
from se3jax.lie.so3 import skew, so3_exp, so3_log

__all__ = ["SO3QuinticScheme", "so3_end_data"]


def so3_end_data(delta, w1, a1):
    """``(m, n)``: ξ̇ and ξ̈ at a step's end with ``ξ(h) = Δ``, rate ω₁ and its rate ω̇₁."""
    m = jr_inv_apply(delta, w1)
    _, djr_mm = jax.jvp(lambda t: jr_apply(t, m), (delta,), (m,))
    return m, jr_inv_apply(delta, a1 - djr_mm)


class SO3QuinticScheme:
    """Element functions of the SO(3) quintic discretisation (static helper, no state).

    The interface of :class:`se3jax._methods.so3hermite.SO3HermiteScheme`, with
    state ``(R, ω, ω̇)``: ``(N, 3, 3)``, ``(N, 3)``, ``(N, 3)``.
    """

    nvar = 9  # per node: δ (3), dω (3), dω̇ (3)
    width = 2
    default_samples = 2

    def __init__(self, quad_points: int = QUAD_POINTS):
        x, w = np.polynomial.legendre.leggauss(quad_points)
        self.x = 0.5 * (x + 1)
        self.w = 0.5 * w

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

    def _accel(self, y, h, metric: RotationMetric):
        xi, dxi, ddxi = self._points(y, h)
        return metric.covariant_accel(*_rate(xi, dxi, ddxi)), xi

    def element_energy(self, local, d: HermiteData, metric) -> Float[Array, ""]:
        _, y = self._y(local)
        A, _ = self._accel(y, d.h, metric)
        e = jnp.sum(d.h * jnp.asarray(self.w, d.h.dtype) * metric.inner(A, A))
        return e if d.on is None else d.on * e

    def _scaled(self, y, h, metric, U):
        # z_q = √(w_q h) exp(ξ_q) Uᵀ A_q: the residual before the base rotation.
        A, xi = self._accel(y, h, metric)
        r = so3_exp_apply(xi, jnp.einsum("ji,qj->qi", U, A))
        return jnp.sqrt(h * jnp.asarray(self.w, h.dtype))[:, None] * r

    def element_residual(self, local, d: HermiteData, metric, U) -> Float[Array, " m"]:
        _, y = self._y(local)
        r = rotate(local[0][0], self._scaled(y, d.h, metric, U)).reshape(-1)
        return r if d.on is None else d.on * r

    def _element_map(self, local):
        """y, and the first-order map x → y ``(15, 18)`` with its pieces.

        ``Δ' ≈ Δ + J_r(Δ)⁻¹δ₁ − J_r(−Δ)⁻¹δ₀``; ``(m, n) = Ψ(Δ', ω₁', ω̇₁')``
        (:func:`so3_end_data`) by forward mode along (Δ, ω₁), and
        ``∂n/∂ω̇₁ = J_r(Δ)⁻¹``.

        Returns:
            ``(delta, y, M, Ju, u, P0, P1, dpsi)``: ``Ju`` maps x to Ψ's
            arguments ``u = (Δ', ω₁', ω̇₁')`` (9, 18), ``dpsi = ∂Ψ/∂u`` (6, 9).
        """
        R, w, a = local
        delta = so3_log(jnp.swapaxes(R[0], -1, -2) @ R[1])
        dt = delta.dtype
        eye = jnp.eye(3, dtype=dt)
        P1, P0 = jnp.swapaxes(
            jr_inv_apply(jnp.stack([delta, -delta])[:, None], eye[None]), -1, -2
        )
        u = jnp.concatenate([delta, w[1], a[1]])
        mn, dpsi = jax.vmap(lambda t: jax.jvp(_psi, (u,), (t,)), out_axes=(None, -1))(
            jnp.eye(9, 6, dtype=dt).T
        )  # (6,), (6, 6): columns (Δ, ω₁)
        dpsi = jnp.concatenate(
            [dpsi, jnp.concatenate([jnp.zeros((3, 3), dt), P1])], 1
        )  # (6, 9)
        z3 = jnp.zeros((3, 3), dt)
        Ju = jnp.block(
            [
                [-P0, z3, z3, P1, z3, z3],
                [z3, z3, z3, z3, eye, z3],
                [z3, z3, z3, z3, z3, eye],
            ]
        )  # (9, 18)
        M = jnp.concatenate(
            [
                Ju[:3],
                jnp.block([[z3, eye, z3, z3, z3, z3], [z3, z3, eye, z3, z3, z3]]),
                dpsi @ Ju,
            ]
        )  # (15, 18)
        y = jnp.concatenate([delta, w[0], a[0], mn])
        return delta, y, M, Ju, u, P0, P1, dpsi

    def residual_jacobian(self, local, d: HermiteData, metric, U):
        """Residual and its Jacobian in the node increments at x = 0 (``(3q, 18)``, ``(3q,)``).

        Chain rule through y = (Δ, ω₀, ω̇₀, m, n) (:meth:`_element_map`), so
        no logarithm is differentiated; the base rotation ``R₀ exp(δ₀)`` adds
        ``−R₀ ẑ`` in the δ₀ columns. Equal to forward mode through
        :meth:`element_residual` after :meth:`retract_local` (tested).
        """
        R0 = local[0][0]
        _, y, M, *_ = self._element_map(local)
        z, lin = jax.linearize(lambda t: self._scaled(t, d.h, metric, U), y)
        Jz = jax.vmap(lin, out_axes=-1)(jnp.eye(15, dtype=y.dtype))  # (q, 3, 15)
        J = jnp.einsum("ab,qbj->qaj", R0, Jz @ M)
        J = J.at[:, :, :3].add(-jnp.einsum("ab,qbc->qac", R0, skew(z)))
        r = rotate(R0, z)
        J, r = J.reshape(-1, 18), r.reshape(-1)
        if d.on is not None:
            J, r = d.on * J, d.on * r
        return J, r

    def _energy_y(self, y, h, J, isotropic):
        A, _ = self._accel(y, h, RotationMetric(J, isotropic=isotropic))
        wq = h * jnp.asarray(self.w, h.dtype)
        return jnp.sum(wq * jnp.einsum("qi,ij,qj->q", A, J.astype(A.dtype), A))

    def energy_hessian(self, local, d: HermiteData, metric, mixed: bool = False):
        """Energy, gradient and exact Hessian in the node increments at x = 0.

        ``∇²e = Mᵀ ∇²F M + ∇²(∇F · Y)`` through the element map x → y = Y(x)
        (:meth:`_element_map`), F the element energy in y (15 variables, one
        forward-over-reverse pass). Y is curved through
        ``Δ' = log(exp(−δ₀) exp(Δ) exp(δ₁))`` (closed form, contracted with
        ``q = ∂(∇F · Y)/∂Δ'``) and through ``(m, n) = Ψ(Δ', ω₁, ω̇₁)``
        (forward over forward, 9 variables). Equal to ``jax.hessian`` of
        :meth:`element_energy` after :meth:`retract_local` (tested).

        Returns:
            ``(e, g, H)``: ``()``, ``(18,)``, ``(18, 18)``, variables
            ``(δ_k, dω_k, dω̇_k, δ_{k+1}, dω_{k+1}, dω̇_{k+1})``; with ``mixed``
            also ``(∂g/∂h, ∂g/∂J)``, ``(18,)`` and ``(18, 9)`` (J row-major).
        """
        h, J, iso = d.h, metric.J.astype(d.h.dtype), metric.isotropic
        delta, y, M, Ju, u, P0, P1, dpsi = self._element_map(local)
        eye = jnp.eye(3, dtype=h.dtype)

        def grad_F(t):
            e, g = jax.value_and_grad(self._energy_y)(t, h, J, iso)
            return g, (e, g)

        Hy, (e, gy) = jax.vmap(
            lambda v: jax.jvp(grad_F, (y,), (v,), has_aux=True)[1:],
            out_axes=(0, None),
        )(jnp.eye(15, dtype=h.dtype))
        g_mn = gy[9:]
        q = gy[:3] + dpsi[:, :3].T @ g_mn  # ∂(∇F · Y)/∂Δ'
        H_psi = jax.jacfwd(jax.jacfwd(lambda u: g_mn @ _psi(u)))(u)
        Kp, Km = jax.vmap(lambda t: jax.jacfwd(lambda s: jr_inv_apply(s, eye) @ q)(t))(
            jnp.stack([delta, -delta])
        )
        B1, B0, Mx = (Kp @ P1).T, -(Km @ P0).T, Km @ P1
        Hd = jnp.block([[0.5 * (B0 + B0.T), Mx], [Mx.T, 0.5 * (B1 + B1.T)]])
        idx = np.r_[0:3, 9:12]
        Hx = M.T @ Hy @ M + Ju.T @ H_psi @ Ju
        Hx = Hx.at[np.ix_(idx, idx)].add(Hd)
        gx = M.T @ gy
        on = 1 if d.on is None else d.on
        if not mixed:
            return on * e, on * gx, on * Hx
        # ∂g/∂h: A(s) = h⁻² Â(s/h) with Â a function of (Δ, hω₀, h²ω̇₀, hm, h²n),
        # so E = h⁻³ Ê(D_h y) and ∂g_y/∂h = ((p − 3) g_y + H_y (p y)) / h with
        # p the powers of h (0, 1, 2, 1, 2 per block).
        p = jnp.repeat(jnp.asarray([0.0, 1, 2, 1, 2], h.dtype), 3)
        Gh = M.T @ ((p - 3) * gy + Hy @ (p * y)) / h
        if iso:
            # A = ω̇ does not depend on J and E is linear in it (as the cubic's).
            A, lin = jax.linearize(lambda t: self._accel(t, h, metric)[0], y)
            D = jax.vmap(lin, out_axes=-1)(jnp.eye(15, dtype=h.dtype))  # (q, 3, 15)
            wq = h * jnp.asarray(self.w, h.dtype)
            GJ = jnp.einsum("q,qai,qb->iab", wq, D, A)
            GJ = (GJ + jnp.swapaxes(GJ, 1, 2)).reshape(15, 9)
        else:
            GJ = jax.jacfwd(lambda JJ: jax.grad(self._energy_y)(y, h, JJ, iso))(J)
            GJ = GJ.reshape(15, 9)
        return on * e, on * gx, on * Hx, on * Gh, on * (M.T @ GJ)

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
        rate = jnp.ones((num_nodes, 3), bool)
        past = past_last(kf, key_idx, num_nodes)
        if past is not None:
            rate = rate & ~past[:, None]
        return jnp.concatenate([m, rate], 1)

    element_lengths = staticmethod(HermiteScheme.element_lengths)
    num_nodes = staticmethod(HermiteScheme.num_nodes)

    @staticmethod
    def coefficients(state, h):
        """``(E, 6, 3)`` quintic coefficients of ξ on every step (``c₀ = 0``)."""
        R, w, a = state
        delta = so3_log(jnp.swapaxes(R[:-1], -1, -2) @ R[1:])
        m1, n1 = so3_end_data(delta, w[1:], a[1:])
        return quintic_coeffs(jnp.zeros_like(delta), w[:-1], a[:-1], delta, m1, n1, h)


def _psi(u):
    # Ψ(Δ, ω₁, ω̇₁) = (m, n), flattened (9,) → (6,).
    return jnp.concatenate(so3_end_data(u[:3], u[3:6], u[6:]))


def _node_times(kf, m):
    from se3jax._methods.minaccel import node_times

    return node_times(kf.times, m)
