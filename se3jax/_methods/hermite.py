"""Lie-group cubic Hermite elements (``scheme="hermite"``, fourth order).

Each node k carries a pose ``g_k`` and a body twist ``V_k``. On the step from
node k to k+1 (length h) the curve is ``g_k exp(ξ(s))``, ξ the cubic Hermite
polynomial with ``ξ(0) = 0``, ``ξ̇(0) = V_k``, ``ξ(h) = Δ = log(g_k⁻¹g_{k+1})``
and ``ξ̇(h) = Φ(Δ)⁻¹V_{k+1}``, so the body twist is exactly ``V_k`` and
``V_{k+1}`` at the ends: the curve is C¹ and *is* the continuous trajectory.
The energy of the step is 3-point Gauss–Legendre quadrature of ``⟨A, A⟩_W``
(``QUAD_POINTS``).

For Gauss–Newton the residual at each quadrature point is
``√(w h/2) · blockdiag(R, R) · Uᵀ A`` (``W = U Uᵀ``, R the rotation of the
pose there): its squared norm is the energy density, and rotating it into
world-aligned axes keeps ``JᵀJ`` from over-counting rotational curvature
(body-axis residuals make Gauss–Newton converge linearly at rate ≈ 0.9).

Node variables (12 per node): ``(δ, dV)`` with ``g ← g exp(δ)``, ``V ← V + dV``
(to first order: the solvers' step also transports V, see ``retract``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from se3jax._methods.expmap import hermite_coeffs
from se3jax._methods.pointjac import point_jacobian
from se3jax._model.metrics import Klein, Metric, ParkBrockett
from se3jax._model.ragged import num_valid
from se3jax._model.trajectory import Trajectory
from se3jax.lie.phi import (
    cross,
    dexp_apply,
    dexp_inv_apply,
    rotate,
    so3_exp_apply,
    twist_and_rate,
)
from se3jax.lie.se3 import exp, inverse, log
from se3jax.lie.so3 import skew

__all__ = ["HermiteScheme"]

# Gauss–Legendre points per step. Three integrate degree 5 exactly, so the
# energy's quadrature error is O(h⁶) against the elements' O(h⁴) pose error
# (a fourth point does not change the solution's error), and the
# linearisation, which is per point, costs a quarter less than with four.
# Two are not enough: they under-integrate the acceleration's nonlinear
# terms, and with 12 residuals per step, as many as a node's free variables,
# the discrete minimum drops below the true one (three give 18 residuals).
QUAD_POINTS = 3


def finish_rows(J, r, z, R0, w, on):
    """The element residual's rows from the points': base rotation, weights, ragged flag.

    ``J`` ``(q, 6, n)`` and ``r`` ``(q, 6)`` at the points, ``z`` ``(q, 2, 3)``
    the halves ``e^â u`` before the base rotation R₀, ``w`` ``(q,)`` the
    square-root weights; returns ``((6q, n), (6q,))``.
    """
    # ∂/∂w₀ of R₀(z + w₀ × z) is −R₀ ẑ, for each half of the residual.
    rz = -jnp.sum(R0[:, :, None] * skew(z)[..., None, :, :], -2).reshape(-1, 6, 3)
    J = J.at[:, :, :3].add(rz)
    w = w[:, None, None]
    J, r = (w * J).reshape(-1, J.shape[-1]), (w[..., 0] * r).reshape(-1)
    if on is not None:
        J, r = on * J, on * r
    return J, r


def forward_hessian(f, x0):
    """``(f(x₀), ∇f(x₀), ∇²f(x₀))`` of a scalar f by forward over forward mode, one trace.

    The gradient's tangents carry the value as their (unbatched) primal, so
    f is traced once, not a second time for the value.
    """
    basis = jnp.eye(x0.shape[0], dtype=x0.dtype)

    def value_and_grad(x):
        e, g = jax.vmap(lambda v: jax.jvp(f, (x,), (v,)))(basis)
        return g, (g, e[0])

    H, (g, e) = jax.jacfwd(value_and_grad, has_aux=True)(x0)
    return e, g, H


def gauss_legendre(points: int):
    """``(x, w)``: Gauss–Legendre nodes and weights on [0, 1] (numpy, static)."""
    x, w = np.polynomial.legendre.leggauss(points)
    return 0.5 * (x + 1), 0.5 * w


def _t(R):
    return jnp.swapaxes(R, -1, -2)


class HermiteData(NamedTuple):
    """Per-element data: step length, and for ragged members 1 on valid steps, 0 on padding."""

    h: Float[Array, " E"]
    on: Float[Array, " E"] | None = None


def last_node(kf, key_idx):
    """Node of the last valid keyframe (static -1 without a mask)."""
    return -1 if kf.valid is None else jnp.asarray(key_idx)[num_valid(kf) - 1]


def past_last(kf, key_idx, num_nodes):
    """True on the padded nodes of a ragged member (None without a mask)."""
    if kf.valid is None:
        return None
    return jnp.arange(num_nodes) > last_node(kf, key_idx)


def with_free_rates(mask, kf, key_idx, d: int):
    """``mask`` ``(N, k)`` with d more columns: free at every node but a ragged member's padding.

    The columns of a rate every node carries and no boundary condition fixes.
    """
    N = mask.shape[0]
    rate = jnp.ones((N, d), bool)
    past = past_last(kf, key_idx, N)
    if past is not None:
        rate = rate & ~past[:, None]
    return jnp.concatenate([mask, rate], 1)


def _element_map(g, V):
    """The element map x → y = (Δ', V₀', m₁') at x = 0 and its first-order pieces.

    ``Δ' = log(exp(−δ₀) g₀⁻¹g₁ exp(δ₁)) ≈ Δ + Φ(Δ)⁻¹δ₁ − Φ(−Δ)⁻¹δ₀``,
    ``V₀' = V₀ + dV₀``, ``m₁' = Φ(Δ')⁻¹(V₁ + dV₁)``.

    Returns:
        ``(Δ, m₁, Φ(−Δ)⁻¹, Φ(Δ)⁻¹, ∂m₁/∂Δ)``: ``(6,)``, ``(6,)`` and 6x6 each.
    """
    delta = log(inverse(g[0]) @ g[1])
    eye = jnp.eye(6, dtype=delta.dtype)
    # Φ(Δ)⁻¹ and Φ(−Δ)⁻¹ in one call (rows of the action: Φ⁻¹e_j).
    P1, P0 = jnp.swapaxes(
        dexp_inv_apply(jnp.stack([delta, -delta])[:, None], eye[None]), -1, -2
    )
    m1, C = jax.linearize(lambda t: dexp_inv_apply(t, V[1]), delta)
    return delta, m1, P0, P1, jax.vmap(C, out_axes=1)(eye)


def ymap_curvature(delta, V1, gy, P0, P1, C, inv_apply=dexp_inv_apply):
    """``∇²(gy · y(x))`` at x = 0 for the element map x → y = (Δ', V₀', m₁'), closed form.

    ``Δ' = log(exp(−δ₀) exp(Δ) exp(δ₁))`` and ``m₁' = Φ(Δ')⁻¹(V₁ + dV₁)``
    (V₀' is linear). Along ``δ₁ = t u`` the right-trivialised velocity is u,
    so ``Δ̇' = Φ(Δ')⁻¹u`` and ``Δ̈' = DΦ⁻¹(Δ)[Φ(Δ)⁻¹u] u``; along
    ``δ₀ = t u``, ``Δ̇' = −Φ(−Δ')⁻¹u`` and ``Δ̈' = −DΦ⁻¹(−Δ)[Φ(−Δ)⁻¹u] u``;
    the mixed derivative along δ₀ = u, δ₁ = w is ``DΦ⁻¹(−Δ)[Φ(Δ)⁻¹w] u``
    (DΦ⁻¹(t)[a]: the derivative of Φ(·)⁻¹ at t along a). Each is contracted
    with ``q = ∂(gy · y)/∂Δ'`` through ``K(t, q) = ∂(Φ(t)⁻ᵀq)/∂t`` at t = ±Δ (6x6), and
    polarised where both directions act on the same node, so that no matrix
    log or exp is differentiated twice.

    The same on SO(3) (d = 3, ``inv_apply`` the action of ``J_r⁻¹``): the
    formulas hold for any Lie group's right-Jacobian inverse.

    Args:
        delta: ``(d,)`` Δ = log(g_k⁻¹ g_{k+1}), d = 6 (or 3 on SO(3)).
        V1: ``(d,)`` twist of node k+1.
        gy: ``(3d,)`` gradient in y = (Δ, V₀, m₁).
        P0, P1: ``Φ(−Δ)⁻¹``, ``Φ(Δ)⁻¹`` (d x d).
        C: ``∂m₁/∂Δ`` (d x d), m₁ = Φ(Δ)⁻¹V₁.
        inv_apply: ``inv_apply(t, v) = Φ(t)⁻¹v``, broadcasting.

    Returns:
        ``(4d, 4d)``, variables ``(δ_k, dV_k, δ_{k+1}, dV_{k+1})``.
    """
    d = delta.shape[-1]
    eye = jnp.eye(d, dtype=delta.dtype)

    def K(t, v):  # ∂(Φ(t)⁻ᵀv)/∂t (rows of inv_apply(t, I): Φ(t)⁻¹e_j)
        return jax.jacfwd(lambda s: inv_apply(s, eye) @ v)(t)

    g_d, g_m = gy[:d], gy[2 * d :]
    q = g_d + C.T @ g_m  # ∂(gy · y)/∂Δ'
    # The three contractions K(Δ, q), K(−Δ, q), K(Δ, g_m) as one batched call.
    Kp, Km, Kg = jax.vmap(K)(jnp.stack([delta, -delta, delta]), jnp.stack([q, q, g_m]))
    B1 = (Kp @ P1).T
    B0 = -(Km @ P0).T
    Mx = Km @ P1  # rows δ₀, columns δ₁
    Jd = jnp.concatenate([-P0, P1], 1)  # ∂Δ'/∂(δ₀, δ₁)
    H_psi = jax.hessian(lambda t: g_m @ inv_apply(t, V1))(delta)
    Hd = Jd.T @ H_psi @ Jd + jnp.block(
        [[0.5 * (B0 + B0.T), Mx], [Mx.T, 0.5 * (B1 + B1.T)]]
    )
    Cv = Kg @ Jd  # rows dV₁, columns (δ₀, δ₁)
    H = jnp.zeros((4 * d, 4 * d), Hd.dtype)
    idx = np.r_[0:d, 2 * d : 3 * d]
    H = H.at[np.ix_(idx, idx)].set(Hd)
    H = H.at[3 * d :, idx].set(Cv)
    return H.at[idx, 3 * d :].set(Cv.T)


def hermite_basis(scheme, blocks: int, h):
    """``(3, q, J)``: d(order-k derivative of ξ at point q) / d(block j of y), J = ``blocks``.

    ``scheme._points(y, h)`` is linear in y (J blocks); its coefficients are
    scalars, the same for every component.
    """
    ones = jnp.ones((blocks, 1), h.dtype)
    return jax.jacfwd(lambda c: jnp.stack(scheme._points(tuple(c), h))[..., 0])(ones)[
        ..., 0
    ]


def point_terms(metric: Metric, W, z, mixed: bool):
    """``f(z) = ⟨A, A⟩_W`` at one point ``z = (ξ, ξ̇, ξ̈)`` (18,): A, ∇f, ∇²f and ∂A/∂z.

    ``A = Φ(ξ)ξ̈ + c(ξ, ξ̇)`` is affine in ξ̈, so ``∇²f`` needs forward-over-
    reverse derivatives only along the 12 directions (ξ, ξ̇) (in one trace);
    its ξ̈ξ̈ block is ``2 ΦᵀWΦ``. ``∂A/∂z`` (6, 18) only with ``mixed``, else None.
    """
    dtype = z.dtype

    def accel(z):
        return metric.covariant_accel(*twist_and_rate(z[:6], z[6:12], z[12:]))

    def f(z):
        A = accel(z)
        return A @ W @ A, A

    def grad_f(z):
        g, A = jax.grad(f, has_aux=True)(z)
        return g, (g, A)

    rows, (g, A) = jax.vmap(
        lambda u: jax.jvp(grad_f, (z,), (u,), has_aux=True)[1:],
        out_axes=(0, None),
    )(jnp.eye(18, 12, dtype=dtype).T)
    Phi = jnp.swapaxes(dexp_apply(z[:6], jnp.eye(6, dtype=dtype)), 0, 1)
    cc = 2 * Phi.T @ W @ Phi
    Hf = jnp.concatenate([rows, jnp.concatenate([rows[:, 12:].T, cc], 1)], 0)
    JA = jax.jacfwd(accel)(z) if mixed else None
    return A, g, Hf, JA


def element_terms_y(scheme, y, h, metric: Metric, mixed: bool = False):
    """Energy, gradient and Hessian of one Hermite-type element in its coordinates y.

    The element's ξ, ξ̇, ξ̈ at the quadrature points are linear in
    ``y`` (J blocks of 6: ``scheme._points``, ``scheme._basis``), so
    ``∇_y e = Σ_q w_q b_qᵀ ∇f_q`` and ``∇²_y e = Σ_q w_q b_qᵀ ∇²f_q b_q``
    (:func:`point_terms`), w_q = h w⁰_q.

    Args:
        scheme: the cubic or quintic scheme (``_points``, ``_basis``, ``w``).
        y: ``(J, 6)``.
        h: the step length.
        metric: the metric W.
        mixed: also the gradient's derivatives in h and in the metric's
            parameters (``ParkBrockett`` or ``Klein``: their acceleration
            does not depend on W).

    Returns:
        ``(e, gy, Hy, mixed_y)``: ``()``, ``(6J,)``, ``(6J, 6J)``, and with
        ``mixed`` ``(∂gy/∂h, ∂gy/∂θ)`` ``(6J,)``, ``(6J, P)`` (θ the metric's
        parameters in leaf order), else None.

    Raises:
        ValueError: ``mixed`` for a metric other than ParkBrockett or Klein.
    """
    nb = y.shape[0]
    W = metric.matrix().astype(h.dtype)
    W = 0.5 * (W + W.T)  # the energy sees only W's symmetric part
    xi, dxi, ddxi = scheme._points(tuple(y), h)
    A, gq, Hq, JA = jax.vmap(
        lambda a, b, c: point_terms(metric, W, jnp.concatenate([a, b, c]), mixed)
    )(xi, dxi, ddxi)  # (q, 6), (q, 18), (q, 18, 18), (q, 6, 18)
    wq = h * jnp.asarray(scheme.w, h.dtype)
    e = jnp.sum(wq * metric.inner(A, A))
    bq = jnp.transpose(scheme._basis(h), (1, 0, 2))  # (q, k, j)

    def to_y(w, b, v):  # Σ_q w_q b_qᵀ v_q: a point gradient (q, 18) → y (6J,)
        return jnp.einsum("q,qkj,qki->ji", w, b, v.reshape(-1, 3, 6)).reshape(-1)

    gy = to_y(wq, bq, gq)
    Hy = jnp.einsum(
        "q,qkj,qlm,qkalb->jamb", wq, bq, bq, Hq.reshape(-1, 3, 6, 3, 6)
    ).reshape(6 * nb, 6 * nb)
    if not mixed:
        return e, gy, Hy, None
    # ∂g/∂h: the weights (w_q = h w⁰_q), the basis and through it the
    # points z_q = b_q(h) y move with h; y does not.
    dbq = jnp.transpose(jax.jvp(scheme._basis, (h,), (jnp.ones_like(h),))[1], (1, 0, 2))
    dz = jnp.einsum("qkj,ji->qki", dbq, y).reshape(-1, 18)
    dgy_h = (
        to_y(jnp.asarray(scheme.w, h.dtype), bq, gq)
        + to_y(wq, dbq, gq)
        + to_y(wq, bq, jnp.einsum("qab,qb->qa", Hq, dz))
    )
    # ∂g/∂θ: g_q = 2 J_Aᵀ W A with A independent of W (Park–Brockett, Klein).
    if isinstance(metric, ParkBrockett):
        dgq = [
            2 * jnp.einsum("qai,qa->qi", JA[:, :3], A[:, :3]),  # ∂/∂α
            2 * jnp.einsum("qai,qa->qi", JA[:, 3:], A[:, 3:]),  # ∂/∂β
        ]
    elif isinstance(metric, Klein):
        dgq = []
    else:
        raise ValueError(
            "energy_hessian(mixed=True): the metric derivative is in closed form "
            f"for ParkBrockett and Klein only, got {type(metric).__name__}"
        )
    Gw_y = (
        jnp.stack([to_y(wq, bq, v) for v in dgq], -1)
        if dgq
        else jnp.zeros((6 * nb, 0), h.dtype)
    )
    return e, gy, Hy, (dgy_h, Gw_y)


class HermiteScheme:
    """Element functions of the Hermite discretisation (static helper, no state)."""

    nvar = 12  # per node: δ (6) then dV (6)
    width = 2  # an element couples nodes k and k+1
    default_samples = 4
    order = 2  # the energy's integrand: the second derivative (acceleration)

    def __init__(self, quad_points: int = QUAD_POINTS):
        self.x, self.w = gauss_legendre(quad_points)

    # -- state ---------------------------------------------------------------
    @staticmethod
    def retract(state, x):
        """The step: ``g exp(δ)`` and ``Ad_{exp(−δ)}V + Φ(δ)(dV + ad_δ V)``.

        To first order ``V + dV`` (:meth:`retract_local`, the chart the
        derivatives are taken in); beyond it, the body twist of the motion
        ``g(t) exp(δ(t))`` whenever ``dV = δ̇ − ad_δ V``: a smooth step keeps
        poses and twists consistent, whose mismatch the acceleration would
        amplify by ``1/h`` (on fine meshes, long steps then fail).
        """
        g, V = state
        delta, dV = x[:, :6], x[:, 6:]
        T = exp(delta)
        R, p = T[:, :3, :3], T[:, :3, 3]
        w, v = V[:, :3], V[:, 3:]
        a, b = delta[:, :3], delta[:, 3:]
        moved = jnp.concatenate(  # Ad_{exp(−δ)} V
            [rotate(_t(R), w), rotate(_t(R), v - cross(p, w))], -1
        )
        ad = jnp.concatenate([cross(a, w), cross(a, v) + cross(b, w)], -1)
        return g @ T, moved + dexp_apply(delta, dV + ad)

    @staticmethod
    def retract_local(state, x):
        """The chart of the element derivatives: ``g exp(δ)``, ``V + dV``."""
        g, V = state
        return g @ exp(x[..., :6]), V + x[..., 6:]

    @staticmethod
    def windows(state):
        """Per-element local states: ((g_k, V_k), (g_{k+1}, V_{k+1}))."""
        g, V = state
        return jnp.stack([g[:-1], g[1:]], 1), jnp.stack([V[:-1], V[1:]], 1)

    # -- one element ---------------------------------------------------------
    def _points(self, y, h):
        """ξ, ξ̇, ξ̈ of the element's cubic at the quadrature points, ``(q, k)`` each.

        Linear in ``y = (Δ, V₀, m₁)``; works for any trailing size k.
        """
        delta, V0, m1 = y
        c = hermite_coeffs(jnp.zeros_like(delta), delta, V0, m1, h)
        s = (h * jnp.asarray(self.x, h.dtype))[:, None]
        xi = c[0] + s * (c[1] + s * (c[2] + s * c[3]))
        dxi = c[1] + s * (2 * c[2] + 3 * s * c[3])
        ddxi = 2 * c[2] + 6 * s * c[3]
        return xi, dxi, ddxi

    def _basis(self, h):
        """``(3, q, 3)``: d(order-k derivative at point q) / d(block j of (Δ, V₀, m₁))."""
        return hermite_basis(self, 3, h)

    def _accel(self, delta, V0, V1, h, metric: Metric):
        """Covariant acceleration and exp-map coordinates at the quadrature points.

        ``delta = log(g_k⁻¹g_{k+1})``; all Φ actions matrix-free (``se3jax.lie.phi``).
        """
        xi, dxi, ddxi = self._points((delta, V0, dexp_inv_apply(delta, V1)), h)
        Vq, Vdq = twist_and_rate(xi, dxi, ddxi)
        return metric.covariant_accel(Vq, Vdq), xi

    def _residual(self, A, rot, d: HermiteData, U):
        # √(w h) · blockdiag(R, R) Uᵀ A, R the world rotation at each point.
        r = jnp.einsum("ji,qj->qi", U, A)  # Uᵀ A
        r = jnp.concatenate([rot(r[:, :3]), rot(r[:, 3:])], -1)
        w = jnp.sqrt(d.h * jnp.asarray(self.w, d.h.dtype))[:, None]
        r = (w * r).reshape(-1)
        return r if d.on is None else d.on * r

    def element_energy(self, local, d: HermiteData, metric: Metric) -> Float[Array, ""]:
        g, V = local
        h = d.h
        A, _ = self._accel(log(inverse(g[0]) @ g[1]), V[0], V[1], h, metric)
        w = h * jnp.asarray(self.w, h.dtype)
        e = jnp.sum(w * metric.inner(A, A))
        return e if d.on is None else d.on * e

    def element_residual(
        self, local, d: HermiteData, metric: Metric, U
    ) -> Float[Array, " m"]:
        g, V = local
        A, xi = self._accel(log(inverse(g[0]) @ g[1]), V[0], V[1], d.h, metric)
        R0 = g[0, :3, :3]
        return self._residual(
            A, lambda y: rotate(R0, so3_exp_apply(xi[:, :3], y)), d, U
        )

    def residual_jacobian(self, local, d: HermiteData, metric: Metric, U):
        """Residual and its Jacobian in the node increments x, at x = 0.

        What Gauss–Newton needs, by the chain rule through the element's
        structure rather than forward mode through everything (24 tangents at
        every point): x → y = (Δ, V₀, m₁) is an 18 x 24 map per element with
        six nonzero 6x6 blocks, from closed forms
        (``log(exp(−δ₀) T exp(δ₁)) ≈ Δ + Φ(Δ)⁻¹δ₁ − Φ(−Δ)⁻¹δ₀``, and
        ``m₁ = Φ(Δ)⁻¹V₁``); y → (ξ, ξ̇, ξ̈) at each point is the Hermite basis
        (scalars); and the point residual's Jacobian in (ξ, ξ̇, ξ̈) is closed
        form (:func:`se3jax._methods.pointjac.point_jacobian`). The rotation
        ``R₀ exp(δ̂₀)`` of the residual adds ``−R₀ ẑ`` in the δ₀ rotation
        columns.

        Args:
            local: ``((2, 4, 4), (2, 6))`` poses and twists of nodes k, k+1.
            d: the element's data (step length, ragged flag).
            metric: the metric W.
            U: ``(6, 6)`` with ``W = U Uᵀ``.

        Returns:
            ``(J, r)``: ``(6q, 24)`` and ``(6q,)``, q quadrature points, columns
            ordered ``(δ_k, dV_k, δ_{k+1}, dV_{k+1})``; r equals
            :meth:`element_residual`.
        """
        g, V = local
        h = d.h
        delta, m1, P0, P1, C = _element_map(g, V)
        R0 = g[0, :3, :3]
        xi, dxi, ddxi = self._points((delta, V[0], m1), h)
        basis = self._basis(h)
        r, z, Jp = jax.vmap(lambda a, b, c: point_jacobian(a, b, c, metric, U, R0))(
            xi, dxi, ddxi
        )  # (q, 6), (q, 2, 3), (q, 3, 6, 6)
        # (Broadcast products, not einsum: tiny batched dots are slow on CPU.)
        bq = jnp.transpose(basis, (1, 0, 2))[:, :, None, :, None]  # (q, k, 1, j, 1)
        Jy = jnp.sum(bq * Jp[:, :, :, None, :], 1).reshape(-1, 18)
        Jd, Jv, Jm = Jy[:, :6], Jy[:, 6:12], Jy[:, 12:]
        K = Jd + Jm @ C
        J = jnp.concatenate([-(K @ P0), Jv, K @ P1, Jm @ P1], 1).reshape(-1, 6, 24)
        return finish_rows(
            J, r, z, R0, jnp.sqrt(h * jnp.asarray(self.w, h.dtype)), d.on
        )

    def energy_hessian(
        self, local, d: HermiteData, metric: Metric, mixed: bool = False
    ):
        """Energy, gradient and exact Hessian in the node increments x, at x = 0.

        Equal to ``jax.hessian`` of :meth:`element_energy` after
        ``retract_local`` (tested), at a fraction of the cost, by the chain
        rule through the element's structure: x → y = (Δ, V₀, m₁) (first and
        second order in closed form, :func:`ymap_curvature`; no matrix log
        is differentiated), y → z = (ξ, ξ̇, ξ̈) at each
        point (the Hermite basis, scalars), and the point density
        ``f(z) = ⟨A, A⟩_W``. Since ``A = Φ(ξ)ξ̈ + c(ξ, ξ̇)`` is affine in ξ̈,
        ``∇²f`` needs forward-over-reverse derivatives only along the 12
        directions (ξ, ξ̇); its ξ̈ξ̈ block is ``2 ΦᵀWΦ``.

        Args:
            local: ``((2, 4, 4), (2, 6))`` poses and twists of nodes k, k+1.
            d: the element's data (step length, ragged flag).
            metric: the metric W.

            mixed: also return the gradient's derivatives in the step length
            and in the metric's parameters (static; ``ParkBrockett`` or
            ``Klein`` only, whose acceleration does not depend on W).

        Returns:
            ``(e, g, H)``: ``()``, ``(24,)``, ``(24, 24)``, variables ordered
            ``(δ_k, dV_k, δ_{k+1}, dV_{k+1})``; with ``mixed`` also
            ``(∂g/∂h, ∂g/∂θ)``, ``(24,)`` and ``(24, P)``, θ the metric's
            parameters in leaf order (``(α, β)``; none for Klein).
        """
        g, V = local
        h = d.h
        delta, m1, P0, P1, C = _element_map(g, V)
        eye = jnp.eye(6, dtype=h.dtype)
        # x → y, columns (δ₀, dV₀, δ₁, dV₁) (_element_map).
        z6 = jnp.zeros((6, 6), h.dtype)
        M = jnp.block(
            [[-P0, z6, P1, z6], [z6, eye, z6, z6], [-C @ P0, z6, C @ P1, P1]]
        )  # (18, 24)
        e, gy, Hy, mixed_y = element_terms_y(
            self, jnp.stack([delta, V[0], m1]), h, metric, mixed
        )
        Hx = M.T @ Hy @ M + ymap_curvature(delta, V[1], gy, P0, P1, C)
        on = 1 if d.on is None else d.on
        if not mixed:
            return on * e, on * (M.T @ gy), on * Hx
        dgy_h, Gw_y = mixed_y
        return on * e, on * (M.T @ gy), on * Hx, on * (M.T @ dgy_h), on * (M.T @ Gw_y)

    # -- problem set-up --------------------------------------------------------
    @staticmethod
    def initial_state(kf, warm: Trajectory, node_times, key_idx):
        g = warm.pose(node_times)
        g = g.at[key_idx].set(kf.poses)  # keyframes exactly
        V = warm.twist(node_times)
        past = past_last(kf, key_idx, node_times.shape[0])
        if past is not None:  # padding: the last valid pose at rest (never evaluated)
            g = jnp.where(past[:, None, None], kf.poses[num_valid(kf) - 1], g)
            V = jnp.where(past[:, None], 0, V)
        if kf.twist_start is not None:
            V = V.at[0].set(kf.twist_start)
        if kf.twist_end is not None:
            V = V.at[last_node(kf, key_idx)].set(kf.twist_end)
        return g, V

    @staticmethod
    def anchor(state, kf, key_idx):
        """``state`` with the fixed variables (keyframe poses, end twists) from kf."""
        g, V = state
        g = g.at[key_idx].set(kf.poses)
        if kf.twist_start is not None:
            V = V.at[0].set(kf.twist_start)
        if kf.twist_end is not None:
            V = V.at[last_node(kf, key_idx)].set(kf.twist_end)
        return g, V

    @staticmethod
    def has_mixed_terms(metric) -> bool:
        """Whether ``energy_hessian(mixed=True)`` has this metric's mixed terms."""
        return isinstance(metric, ParkBrockett | Klein)

    @staticmethod
    def fixed_tangent(state, kf, dkf, key_idx):
        """The tangent of the fixed variables along ``dkf``, in node increments ``(N, 12)``.

        A keyframe pose ``P`` moving by ``dP`` moves its node by
        ``g ← g exp(δ)`` with ``δ = (vee(skew(Rᵀ dR)), Rᵀ dp)`` (exact for
        ``dP = P hat(ξ)``, the rotational part projected onto the tangent
        space otherwise); a prescribed end twist moves by its tangent. Zero
        on the free variables.
        """
        del state
        P, dP = kf.poses, dkf.poses
        A = jnp.swapaxes(P[:, :3, :3], -1, -2) @ dP[:, :3, :3]
        S = 0.5 * (A - jnp.swapaxes(A, -1, -2))
        w = jnp.stack([S[:, 2, 1], S[:, 0, 2], S[:, 1, 0]], -1)
        v = jnp.einsum("kji,kj->ki", P[:, :3, :3], dP[:, :3, 3])
        z = jnp.zeros(
            (int(key_idx[-1]) + 1, 12), P.dtype
        )  # the last node is a keyframe's
        # (Adds into zeros, each index once: a scatter-add transposes to a gather.)
        z = z.at[key_idx, :6].add(jnp.concatenate([w, v], -1))
        if kf.twist_start is not None:
            z = z.at[0, 6:].add(dkf.twist_start)
        if kf.twist_end is not None:
            z = z.at[last_node(kf, key_idx), 6:].add(dkf.twist_end)
        return z

    @staticmethod
    def windows_vector(x):
        """Per-element stacks ``(E, 24)`` of node vectors ``(N, 12)`` (nodes k, k+1)."""
        return jnp.concatenate([x[:-1], x[1:]], -1)

    @staticmethod
    def free_mask(kf, num_nodes, key_idx):
        m = jnp.ones((num_nodes, 12), bool)
        m = m.at[key_idx, :6].set(False)
        past = past_last(kf, key_idx, num_nodes)
        if past is not None:
            m = m & ~past[:, None]
        if kf.twist_start is not None:
            m = m.at[0, 6:].set(False)
        if kf.twist_end is not None:
            m = m.at[last_node(kf, key_idx), 6:].set(False)
        return m

    @staticmethod
    def element_lengths(node_times, kf):
        h = jnp.diff(node_times)
        if kf.valid is None:
            return HermiteData(h)
        m = (h.shape[0]) // (kf.n - 1)  # steps per keyframe interval
        on = jnp.arange(h.shape[0]) < (num_valid(kf) - 1) * m
        return HermiteData(h, on.astype(h.dtype))

    @staticmethod
    def num_nodes(node_times) -> int:
        return node_times.shape[0]

    @staticmethod
    def trajectory(state, node_times, info, kf) -> Trajectory:
        g, V = state
        delta = log(inverse(g[:-1]) @ g[1:])
        h = jnp.diff(node_times)
        coeffs = hermite_coeffs(
            jnp.zeros_like(delta), delta, V[:-1], dexp_inv_apply(delta, V[1:]), h
        )
        pieces = None
        if kf is not None and kf.valid is not None:
            pieces = (num_valid(kf) - 1) * (h.shape[0] // (kf.n - 1))
        return Trajectory(node_times, g[:-1], coeffs, info, "min_accel-hermite", pieces)
