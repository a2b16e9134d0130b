"""The rotational half of a product metric: cubic Hermite elements on SO(3).

Under ``W = blockdiag(J, βI)`` the energy splits into ``∫ |A_ω|²_J dt`` with
``A_ω = ω̇ + J⁻¹(ω × Jω)`` (the rotation alone, a Riemannian cubic on SO(3)
under J) and ``β ∫ |p̈|² dt`` (the world position alone). This module
discretises the first exactly as :mod:`se3jax._methods.hermite` discretises SE(3):
per node a rotation ``R_k`` and a body angular velocity ``ω_k``; on each step
``R_k exp(ξ(s))`` with ξ the cubic Hermite polynomial in ℝ³ with
``ξ(0) = 0``, ``ξ̇(0) = ω_k``, ``ξ(h) = Δ = log(R_kᵀR_{k+1})``,
``ξ̇(h) = J_r(Δ)⁻¹ω_{k+1}``; 3-point Gauss–Legendre quadrature.

Node variables (6 per node): ``(δ, dω)`` with ``R ← R exp(δ)``, ``ω ← ω + dω``
(to first order: the solvers' step also transports ω, see ``retract``).
The Gauss–Newton residual at a point is ``√(w h) R Lᵀ A_ω`` (``J = L Lᵀ``,
R the rotation there: world-aligned axes, as for SE(3)).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from se3jax._methods.expmap import spline_slopes
from se3jax._methods.hermite import (
    QUAD_POINTS,
    HermiteData,
    HermiteScheme,
    gauss_legendre,
    last_node,
    past_last,
    ymap_curvature,
)
from se3jax._model.ragged import num_valid
from se3jax.lie import taylor as tl
from se3jax.lie.phi import cross, rotate, so3_exp_apply
from se3jax.lie.so3 import skew, so3_exp, so3_log, unskew

__all__ = [
    "RotationMetric",
    "SO3HermiteScheme",
    "jr_apply",
    "jr_inv_apply",
    "mixed_terms",
]

_V3 = Float[Array, "*b 3"]


def jr_apply(w: _V3, x: _V3) -> _V3:
    """``J_r(w) x``, the right Jacobian of SO(3)'s exponential (Φ's rotation block)."""
    F = tl.coefficients(jnp.sum(w * w, -1))
    wx = cross(w, x)
    return x - F[..., 1:2] * wx + F[..., 2:3] * cross(w, wx)


def jr_inv_apply(w: _V3, x: _V3) -> _V3:
    """``J_r(w)⁻¹ x``."""
    k = tl.coef_k(jnp.sum(w * w, -1))[..., None]
    wx = cross(w, x)
    return x + 0.5 * wx + k * cross(w, wx)


class RotationMetric(eqx.Module):
    """A left-invariant metric J on SO(3): the rotational block of a product metric.

    Attributes:
        J: ``(3, 3)`` symmetric positive definite (traced).
        isotropic: J is a multiple of the identity (static): then
            ``J⁻¹(ω × Jω) = 0`` and the covariant acceleration is ``ω̇``.
    """

    J: Float[Array, "3 3"]
    isotropic: bool = eqx.field(static=True, default=False)
    definite: bool | None = eqx.field(static=True, default=None)

    def matrix(self) -> Float[Array, "3 3"]:
        return self.J

    def inner(self, a: _V3, b: _V3) -> Float[Array, "*b"]:
        return jnp.einsum("...i,ij,...j->...", a, self.J.astype(a.dtype), b)

    def covariant_accel(self, w: _V3, wdot: _V3) -> _V3:
        """``ω̇ + J⁻¹(ω × Jω)`` (Euler's equations: zero on torque-free motion)."""
        if self.isotropic:
            return wdot
        J = self.J.astype(w.dtype)
        return wdot + self._solve(cross(w, jnp.einsum("ij,...j->...i", J, w)))

    def _solve(self, X):
        # J⁻¹X over the last axis, one factorisation for all points.
        J = self.J.astype(X.dtype)
        return jnp.linalg.solve(J, X.reshape(-1, 3).T).T.reshape(X.shape)

    def covariant_jerk(self, w: _V3, wdot: _V3, wddot: _V3) -> _V3:
        """``∇_ω A = Ȧ + ∇̃(ω, A)``, ``∇̃(X, Y) = ½(X × Y + J⁻¹(X × JY + Y × JX))``.

        ``Ȧ = ω̈ + J⁻¹(ω̇ × Jω + ω × Jω̇)``; for isotropic J, ``ω̈ + ½ ω × ω̇``.
        """
        if self.isotropic:
            return wddot + 0.5 * cross(w, wdot)
        J = self.J.astype(w.dtype)

        def Jx(x):
            return jnp.einsum("ij,...j->...i", J, x)

        A = self.covariant_accel(w, wdot)
        S = (
            cross(wdot, Jx(w))
            + cross(w, Jx(wdot))
            + 0.5 * (cross(w, Jx(A)) + cross(A, Jx(w)))
        )
        return wddot + 0.5 * cross(w, A) + self._solve(S)


def _rate(xi, dxi, ddxi):
    # ω = J_r(ξ)ξ̇ and ω̇ = J_r(ξ)ξ̈ + DJ_r(ξ)[ξ̇]ξ̇.
    w, dw = jax.jvp(lambda z: jr_apply(z, dxi), (xi,), (dxi,))
    return w, jr_apply(xi, ddxi) + dw


def mixed_terms(scheme, y, gy, Hy, M, h, metric: RotationMetric, powers):
    """The element gradient's derivatives in the step length and in J: ``(∂g/∂h, ∂g/∂J)``.

    Along an element of length h, ``A(s) = h⁻² Â(s/h)`` with Â a function of
    the blocks of y scaled by ``h^p`` (``powers``: 0 for Δ, 1 for angular
    velocities, 2 for their rates), so ``E = h⁻³ Ê(D_h y)`` and
    ``∂g_y/∂h = ((p − 3) g_y + H_y (p y)) / h``. In J: for ``J = αI``,
    ``A = ω̇`` does not depend on J and E is linear in it,
    ``∂g_y/∂J_ab = Σ h w (D_a ω̇_b + ω̇_a D_b)`` (D = ∂ω̇/∂y, forward mode);
    otherwise forward over reverse through ``scheme._energy_y``.

    Returns:
        ``(M^T ∂g_y/∂h, M^T ∂g_y/∂J)``: ``(n,)`` and ``(n, 9)`` (J row-major).
    """
    ny = y.shape[0]
    p = jnp.repeat(jnp.asarray(powers, h.dtype), 3)
    Gh = M.T @ ((p - 3) * gy + Hy @ (p * y)) / h
    J, iso = metric.J.astype(h.dtype), metric.isotropic
    if iso:
        A, lin = jax.linearize(lambda t: scheme._accel(t, h, metric)[0], y)
        D = jax.vmap(lin, out_axes=-1)(jnp.eye(ny, dtype=h.dtype))  # (q, 3, ny)
        wq = h * jnp.asarray(scheme.w, h.dtype)
        GJ = jnp.einsum("q,qai,qb->iab", wq, D, A)
        GJ = (GJ + jnp.swapaxes(GJ, 1, 2)).reshape(ny, 9)
    else:
        GJ = jax.jacfwd(lambda JJ: jax.grad(scheme._energy_y)(y, h, JJ, iso))(J)
        GJ = GJ.reshape(ny, 9)
    return Gh, M.T @ GJ


class SO3HermiteScheme:
    """Element functions of the SO(3) Hermite discretisation (static helper, no state).

    The same interface as :class:`se3jax._methods.hermite.HermiteScheme` (what the
    solvers and the implicit derivative call), with state ``(R, ω)``:
    ``(N, 3, 3)`` and ``(N, 3)``. Keyframes are SE(3) ``Keyframes``; their
    rotations and the angular parts of the end twists are the fixed variables.
    """

    nvar = 6  # per node: δ (3) then dω (3)
    width = 2
    default_samples = 4
    order = 2  # the energy's integrand: the second derivative (acceleration)

    def __init__(self, quad_points: int = QUAD_POINTS):
        self.x, self.w = gauss_legendre(quad_points)

    # -- state ---------------------------------------------------------------
    @staticmethod
    def retract(state, x):
        """The step: ``R exp(δ)`` and ``exp(−δ)ω + J_r(δ)(dω + δ × ω)``.

        To first order ``ω + dω`` (:meth:`retract_local`, the chart the
        derivatives are taken in); beyond it, the body velocity of the motion
        ``R(t) exp(δ(t))`` whenever ``dω = δ̇ − δ × ω``: a smooth step keeps
        poses and twists consistent, whose mismatch the acceleration would
        amplify by ``1/h`` (on fine meshes, long steps then fail).
        """
        R, w = state
        d, dw = x[:, :3], x[:, 3:]
        Rd = so3_exp(d)
        w_new = jnp.einsum("nji,nj->ni", Rd, w) + jr_apply(d, dw + cross(d, w))
        return R @ Rd, w_new

    @staticmethod
    def retract_local(state, x):
        """The chart of the element derivatives: ``R exp(δ)``, ``ω + dω``."""
        R, w = state
        return R @ so3_exp(x[..., :3]), w + x[..., 3:]

    @staticmethod
    def windows(state):
        R, w = state
        return jnp.stack([R[:-1], R[1:]], 1), jnp.stack([w[:-1], w[1:]], 1)

    @staticmethod
    def windows_vector(x):
        return jnp.concatenate([x[:-1], x[1:]], -1)

    # -- one element ---------------------------------------------------------
    @staticmethod
    def _cubic_at(y, h, s):
        # ξ, ξ̇ of the elements y = (Δ, ω₀, m₁) (..., 9), lengths h (...), at s (..., k).
        delta, w0, m1 = y[..., None, :3], y[..., None, 3:6], y[..., None, 6:]
        h_ = h[..., None, None]
        s = s[..., None]
        c2 = (3 * delta / h_ - 2 * w0 - m1) / h_
        c3 = (w0 + m1 - 2 * delta / h_) / (h_ * h_)
        return s * (w0 + s * (c2 + s * c3)), w0 + s * (2 * c2 + 3 * s * c3)

    def _points(self, y, h):
        """ξ, ξ̇, ξ̈ at the quadrature points, ``(q, 3)`` each, from ``y = (Δ, ω₀, m₁)``."""
        delta, w0, m1 = y[:3], y[3:6], y[6:]
        s = (h * jnp.asarray(self.x, h.dtype))[:, None]
        c2 = (3 * delta / h - 2 * w0 - m1) / h
        c3 = (w0 + m1 - 2 * delta / h) / (h * h)
        xi = s * (w0 + s * (c2 + s * c3))
        dxi = w0 + s * (2 * c2 + 3 * s * c3)
        ddxi = 2 * c2 + 6 * s * c3
        return xi, dxi, ddxi

    def _y(self, local):
        R, w = local
        delta = so3_log(jnp.swapaxes(R[0], -1, -2) @ R[1])
        return delta, jnp.concatenate([delta, w[0], jr_inv_apply(delta, w[1])])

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

    def residual_jacobian(self, local, d: HermiteData, metric, U):
        """Residual and its Jacobian in the node increments at x = 0 (``(3q, 12)``, ``(3q,)``).

        Chain rule through ``y = (Δ, ω₀, m₁)``: to first order
        ``Δ' = Δ + J_r(Δ)⁻¹δ₁ − J_r(−Δ)⁻¹δ₀`` and ``m₁' = J_r(Δ')⁻¹(ω₁ + dω₁)``,
        so no logarithm is differentiated; the base rotation ``R₀ exp(δ₀)``
        adds ``−R₀ ẑ`` in the δ₀ columns. Equal to forward mode through
        :meth:`element_residual` after :meth:`retract_local` (tested).
        """
        R0, w = local[0][0], local[1]
        delta, y = self._y(local)
        eye = jnp.eye(3, dtype=delta.dtype)
        P1 = jax.vmap(lambda e: jr_inv_apply(delta, e), out_axes=1)(eye)
        P0 = jax.vmap(lambda e: jr_inv_apply(-delta, e), out_axes=1)(eye)
        C = jax.jacfwd(lambda t: jr_inv_apply(t, w[1]))(delta)
        z3 = jnp.zeros((3, 3), delta.dtype)
        M = jnp.block(
            [[-P0, z3, P1, z3], [z3, eye, z3, z3], [-C @ P0, z3, C @ P1, P1]]
        )  # (9, 12)
        z, lin = jax.linearize(lambda t: self._scaled(t, d.h, metric, U), y)
        Jz = jax.vmap(lin, out_axes=-1)(jnp.eye(9, dtype=y.dtype))  # (q, 3, 9)
        J = jnp.einsum("ab,qbj->qaj", R0, Jz @ M)
        J = J.at[:, :, :3].add(-jnp.einsum("ab,qbc->qac", R0, skew(z)))
        r = rotate(R0, z)
        J, r = J.reshape(-1, 12), r.reshape(-1)
        if d.on is not None:
            J, r = d.on * J, d.on * r
        return J, r

    def _energy_y(self, y, h, J, isotropic):
        A, _ = self._accel(y, h, RotationMetric(J, isotropic=isotropic))
        wq = h * jnp.asarray(self.w, h.dtype)
        return jnp.sum(wq * jnp.einsum("qi,ij,qj->q", A, J.astype(A.dtype), A))

    def energy_hessian(self, local, d: HermiteData, metric, mixed: bool = False):
        """Energy, gradient and exact Hessian in the node increments at x = 0.

        Chain rule through the element map x → y = Y(x) = (Δ', ω₀', m₁'),
        ``Δ' = log(exp(−δ₀) exp(Δ) exp(δ₁))``, ``ω₀' = ω₀ + dω₀``,
        ``m₁' = J_r(Δ')⁻¹(ω₁ + dω₁)``:
        ``∇²e = Mᵀ ∇²F M + ∇²(∇F · Y)``, ``M = ∂Y/∂x``, F the element
        energy as a function of y (9 variables); M and the curvature of Y in
        closed form (:func:`se3jax._methods.hermite.ymap_curvature`, through
        ``DJ_r⁻¹``), so that no logarithm is differentiated. Equal to ``jax.hessian`` of
        :meth:`element_energy` after :meth:`retract_local` (tested).

        Args:
            local: ``((2, 3, 3), (2, 3))`` rotations and angular velocities.
            d: the element's data.
            metric: a :class:`RotationMetric`.
            mixed: also the gradient's derivatives in the step length and in
                J (static).

        Returns:
            ``(e, g, H)``: ``()``, ``(12,)``, ``(12, 12)``, variables
            ``(δ_k, dω_k, δ_{k+1}, dω_{k+1})``; with ``mixed`` also
            ``(∂g/∂h, ∂g/∂J)``, ``(12,)`` and ``(12, 9)`` (J row-major).
        """
        R, w = local
        h, J, iso = d.h, metric.J.astype(d.h.dtype), metric.isotropic
        delta = so3_log(jnp.swapaxes(R[0], -1, -2) @ R[1])
        eye = jnp.eye(3, dtype=h.dtype)
        # J_r(Δ)⁻¹ and J_r(−Δ)⁻¹ in one call (rows of the action: J_r⁻¹e_j).
        P1, P0 = jnp.swapaxes(
            jr_inv_apply(jnp.stack([delta, -delta])[:, None], eye[None]), -1, -2
        )
        m1, dm1 = jax.linearize(lambda t: jr_inv_apply(t, w[1]), delta)
        C = jax.vmap(dm1, out_axes=1)(eye)  # ∂m₁/∂Δ
        y = jnp.concatenate([delta, w[0], m1])
        z3 = jnp.zeros((3, 3), h.dtype)
        # ∂y/∂x at x = 0, columns (δ₀, dω₀, δ₁, dω₁): Δ' ≈ Δ + J_r(Δ)⁻¹δ₁ − J_r(−Δ)⁻¹δ₀.
        M = jnp.block([[-P0, z3, P1, z3], [z3, eye, z3, z3], [-C @ P0, z3, C @ P1, P1]])

        def F(t):
            return self._energy_y(t, h, J, iso)

        def grad_F(t):
            e, g = jax.value_and_grad(F)(t)
            return g, (e, g)

        # Value, gradient and Hessian from one reverse pass (forward over it).
        Hy, (e, gy) = jax.vmap(
            lambda u: jax.jvp(grad_F, (y,), (u,), has_aux=True)[1:],
            out_axes=(0, None),
        )(jnp.eye(9, dtype=h.dtype))
        Hx = M.T @ Hy @ M + ymap_curvature(delta, w[1], gy, P0, P1, C, jr_inv_apply)
        gx = M.T @ gy
        on = 1 if d.on is None else d.on
        if not mixed:
            return on * e, on * gx, on * Hx

        Gh, Gw = mixed_terms(self, y, gy, Hy, M, h, metric, (0, 1, 1))
        return on * e, on * gx, on * Hx, on * Gh, on * Gw

    @staticmethod
    def has_mixed_terms(metric) -> bool:
        """:meth:`energy_hessian` gives the mixed terms for every rotation metric."""
        return True

    @staticmethod
    def fixed_tangent(state, kf, dkf, key_idx):
        """Tangent of the fixed variables along ``dkf`` in node increments ``(N, 6)``.

        A keyframe rotation moving by ``dR`` moves its node by
        ``δ = vee(skew(Rᵀ dR))``; a prescribed end angular velocity by its
        tangent. Zero on the free variables.
        """
        del state
        R, dR = kf.poses[:, :3, :3], dkf.poses[:, :3, :3]
        w = unskew(jnp.swapaxes(R, -1, -2) @ dR)
        z = jnp.zeros((int(key_idx[-1]) + 1, 6), R.dtype)
        z = z.at[key_idx, :3].add(w)
        if kf.twist_start is not None:
            z = z.at[0, 3:].add(dkf.twist_start[:3])
        if kf.twist_end is not None:
            z = z.at[last_node(kf, key_idx), 3:].add(dkf.twist_end[:3])
        return z

    # -- problem set-up --------------------------------------------------------
    @staticmethod
    def initial_state(kf, m: int, key_idx):
        """The warm start: per keyframe interval the element cubic itself.

        Keyframe angular velocities are the slopes of the C² cubic spline
        of the chords ``log(R_iᵀR_{i+1})`` (clamped to the prescribed end
        velocities, natural at a free end); the nodes inside an interval lie
        on the cubic Hermite element through its two keyframes. One
        tridiagonal solve.
        """
        Rk = kf.poses[:, :3, :3]
        h = jnp.diff(kf.times)
        delta = so3_log(jnp.swapaxes(Rk[:-1], -1, -2) @ Rk[1:])
        nv = kf.n if kf.valid is None else num_valid(kf)
        # log(R_iᵀR_{i+1}) has the same coordinates in the frames of both its
        # keyframes, so the chord rates are consistent body rates at each.
        w0 = None if kf.twist_start is None else kf.twist_start[:3]
        w1 = None if kf.twist_end is None else kf.twist_end[:3]
        wk = spline_slopes(h, delta / h[:, None], w0, w1, nv)
        s = h[:, None] * (jnp.arange(m, dtype=h.dtype) / m)  # (n-1, m)
        y = jnp.concatenate([delta, wk[:-1], jr_inv_apply(delta, wk[1:])], -1)
        sub = SO3HermiteScheme._cubic_at(y, h, s)
        xi, dxi = (x.reshape(-1, 3) for x in sub)
        R = jnp.repeat(Rk[:-1], m, 0) @ so3_exp(xi)
        R = jnp.concatenate([R, Rk[-1:]])
        w = jnp.concatenate([jr_apply(xi, dxi), wk[-1:]])
        past = past_last(kf, key_idx, R.shape[0])
        if past is not None:
            R = jnp.where(past[:, None, None], kf.poses[num_valid(kf) - 1, :3, :3], R)
            w = jnp.where(past[:, None], 0, w)
        return SO3HermiteScheme.anchor((R, w), kf, key_idx)

    @staticmethod
    def anchor(state, kf, key_idx):
        R, w = state
        R = R.at[key_idx].set(kf.poses[:, :3, :3])
        if kf.twist_start is not None:
            w = w.at[0].set(kf.twist_start[:3])
        if kf.twist_end is not None:
            w = w.at[last_node(kf, key_idx)].set(kf.twist_end[:3])
        return R, w

    @staticmethod
    def free_mask(kf, num_nodes, key_idx):
        m = jnp.ones((num_nodes, 6), bool)
        m = m.at[key_idx, :3].set(False)
        past = past_last(kf, key_idx, num_nodes)
        if past is not None:
            m = m & ~past[:, None]
        if kf.twist_start is not None:
            m = m.at[0, 3:].set(False)
        if kf.twist_end is not None:
            m = m.at[last_node(kf, key_idx), 3:].set(False)
        return m

    element_lengths = staticmethod(HermiteScheme.element_lengths)
    num_nodes = staticmethod(HermiteScheme.num_nodes)

    @staticmethod
    def coefficients(state, h):
        """``(E, 4, 3)`` cubic coefficients of ξ on every step (``c₀ = 0``)."""
        R, w = state
        delta = so3_log(jnp.swapaxes(R[:-1], -1, -2) @ R[1:])
        m1 = jr_inv_apply(delta, w[1:])
        h_ = h[:, None]
        c2 = (3 * delta / h_ - 2 * w[:-1] - m1) / h_
        c3 = (w[:-1] + m1 - 2 * delta / h_) / (h_ * h_)
        return jnp.stack([jnp.zeros_like(delta), w[:-1], c2, c3], -2)
