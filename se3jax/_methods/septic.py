"""Lie-group septic Hermite elements for minimum-jerk motions (``scheme="septic"``, C³).

Each node k carries a pose ``g_k``, a body twist ``V_k``, its rate ``V̇_k``
and second rate ``V̈_k``. On the step from node k to k+1 (length h) the curve
is ``g_k exp(ξ(s))``, ξ the degree-7 Hermite polynomial with

- ``ξ(0) = 0``, ``ξ̇(0) = V_k``, ``ξ̈(0) = V̇_k``, ``ξ⃛(0) = V̈_k + ½[V_k, V̇_k]``
  (at ξ = 0, ``Φ = I − ½ ad_ξ + …``: ``V̇ = ξ̈`` since ``ad_u u = 0``, and
  ``V̈ = ξ⃛ − ½ ad_ξ̇ ξ̈``);
- ``ξ(h) = Δ = log(g_k⁻¹g_{k+1})`` and ``(ξ̇, ξ̈, ξ⃛)(h) = (m, n, o)``, the
  exp-map rates that give ``(V, V̇, V̈)_{k+1}`` there.

So pose, twist and both rates are the node values at both ends of every step:
the curve is C³ by construction and *is* the trajectory. The energy of a step
is Gauss–Legendre quadrature of ``⟨J, J⟩_W``, ``J = ∇_V A`` the covariant
jerk (:meth:`se3jax.Metric.covariant_jerk`); the Gauss–Newton residual at each
point is ``√(w h) · blockdiag(R, R) · Uᵀ J``, R the world rotation there (for
Park–Brockett its translational rows are the world-frame p⃛, linear in the
positions). Derivatives in the node increments are by automatic
differentiation of the element (one element traced once, vmapped).

Node variables (24 per node): ``(δ, dV, dV̇, dV̈)`` with ``g ← g exp(δ)`` and
the twist and rates incremented (the solvers' step also transports them, see
:meth:`SepticScheme.retract`).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from se3jax._methods.hermite import (
    HermiteData,
    HermiteScheme,
    forward_hessian,
    gauss_legendre,
    last_node,
    with_free_rates,
)
from se3jax._methods.quintic import QuinticScheme, _ad, _moved
from se3jax._model.metrics import Metric
from se3jax._model.ragged import num_valid
from se3jax._model.trajectory import Trajectory
from se3jax.lie.phi import (
    chart_rates,
    relative_log_quadratic,
    rotate,
    so3_exp_apply,
    twist_rate_jerk,
)
from se3jax.lie.se3 import exp, inverse, log
from se3jax.lie.so3 import skew

__all__ = [
    "SepticScheme",
    "chart_derivatives",
    "end_rates",
    "septic_coeffs",
    "septic_mask",
    "start_jerk",
    "with_end_rates",
]

# Gauss–Legendre points per step. The jerk of a degree-7 chart polynomial is
# of degree 4, its square of degree 8: five points integrate that exactly (and
# the Euclidean problem's exact minimiser, a C⁴ quintic spline, lies in the
# elements' span), with 30 residuals per step for a node's 24 variables.
QUAD_POINTS = 5

# Hermite interpolation of degree 7: the coefficients c₄..c₇ (times hᵏ) from
# the remainders of value, slope, second and third derivative at s = h after
# the cubic Taylor part at 0.
_REMAINDER_INV = np.linalg.inv(
    np.array([[1, 1, 1, 1], [4, 5, 6, 7], [12, 20, 30, 42], [24, 60, 120, 210]], float)
)


def septic_coeffs(start, end, h):
    """Degree-7 ``Σ cⱼ sʲ`` on [0, h] with value and first three derivatives at both ends.

    Args:
        start, end: ``(p, p', p'', p''')`` at s = 0 and s = h, each ``(..., d)``.
        h: ``(...)`` interval lengths.

    Returns:
        ``(..., 8, d)`` coefficients ``c₀..c₇``.
    """
    p0, v0, a0, j0 = start
    p1, v1, a1, j1 = end
    h = h[..., None]
    rem = jnp.stack(
        [
            p1 - (p0 + h * (v0 + h * (0.5 * a0 + h * j0 / 6))),
            (v1 - (v0 + h * (a0 + 0.5 * h * j0))) * h,
            (a1 - (a0 + h * j0)) * h * h,
            (j1 - j0) * h * h * h,
        ],
        -2,
    )  # (..., 4, d): Σ_k M_ik u_k with u_k = c_k h^k
    u = jnp.einsum("ik,...kd->...id", jnp.asarray(_REMAINDER_INV, p0.dtype), rem)
    hk = h[..., None] ** jnp.arange(4, 8, dtype=p0.dtype)[:, None]
    return jnp.concatenate([jnp.stack([p0, v0, 0.5 * a0, j0 / 6], -2), u / hk], -2)


@functools.cache
def _derivative_basis(x: tuple[float, ...], degree: int) -> np.ndarray:
    # B[d, q, j] = j!/(j−d)! x_q^(j−d): the d-th derivative of Σ uⱼ xʲ at x_q.
    xq = np.asarray(x, float)[:, None]
    j = np.arange(degree + 1)
    B = np.zeros((4, xq.shape[0], degree + 1))
    for d in range(4):
        fall = np.array([math.perm(int(i), d) for i in j], float)
        B[d] = np.where(j >= d, fall * xq ** np.maximum(j - d, 0), 0.0)
    return B


def chart_derivatives(c, h, x):
    """ξ, ξ̇, ξ̈, ξ⃛ of ``Σ cⱼ sʲ`` (``c``: ``(D, d)``) at ``s = h x``, ``(q, d)`` each.

    One product with a constant basis in the unit variable (``uⱼ = cⱼ hʲ``,
    the d-th derivative in s is ``h⁻ᵈ`` times that in x): a single small
    matrix product rather than four Horner chains, also under differentiation.
    """
    D = c.shape[-2]
    B = jnp.asarray(_derivative_basis(tuple(float(v) for v in x), D - 1), h.dtype)
    hp = h ** jnp.arange(D, dtype=h.dtype)
    v = jnp.einsum("aqj,jd->aqd", B, c * hp[:, None])
    return tuple(v[d] / h**d for d in range(4))


def end_rates(delta, V1, A1, B1):
    """``(m, n, o)``: ξ̇, ξ̈, ξ⃛ at the end of a step with ``ξ(h) = Δ`` and twist data V, V̇, V̈.

    ``ξ̇ = Φ(ξ)⁻¹V`` and its derivatives along the curve
    (:func:`se3jax.lie.phi.chart_rates`). Broadcasts over leading axes.
    """
    return chart_rates(delta, V1, A1, B1)


def start_jerk(V0, A0, B0):
    """ξ⃛ at the start of a step (ξ = 0): ``V̈₀ + ½ [V₀, V̇₀]``."""
    return B0 + 0.5 * _ad(V0, A0)


def with_end_rates(kf, key_idx, A):
    """``A`` (node twist rates ``(N, d)``) with the prescribed end rates (their first d entries).

    d = 6 on SE(3); d = 3, the rotational part, on SO(3).
    """
    d = A.shape[-1]
    if kf.twist_rate_start is not None:
        A = A.at[0].set(kf.twist_rate_start[:d])
    if kf.twist_rate_end is not None:
        A = A.at[last_node(kf, key_idx)].set(kf.twist_rate_end[:d])
    return A


def septic_mask(quintic_mask, kf, key_idx):
    """The septic free mask from the quintic one ``(N, 3d)``: given end rates fixed, V̈ free.

    V̈ (d more columns) is free at every node but a ragged member's padding.
    """
    d = quintic_mask.shape[1] // 3
    m = quintic_mask
    if kf.twist_rate_start is not None:
        m = m.at[0, 2 * d :].set(False)
    if kf.twist_rate_end is not None:
        m = m.at[last_node(kf, key_idx), 2 * d :].set(False)
    return with_free_rates(m, kf, key_idx, d)


class SepticScheme:
    """Element functions of the septic (minimum-jerk) discretisation (no state)."""

    nvar = 24  # per node: δ (6), dV (6), dV̇ (6), dV̈ (6)
    width = 2  # an element couples nodes k and k+1
    default_samples = 2
    order = 3  # the energy's integrand: the third derivative (jerk)

    def __init__(self, quad_points: int = QUAD_POINTS):
        self.x, self.w = gauss_legendre(quad_points)

    # -- state ---------------------------------------------------------------
    @staticmethod
    def retract(state, x):
        """The step: as the quintic scheme's, and ``V̈ ← Ad_{exp(−δ)}V̈ + dV̈ + ad_δ V̈``."""
        g, V, A, B = state
        delta, dB = x[:, :6], x[:, 18:]
        g1, V1, A1 = QuinticScheme.retract((g, V, A), x[:, :18])
        return g1, V1, A1, _moved(exp(delta), B) + dB + _ad(delta, B)

    @staticmethod
    def retract_local(state, x):
        """The chart of the element derivatives: ``g exp(δ)`` and the rest incremented."""
        g, V, A, B = state
        return (
            g @ exp(x[..., :6]),
            V + x[..., 6:12],
            A + x[..., 12:18],
            B + x[..., 18:],
        )

    windows = staticmethod(QuinticScheme.windows)
    windows_vector = staticmethod(QuinticScheme.windows_vector)

    # -- one element ---------------------------------------------------------
    def _jerk(self, local, h, metric: Metric, delta=None):
        """Covariant jerk and exp-map coordinates at the quadrature points, ``(q, 6)``."""
        g, V, A, B = local
        if delta is None:
            delta = log(inverse(g[0]) @ g[1])
        end = (delta, *end_rates(delta, V[1], A[1], B[1]))
        start = (jnp.zeros_like(delta), V[0], A[0], start_jerk(V[0], A[0], B[0]))
        derivs = chart_derivatives(septic_coeffs(start, end, h), h, self.x)
        J = metric.covariant_jerk(*twist_rate_jerk(*derivs))
        return J, derivs[0]

    def _jerk_near(self, local, x, h, metric: Metric):
        """:meth:`_jerk` after the node increments ``x`` ``(2, 24)``, to second order at 0.

        :meth:`retract_local` with ``Δ`` from
        :func:`~se3jax.lie.phi.relative_log_quadratic`: the same value,
        gradient and Hessian at ``x = 0``, and no logarithm differentiated.
        """
        g = local[0]
        delta = relative_log_quadratic(g[0], g[1], x[0, :6], x[1, :6])
        rates = [r + x[:, 6 * i + 6 : 6 * i + 12] for i, r in enumerate(local[1:])]
        return self._jerk((g, *rates), h, metric, delta)

    def element_energy(self, local, d: HermiteData, metric: Metric) -> Float[Array, ""]:
        J, _ = self._jerk(local, d.h, metric)
        e = jnp.sum(d.h * jnp.asarray(self.w, d.h.dtype) * metric.inner(J, J))
        return e if d.on is None else d.on * e

    def element_residual(
        self, local, d: HermiteData, metric: Metric, U
    ) -> Float[Array, " m"]:
        J, xi = self._jerk(local, d.h, metric)
        r = self._weighted(J, xi, local[0][0, :3, :3], d.h, U).reshape(-1)
        return r if d.on is None else d.on * r

    def _weighted(self, J, xi, R0, h, U):
        # √(w h) blockdiag(R, R) Uᵀ J at the quadrature points, (q, 6).
        r = jnp.einsum("ji,qj->qi", U, J)  # Uᵀ J
        r = jnp.concatenate(
            [
                rotate(R0, so3_exp_apply(xi[:, :3], r[:, :3])),
                rotate(R0, so3_exp_apply(xi[:, :3], r[:, 3:])),
            ],
            -1,
        )
        return jnp.sqrt(h * jnp.asarray(self.w, h.dtype))[:, None] * r

    def residual_jacobian(self, local, d: HermiteData, metric: Metric, U):
        """Residual and its Jacobian in the node increments at x = 0 (``(6q, 48)``, ``(6q,)``).

        Forward mode through :meth:`element_residual` after :meth:`retract_local`
        (tested), with the chart's logarithm and the base rotation replaced by
        their expansions at x = 0 (:meth:`_jerk_near`, ``R₀(I + δ̂_ω)``): the
        same Jacobian.
        """
        R0 = local[0][0, :3, :3]

        def res(x):
            x = x.reshape(2, 24)
            J, xi = self._jerk_near(local, x, d.h, metric)
            R = R0 + R0 @ skew(x[0, :3])
            r = self._weighted(J, xi, R, d.h, U).reshape(-1)
            return r, r

        Jx, r = jax.jacfwd(res, has_aux=True)(jnp.zeros(48, d.h.dtype))
        return (Jx, r) if d.on is None else (d.on * Jx, d.on * r)

    def energy_hessian(
        self, local, d: HermiteData, metric: Metric, mixed: bool = False
    ):
        """Energy, gradient and exact Hessian in the node increments x, at x = 0.

        Forward over forward mode through the element after the increments,
        to second order (:meth:`_jerk_near`: no logarithm differentiated; a
        smaller program than ``jax.hessian``'s reverse pass); no mixed terms
        (:meth:`has_mixed_terms`).

        Returns:
            ``(e, g, H)``: ``()``, ``(48,)``, ``(48, 48)``, variables ordered
            ``(δ_k, dV_k, dV̇_k, dV̈_k, δ_{k+1}, …)``.
        """
        if mixed:
            raise ValueError("SepticScheme.energy_hessian: no mixed terms")
        wq = d.h * jnp.asarray(self.w, d.h.dtype)

        def en(x):
            J, _ = self._jerk_near(local, x.reshape(2, 24), d.h, metric)
            return jnp.sum(wq * metric.inner(J, J))

        e, g, H = forward_hessian(en, jnp.zeros(48, d.h.dtype))
        on = 1 if d.on is None else d.on
        return on * e, on * g, on * H

    @staticmethod
    def has_mixed_terms(metric) -> bool:
        """No closed-form mixed terms: the implicit derivative differentiates the gradient."""
        del metric
        return False

    # -- problem set-up --------------------------------------------------------
    @staticmethod
    def initial_state(kf, warm: Trajectory, node_times, key_idx):
        """The exp-map spline's poses, twists and rates, V̈ = 0; the boundary data from kf."""
        g, V, A = QuinticScheme.initial_state(kf, warm, node_times, key_idx)
        A = with_end_rates(kf, key_idx, A)
        return g, V, A, jnp.zeros_like(A)

    @staticmethod
    def anchor(state, kf, key_idx):
        """``state`` with the fixed variables (keyframe poses, end twists and rates) from kf."""
        g, V = HermiteScheme.anchor(state[:2], kf, key_idx)
        return g, V, with_end_rates(kf, key_idx, state[2]), state[3]

    @staticmethod
    def free_mask(kf, num_nodes, key_idx):
        """Free variables: as the quintic scheme's but the given end rates, and every V̈ but padding's."""
        return septic_mask(QuinticScheme.free_mask(kf, num_nodes, key_idx), kf, key_idx)

    element_lengths = staticmethod(HermiteScheme.element_lengths)
    num_nodes = staticmethod(HermiteScheme.num_nodes)

    @staticmethod
    def trajectory(state, node_times, info, kf) -> Trajectory:
        g, V, A, B = state
        delta = log(inverse(g[:-1]) @ g[1:])
        end = (delta, *end_rates(delta, V[1:], A[1:], B[1:]))
        h = jnp.diff(node_times)
        V0, A0 = V[:-1], A[:-1]
        start = (jnp.zeros_like(delta), V0, A0, start_jerk(V0, A0, B[:-1]))
        coeffs = septic_coeffs(start, end, h)
        pieces = None
        if kf is not None and kf.valid is not None:
            pieces = (num_valid(kf) - 1) * (h.shape[0] // (kf.n - 1))
        return Trajectory(node_times, g[:-1], coeffs, info, "min_jerk", pieces)
