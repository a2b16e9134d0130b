"""Matrix-free actions of Φ = dexp, Φ⁻¹ and the SO(3) exponential on vectors.

The solvers' hot path evaluates ``Φ(ξ) η`` at every quadrature point and
differentiates it (forward mode, 24 tangents per element for Gauss–Newton).
Forming the 6x6 Φ (as :func:`se3jax.dexp` does) costs a dozen batched 3x3
matrix products per point, which XLA on CPU runs as many tiny dot kernels;
written with cross products the same action is a short chain of element-wise
operations that fuse into one loop. The results equal ``dexp(ξ) @ η`` and
``dexp_inv(ξ) @ η`` to rounding (tested), with the same Taylor branches, so
they are as grad-safe as the matrix forms.

Conventions as in :mod:`se3jax.lie.se3`: twists ``(ω, v)``, Φ the right
Jacobian ``[[J_r, 0], [Q_r, J_r]]``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from se3jax.lie import taylor as tl
from se3jax.lie.so3 import skew, so3_log

__all__ = [
    "chart_rates",
    "cross",
    "dexp_apply",
    "dexp_inv_apply",
    "dexp_series",
    "jr_series",
    "relative_log_quadratic",
    "rotate",
    "so3_chart_rates",
    "so3_exp_apply",
    "so3_relative_log_quadratic",
    "twist_and_rate",
    "twist_rate_jerk",
]

_V3 = Float[Array, "*b 3"]
_V6 = Float[Array, "*b 6"]


@jax.jit
def cross(a: _V3, b: _V3) -> _V3:
    """``a × b`` over the last axis, broadcasting (fuses into its neighbours).

    As ``roll(a * roll(b) − roll(a) * b)`` (rolls by one component): three
    rolls and three element-wise operations, fewer operations than
    ``jnp.cross`` or a component-wise formula, so smaller programs; under a
    jit so that each shape is traced once. The result is materialised
    (``optimization_barrier``): a cross product feeds several others, and XLA
    would otherwise copy its whole operand chain into every consumer's fused
    kernel.
    """
    a, b = jnp.broadcast_arrays(a, b)

    def roll(x):  # (x₁, x₂, x₀)
        return jnp.concatenate([x[..., 1:], x[..., :1]], -1)

    return jax.lax.optimization_barrier(roll(a * roll(b) - roll(a) * b))


def rotate(R: Float[Array, "*b 3 3"], x: _V3) -> _V3:
    """``R x`` as a broadcast multiply-sum (a 3x3 dot per point is slow on CPU)."""
    return jnp.sum(R * x[..., None, :], -1)


def so3_exp_apply(w: _V3, x: _V3) -> _V3:
    """``exp(ŵ) x`` by Rodrigues, without forming the matrix."""
    F = tl.coefficients(jnp.sum(w * w, -1))
    wx = cross(w, x)
    return x + F[..., 0:1] * wx + F[..., 1:2] * cross(w, wx)


def _q_apply(w, v, a, c, d, e):
    # Q_r(ξ) a for Q_r of se3jax.lie.se3._jacobian_parts, term by term:
    # V̂a, ŴV̂a, V̂Ŵa, ŴV̂Ŵa, Ŵ²V̂a, V̂Ŵ²a, ŴV̂Ŵ²a, Ŵ²V̂Ŵa.
    va = cross(v, a)
    wa = cross(w, a)
    wva = cross(w, va)
    vwa = cross(v, wa)
    wvwa = cross(w, vwa)
    wwva = cross(w, wva)
    wwa = cross(w, wa)
    vwwa = cross(v, wwa)
    wvwwa = cross(w, vwwa)
    wwvwa = cross(w, wvwa)
    return (
        -0.5 * va
        + c * (wva + vwa - wvwa)
        - d * (wwva + vwwa - 3 * wvwa)
        + e * (wvwwa + wwvwa)
    )


def _coefs(w):
    # (θ², F_2, F_3, F_4, coef_e), each (..., 1): one evaluation of the family.
    t2 = jnp.sum(w * w, -1)
    F = tl.coefficients(t2)
    e = tl.coef_e_from(F)[..., None]
    return t2[..., None], F[..., 1:2], F[..., 2:3], F[..., 3:4], e


def dexp_apply(xi: _V6, eta: _V6) -> _V6:
    """``Φ(ξ) η`` (equals ``se3jax.dexp(xi) @ eta``); broadcasts over leading axes."""
    w, v = xi[..., :3], xi[..., 3:]
    a, u = eta[..., :3], eta[..., 3:]
    _, b, c, d, e = _coefs(w)

    def jr(x):
        wx = cross(w, x)
        return x - b * wx + c * cross(w, wx)

    return jnp.concatenate([jr(a), _q_apply(w, v, a, c, d, e) + jr(u)], -1)


def dexp_inv_apply(xi: _V6, eta: _V6) -> _V6:
    """``Φ(ξ)⁻¹ η`` (equals ``se3jax.dexp_inv(xi) @ eta``): ``Φ⁻¹ = [[J⁻¹, 0], [−J⁻¹QJ⁻¹, J⁻¹]]``."""
    w, v = xi[..., :3], xi[..., 3:]
    a, u = eta[..., :3], eta[..., 3:]
    t2, _, c, d, e = _coefs(w)
    k = tl.coef_k(t2)

    def jinv(x):
        wx = cross(w, x)
        return x + 0.5 * wx + k * cross(w, wx)

    ja = jinv(a)
    return jnp.concatenate([ja, jinv(u - _q_apply(w, v, ja, c, d, e))], -1)


def twist_and_rate(
    xi: _V6, dxi: _V6, ddxi: _V6
) -> tuple[Float[Array, "*b 6"], Float[Array, "*b 6"]]:
    """Body twist ``V = Φ(ξ)ξ̇`` and its rate ``V̇ = Φ(ξ)ξ̈ + DΦ(ξ)[ξ̇]ξ̇``.

    Args:
        xi, dxi, ddxi: exp-map coordinates and their first two time derivatives,
            ``(..., 6)`` each.

    Returns:
        ``(V, V̇)``, ``(..., 6)`` each.
    """
    V, dV = jax.jvp(lambda z: dexp_apply(z, dxi), (xi,), (dxi,))
    return V, dexp_apply(xi, ddxi) + dV


def _dot(a, b):
    return jnp.sum(a * b, -1, keepdims=True)


def _leibniz_at(op, a, b, k):
    # The k-th derivative of op(a(s), b(s)) for a bilinear op: Σ C(k, i) op(a_i, b_{k−i}).
    return sum(math.comb(k, i) * op(a[i], b[k - i]) for i in range(k + 1))


def _leibniz(op, a, b):
    # Every derivative of op(a(s), b(s)) that the lists allow.
    return [_leibniz_at(op, a, b, k) for k in range(len(b))]


def _leibniz_cross_at(a, b, k):
    # _leibniz_at(cross, a, b, k) with its terms in one batched cross product.
    if k == 0:
        return cross(a[0], b[0])
    P = cross(jnp.stack(a[: k + 1]), jnp.stack(b[k::-1]))
    return sum(math.comb(k, i) * P[i] for i in range(k + 1))


def _leibniz_cross(a, b):
    # _leibniz(cross, a, b) with every product in one batched cross product
    # (one kernel chain for all the terms instead of one per term).
    pairs = [(i, k - i) for k in range(len(b)) for i in range(k + 1)]
    if len(pairs) == 1:
        return [cross(a[0], b[0])]
    terms = jnp.broadcast_arrays(*[a[i] for i, _ in pairs], *[b[j] for _, j in pairs])
    P = cross(jnp.stack(terms[: len(pairs)]), jnp.stack(terms[len(pairs) :]))
    out, j = [], 0
    for k in range(len(b)):
        out.append(sum(math.comb(k, i) * P[j + i] for i in range(k + 1)))
        j += k + 1
    return out


def jr_series(w: list, x: list) -> list:
    """``J_r(w(s)) x(s)`` and its derivatives along a curve (Taylor mode, by hand).

    ``J_r(w) x = x − F₂(θ²) w × x + F₃(θ²) w × (w × x)`` (the SO(3) right
    Jacobian, Φ's rotation block), differentiated by the Leibniz rule; the
    scalar coefficients' derivatives from ``F_n' = (n F_{n+2} − F_{n+1})/2``
    (one evaluation of the family). Smaller programs than nested ``jax.jvp``,
    which repeats the lower orders at every level.

    Args:
        w, x: lists ``[w, w', …, w⁽ᴷ⁾]`` and ``[x, …, x⁽ᴷ⁾]`` of ``(..., 3)``,
            K ≤ 2 (w's last entry is unused at K: only ``w⁽ᴷ⁻¹⁾`` enters
            through θ²'s derivatives and ``w⁽ᴷ⁾`` through w × x).

    Returns:
        ``[y, y', …, y⁽ᴷ⁾]`` for ``y = J_r(w) x``.
    """
    K = len(x) - 1
    if K > 2 or len(w) != K + 1:
        raise ValueError(
            f"jr_series: K = len(x) - 1 must be ≤ 2 with len(w) = K + 1, got {len(w)}, {len(x)}"
        )

    u = [_dot(w[0], w[0]), 2 * _dot(w[0], w[1]) if K else None]
    if K == 2:
        u.append(2 * (_dot(w[1], w[1]) + _dot(w[0], w[2])))
    F = tl.family_upto(7)(u[0][..., 0])[..., None, :]  # F_1 … F_7, 1-based F[n - 1]

    def series(n):  # F_n(θ²(s)) and its derivatives
        f = [F[..., n - 1]]
        if K >= 1:
            d1 = (n * F[..., n + 1] - F[..., n]) / 2
            f.append(d1 * u[1])
        if K == 2:
            d2 = (
                n * (n + 2) * F[..., n + 3]
                - (2 * n + 1) * F[..., n + 2]
                + F[..., n + 1]
            ) / 4
            f.append(d2 * u[1] * u[1] + d1 * u[2])
        return f

    def mul(a, b):
        return a * b

    wx = _leibniz_cross(w, x)
    wwx = _leibniz_cross(w, wx)
    f2, f3 = _leibniz(mul, series(2), wx), _leibniz(mul, series(3), wwx)
    return [x[k] - f2[k] + f3[k] for k in range(K + 1)]


def so3_chart_rates(xi: _V3, *rates: _V3) -> tuple[_V3, ...]:
    """ξ's derivatives ``(ξ̇, …)`` along a curve ``R exp(ξ(s))`` from its body rates ``(ω, ω̇, …)``.

    Along the curve ``ξ̇ = J_r(ξ)⁻¹ω`` with ``J_r(ξ)⁻¹ω = ω + ½ ξ × ω +
    k(θ²) ξ × (ξ × ω)``: differentiated by the Leibniz rule one order after
    the other, the derivative of order j needs ξ's derivatives up to order j,
    which the order below gave (Taylor mode, by hand; one evaluation of k and
    its derivatives). The inverse of :func:`jr_series`'s map.

    Args:
        xi: ``(..., 3)``, the exp-map coordinates at the point.
        rates: one to three ``(..., 3)``: ω, ω̇, ω̈ there.

    Returns:
        As many derivatives of ξ, from the first, ``(..., 3)`` each, over
        the leading axes of all the arguments broadcast together.

    Raises:
        ValueError: if not one to three rates are given.
    """
    K = len(rates)
    if not 1 <= K <= 3:
        raise ValueError(f"so3_chart_rates: one to three rates, got {K}")
    xi, *rates = jnp.broadcast_arrays(xi, *rates)
    w, x = [xi], list(rates)  # ξ, ξ̇, … (grown below) and ω, ω̇, ω̈
    k = [c[..., None] for c in tl.coef_k_derivatives(_dot(xi, xi)[..., 0], K - 1)]
    u = [None] * K  # θ²'s derivatives along the curve
    kd = [k[0]] + [None] * (K - 1)  # k(θ²(s))'s (chain rule)
    p, q = [], []  # (ξ × ω)⁽ʲ⁾, (ξ × (ξ × ω))⁽ʲ⁾
    for j in range(K):
        if j:
            u[j] = _leibniz_at(_dot, w, w, j)
            kd[j] = k[1] * u[1] if j == 1 else k[2] * u[1] * u[1] + k[1] * u[2]
        p.append(_leibniz_cross_at(w, x, j))  # the arguments share one shape
        q.append(_leibniz_cross_at(w, p, j))
        w.append(x[j] + 0.5 * p[j] + _leibniz_at(jnp.multiply, kd, q, j))
    return tuple(w[1:])


def so3_relative_log_quadratic(
    R0: Float[Array, "*b 3 3"], R1: Float[Array, "*b 3 3"], d0: _V3, d1: _V3
) -> _V3:
    """``log((R₀ exp δ₀)ᵀ R₁ exp δ₁)`` to second order in ``(δ₀, δ₁)`` at 0.

    A quadratic polynomial in the increments with the same value, gradient
    and Hessian there as the logarithm, for derivatives of an element at its
    nodes without differentiating the logarithm. With ``M = R₀ᵀR₁`` and
    ``Δ = log M``: ``exp(−δ₀)M = M exp(−Mᵀδ₀)``, so the argument is
    ``exp(Δ) exp(η)`` with ``η = a + b + ½ a × b`` (BCH to second order,
    ``a = −Mᵀδ₀``, ``b = δ₁``), and ``s ↦ log(exp(Δ) exp(sη))`` has the
    constant body rate η: its first two derivatives at 0 are
    :func:`so3_chart_rates` ``(Δ, η, 0)``.

    Args:
        R0, R1: ``(..., 3, 3)`` rotations.
        d0, d1: ``(..., 3)`` increments.

    Returns:
        ``(..., 3)``; exact where ``d0 = d1 = 0`` (then ``log(R₀ᵀR₁)``).
    """
    M = jnp.swapaxes(R0, -1, -2) @ R1
    delta = so3_log(M)
    a = -jnp.einsum("...ji,...j->...i", M, d0)
    eta = a + d1 + 0.5 * cross(a, d1)
    r1, r2 = so3_chart_rates(delta, eta, jnp.zeros_like(eta))
    return delta + r1 + 0.5 * r2


def relative_log_quadratic(
    g0: Float[Array, "*b 4 4"], g1: Float[Array, "*b 4 4"], d0: _V6, d1: _V6
) -> _V6:
    """``log((g₀ exp δ₀)⁻¹ g₁ exp δ₁)`` on SE(3) to second order in ``(δ₀, δ₁)`` at 0.

    :func:`so3_relative_log_quadratic` over the dual numbers (a pose
    ``(R, p)`` is ``R + ε p̂R``, a twist ``(ω, v)`` is ``ω + εv``, and
    products, inverses, exp and log extend): the translational part is its
    forward derivative along ``(p̂₀R₀, p̂₁R₁, v₀, v₁)``, which keeps the
    second-order terms (the dual part is linear in the translations).

    Args:
        g0, g1: ``(..., 4, 4)`` poses.
        d0, d1: ``(..., 6)`` twist increments ``(ω, v)``.

    Returns:
        ``(..., 6)``; exact where ``d0 = d1 = 0`` (then ``log(g₀⁻¹g₁)``).
    """
    R0, R1 = g0[..., :3, :3], g1[..., :3, :3]
    dR0, dR1 = skew(g0[..., :3, 3]) @ R0, skew(g1[..., :3, 3]) @ R1
    w, v = jax.jvp(
        so3_relative_log_quadratic,
        (R0, R1, d0[..., :3], d1[..., :3]),
        (dR0, dR1, d0[..., 3:], d1[..., 3:]),
    )
    return jnp.concatenate([w, v], -1)


def chart_rates(xi: _V6, *rates: _V6) -> tuple[_V6, ...]:
    """ξ's derivatives ``(ξ̇, …)`` along a curve ``g exp(ξ(s))`` from its body twist ``(V, V̇, …)``.

    ``ξ̇ = Φ(ξ)⁻¹V`` and its derivatives along the curve, the inverse of
    :func:`twist_rate_jerk`'s map. SE(3) is SO(3) over the dual numbers
    (:func:`dexp_series`), so this is :func:`so3_chart_rates` and its
    forward derivative along the translational parts.

    Args:
        xi: ``(..., 6)``; rates: one to three ``(..., 6)``.

    Returns:
        As many derivatives of ξ, ``(..., 6)`` each (leading axes broadcast).

    Raises:
        ValueError: if not one to three rates are given.
    """
    parts = (xi, *rates)
    rot, trans = jax.jvp(
        so3_chart_rates,
        tuple(x[..., :3] for x in parts),
        tuple(x[..., 3:] for x in parts),
    )
    return tuple(
        jnp.concatenate(jnp.broadcast_arrays(r, t), -1)
        for r, t in zip(rot, trans, strict=True)
    )


def dexp_series(xi: list, eta: list) -> list:
    """``Φ(ξ(s)) η(s)`` and its derivatives along a curve, lists as :func:`jr_series`.

    SE(3) is SO(3) over the dual numbers: ``Φ(ξ)η = (J_r(ω)a, J_r(ω)u +
    DJ_r(ω)[v]a)`` for ``ξ = (ω, v)``, ``η = (a, u)``, so the translational
    rows are one forward-mode derivative of :func:`jr_series` along the
    translational parts.
    """
    rot = [x[..., :3] for x in xi], [x[..., :3] for x in eta]
    trans = [x[..., 3:] for x in xi], [x[..., 3:] for x in eta]
    y, dy = jax.jvp(jr_series, rot, trans)
    return [jnp.concatenate([a, b], -1) for a, b in zip(y, dy, strict=True)]


def twist_rate_jerk(
    xi: _V6, dxi: _V6, ddxi: _V6, dddxi: _V6
) -> tuple[Float[Array, "*b 6"], Float[Array, "*b 6"], Float[Array, "*b 6"]]:
    """Body twist V, its rate V̇ and second rate V̈ from exp-map coordinates.

    ``V = Φ(ξ)ξ̇`` differentiated twice along the curve (:func:`dexp_series`).

    Args:
        xi, dxi, ddxi, dddxi: ξ and its first three time derivatives,
            ``(..., 6)`` each.

    Returns:
        ``(V, V̇, V̈)``, ``(..., 6)`` each.
    """
    V, Vd, Vdd = dexp_series([xi, dxi, ddxi], [dxi, ddxi, dddxi])
    return V, Vd, Vdd
