"""Grad-safe scalar coefficients of the SO(3)/SE(3) closed forms.

Every closed form on SE(3) is a combination of a handful of entire functions of
the rotation angle θ (or of θ², which is what we actually have: ``θ² = ω·ω`` is
smooth at ω = 0 where ``θ = |ω|`` is not). Each function here takes ``θ²`` and
returns the coefficient, switching to its Taylor polynomial below a threshold.

Why the thresholds depend on dtype: the direct formulas cancel catastrophically
near 0 (``(θ² + 2cos θ − 2) / 2θ⁴`` loses ``eps/θ⁴`` of its value), while a
six-term Taylor polynomial is accurate to ``θ¹²/13!``. The crossover that keeps
both below the dtype's resolution is about θ = 0.3 in float64 and θ = 1 in
float32; a float64 threshold used in float32 returns garbage (and NaN gradients
after a few more divisions) at moderate angles.

Grad safety: both branches are evaluated, so the direct branch is fed a dummy
angle (1.0) wherever the Taylor branch is selected ("double where"); otherwise
its NaN/inf derivative at θ = 0 would poison the gradient through ``where``.

Derivatives in closed form: all of these but ``coef_k`` belong to one family,
``F_n(s) = Σ_k (−s)^k / (2k + n)!`` (``sinc = F_1``, ``(1 − cos θ)/θ² = F_2``,
``(θ − sin θ)/θ³ = F_3``, ``coef_d = F_4``, ``coef_e = (F_4 − 3F_5)/2``), and
``F_n' = (n F_{n+2} − F_{n+1}) / 2`` exactly (differentiate the series). The
family carries that rule as its ``custom_jvp``, so derivatives of any order are
a few multiply-adds of other members instead of JAX differentiating both
branches, the double ``where`` and the trigonometry: cheaper, and as accurate
as the values at every order (the solver's linearisation differentiates Φ's
coefficients twice at every quadrature point, the exact Hessian three times).
Members past ``F_4`` occur only in derivatives; they are a 14-term Taylor
polynomial up to θ = 4, above which the upward recurrence
``F_{n+2} = (1/n! − F_n)/s`` from ``F_1``, ``F_2`` is stable.

One evaluation per angle: :func:`family_upto` returns ``F_1 … F_K`` together
(one sine, one cosine, one vector Horner), and its derivative is the same
function with ``K + 2`` members, so a closed form that needs four coefficients
and their derivatives of any order evaluates the family once per angle and
derivative order. The named functions are its members.
"""

from __future__ import annotations

import functools
import math
from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = [
    "FAMILY_SIZE",
    "coef_d",
    "coef_e",
    "coef_e_from",
    "coef_k",
    "coef_k_derivatives",
    "coefficients",
    "family",
    "family_upto",
    "one_minus_cos_over_sq",
    "sin_residual_over_cube",
    "sinc",
    "small_angle_threshold",
]


def small_angle_threshold(dtype) -> float:
    """Angle below which the Taylor branches are used, for ``dtype``.

    Args:
        dtype: a floating dtype.

    Returns:
        0.3 for 64-bit floats, 1.0 for 32-bit and narrower (see module docstring).
    """
    return 0.3 if jnp.finfo(dtype).bits >= 64 else 1.0


def _poly(t2: Array, coefs: tuple[float, ...]) -> Array:
    # Horner in θ²: coefs[0] + coefs[1] θ² + coefs[2] θ⁴ + ...
    out = jnp.full_like(t2, coefs[-1])
    for c in coefs[-2::-1]:
        out = out * t2 + c
    return out


def _branch(t2: Array, direct, coefs: tuple[float, ...]) -> Array:
    thr = small_angle_threshold(t2.dtype)
    small = t2 < thr * thr
    t_safe = jnp.sqrt(jnp.where(small, jnp.ones_like(t2), t2))
    return jnp.where(small, _poly(t2, coefs), direct(t_safe))


@functools.cache
def _k_series(terms: int) -> tuple[float, ...]:
    # k(s) = Σ_j (−1)^j B_{2j+2} s^j / (2j+2)!, B the Bernoulli numbers
    # (from x cot x = Σ_n (−4)^n B_{2n} x^{2n} / (2n)!); radius 4π².
    B = [Fraction(1)]
    for m in range(1, 2 * terms + 1):
        B.append(-sum(math.comb(m + 1, j) * B[j] for j in range(m)) / (m + 1))
    return tuple(
        float((-1) ** j * B[2 * j + 2] / math.factorial(2 * j + 2))
        for j in range(terms)
    )


_K_COEFS = _k_series(6)


# k' switches to the rational rule where its cancellation (≈ 90/θ² per
# order) is mild: θ = 1 (float64) or 2 (float32), where the series (ratio
# θ²/4π²) is exact to rounding with 12 and 8 terms.
def _k_slope(dtype) -> tuple[float, tuple[float, ...]]:
    f64 = jnp.finfo(dtype).bits >= 64
    coefs = _k_series(12 if f64 else 8)
    return (1.0 if f64 else 4.0), tuple(j * c for j, c in enumerate(coefs) if j)


@jax.custom_jvp
def coef_k(t2: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """``(1 − (θ/2) cot(θ/2)) / θ²`` as a function of ``θ²``.

    The ω̂² coefficient of the inverse SO(3) Jacobian. Written with ``cot(θ/2)``
    rather than ``(1 + cos θ) / (2θ sin θ)`` so that it stays finite at θ = π
    (it is singular only at θ = 2π, outside the range of ``log``).

    Differentiable to any order in closed form: ``k' = (1 − 12k + 4θ²k²) /
    (8θ²)`` (from ``(x cot x)' = cot x − x csc²x``), the derivative of the
    Taylor polynomial below the threshold; higher derivatives differentiate
    that rational expression, never the trigonometry.
    """

    def direct(t):
        h = t / 2
        return (1 - h * jnp.cos(h) / jnp.sin(h)) / (t * t)

    return _branch(t2, direct, _K_COEFS)


@coef_k.defjvp
def _coef_k_jvp(primals, tangents):
    (t2,), (dt2,) = primals, tangents
    k = coef_k(t2)
    switch, slope = _k_slope(t2.dtype)
    small = t2 < switch
    s = jnp.where(small, jnp.ones_like(t2), t2)  # the rational branch's safe θ²
    direct = (1 - 12 * k + 4 * s * k * k) / (8 * s)
    return k, jnp.where(small, _poly(t2, slope), direct) * dt2


@functools.cache
def _k_series_derivative(order: int, f64: bool) -> tuple[float, ...]:
    # The Taylor polynomial of k⁽ⁿ⁾: term by term, from enough terms that the
    # derivative is exact to rounding below the switch.
    coefs = _k_series(((12 if order < 2 else 17) if f64 else 8) + order)
    return tuple(math.perm(j, order) * c for j, c in enumerate(coefs) if j >= order)


def _k_switch(dtype, order: int) -> float:
    # Where k⁽ⁿ⁾ leaves its series for the rational rule: the rule loses about
    # 90/θ² per order, so from the second derivative on it starts at θ = 2.
    return _k_slope(dtype)[0] if order < 2 else 4.0


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def coef_k_derivatives(t2: Float[Array, "*b"], order: int) -> list[Array]:
    """``[k, k', …, k⁽ᵒʳᵈᵉʳ⁾]``: :func:`coef_k` and its derivatives in θ².

    Below a switch each derivative's Taylor polynomial; above it the rational
    rule that coef_k's own derivative follows, ``8s k' = 1 − 12k + 4s k²``
    (``s = θ²``), differentiated n times:
    ``8s k⁽ⁿ⁺¹⁾ = −(12 + 8n) k⁽ⁿ⁾ + 4s (k²)⁽ⁿ⁾ + 4n (k²)⁽ⁿ⁻¹⁾``. The rule
    loses about 90/θ² per order to cancellation, so from the second
    derivative on the switch is at θ = 2 (exact to rounding through the
    fourth, tested against the Bernoulli series). Never the trigonometry.
    Differentiable to any order (a ``custom_jvp``: the derivative of the
    list is the next longer list's tail, one more order, not the rule traced
    through nested forward mode); the double ``where`` keeps it grad-safe.

    Args:
        t2: θ², any shape.
        order: the highest derivative, an int ≥ 0 (static).

    Returns:
        ``order + 1`` arrays of ``t2``'s shape.

    Raises:
        ValueError: for a negative or non-integer ``order``.
    """
    if not isinstance(order, int) or order < 0:
        raise ValueError(
            f"coef_k_derivatives: order must be an int >= 0, got {order!r}"
        )
    k = coef_k(t2)
    f64 = jnp.finfo(t2.dtype).bits >= 64
    s = jnp.where(t2 < 1.0, jnp.ones_like(t2), t2)  # safe θ² below every switch
    ks, sq = [k], [k * k]  # k⁽ʲ⁾ and (k²)⁽ʲ⁾ on the rational branch
    out = [k]
    for n in range(order):
        rhs = -(12 + 8 * n) * ks[n] + 4 * s * sq[n]
        rhs = rhs + (1 if n == 0 else 4 * n * sq[n - 1])
        ks.append(rhs / (8 * s))
        m = n + 1
        if m < order:
            sq.append(sum(math.comb(m, i) * ks[i] * ks[m - i] for i in range(m + 1)))
        small = t2 < _k_switch(t2.dtype, m)
        out.append(jnp.where(small, _poly(t2, _k_series_derivative(m, f64)), ks[m]))
    return out


@coef_k_derivatives.defjvp
def _coef_k_derivatives_jvp(order, primals, tangents):
    (t2,), (dt2,) = primals, tangents
    ks = coef_k_derivatives(t2, order + 1)
    return ks[:-1], [kd * dt2 for kd in ks[1:]]


# -- the family, evaluated together (module docstring) ------------------------
# Beyond θ = 4 the Taylor series of F_n (n ≥ 5) needs more than 14 terms; from
# there the upward recurrence loses at most a factor (n+1)(n+2)/θ² per step.
_TAIL_SWITCH = 16.0
_TAIL_TERMS = 14
_HEAD_TERMS = 6  # F_1 … F_4 switch to their direct formulas at small_angle_threshold

#: Members every closed form asks for (Φ needs F_2 … F_5): one size per
#: program, so that the evaluations at one angle are one computation.
FAMILY_SIZE = 5


@functools.cache
def _table(K: int) -> tuple[tuple[float, ...], ...]:
    # Column k holds the θ^{2k} coefficients (−1)^k/(2k+n)! of F_1 … F_K,
    # zero past a member's own number of terms (Horner then starts there).
    rows = []
    for n in range(1, K + 1):
        terms = _HEAD_TERMS if n <= 4 else _TAIL_TERMS
        rows.append(
            [
                (-1) ** k / math.factorial(2 * k + n) if k < terms else 0.0
                for k in range(_TAIL_TERMS)
            ]
        )
    return tuple(zip(*rows, strict=True))


def _values(t2: Array, K: int) -> Array:
    # Members are columns of one (*b, K) array, each picking its branch by a
    # constant mask (no per-member slices and stack): fewer kernels.
    thr = small_angle_threshold(t2.dtype)
    s = t2[..., None]
    small = s < thr * thr
    big = s > _TAIL_SWITCH
    member = np.arange(1, K + 1)
    x = jnp.where(big, 0, s)
    cols = _table(K)
    taylor = jnp.zeros_like(x) + jnp.asarray(cols[-1], t2.dtype)
    for c in cols[-2::-1]:
        taylor = taylor * x + jnp.asarray(c, t2.dtype)
    # F_1 … F_4: the direct formulas above the threshold (a dummy angle below it).
    t = jnp.sqrt(jnp.where(small, jnp.ones_like(s), s))
    sn, cs = jnp.sin(t), jnp.cos(t)
    direct = (
        sn / t,
        (1 - cs) / (t * t),
        (t - sn) / (t * t * t),
        (t * t + 2 * cs - 2) / (2 * t**4),
    )
    pick = direct[min(K, 4) - 1]
    for n in range(min(K, 4) - 1, 0, -1):
        pick = jnp.where(member == n, direct[n - 1], pick)
    out = jnp.where(small, taylor, pick)
    if K > 4:
        # F_5 …: Taylor up to θ = 4, the upward recurrence beyond.
        sb = jnp.where(big, s, _TAIL_SWITCH)
        tb = jnp.sqrt(sb)
        chain = {1: jnp.sin(tb) / tb, 2: 2 * jnp.sin(tb / 2) ** 2 / sb}
        for j in range(1, K - 1):
            chain[j + 2] = (1 / math.factorial(j) - chain[j]) / sb
        tail = chain[K]
        for n in range(K - 1, 4, -1):
            tail = jnp.where(member == n, chain[n], tail)
        out = jnp.where(member <= 4, out, jnp.where(big, tail, taylor))
    return out


@functools.cache
def family_upto(K: int):
    """``(F_1(s), …, F_K(s))`` stacked on a new last axis, one evaluation.

    Differentiable to any order: the derivative is ``(n F_{n+2} − F_{n+1})/2``
    from ``family_upto(K + 2)`` (module docstring). A ``jax.jit``: traced once
    per shape and dtype.

    Args:
        K: the number of members, a Python int ≥ 1.

    Returns:
        The function ``(*b) → (*b, K)`` of ``s = θ²``.
    """
    if not isinstance(K, int) or K < 1:
        raise ValueError(f"family_upto: K must be an int >= 1, got {K!r}")

    @jax.custom_jvp
    def f(t2):
        # Materialised once: the coefficients feed every closed form at the
        # point, and XLA would recompute them inside each consumer's kernel.
        return jax.lax.optimization_barrier(_values(t2, K))

    @f.defjvp
    def _jvp(primals, tangents):
        (t2,), (dt2,) = primals, tangents
        F = family_upto(K + 2)(t2)
        n = np.arange(1, K + 1).astype(t2.dtype)
        dF = (n * F[..., 2 : K + 2] - F[..., 1 : K + 1]) / 2
        return F[..., :K], dF * dt2[..., None]

    f.__name__ = f"family_upto_{K}"
    return jax.jit(f)


def coefficients(t2: Float[Array, "*b"]) -> Float[Array, "*b K"]:
    """``F_1 … F_FAMILY_SIZE`` at ``θ²``: the shared evaluation closed forms use."""
    return family_upto(FAMILY_SIZE)(t2)


def family(n: int):
    """``F_n(s) = Σ_k (−s)^k / (2k + n)!`` as a function of ``s = θ²``, for n ≥ 1.

    ``F_1 … F_4`` are :func:`sinc`, :func:`one_minus_cos_over_sq`,
    :func:`sin_residual_over_cube` and :func:`coef_d`. Every member is
    differentiable to any order through ``F_n' = (n F_{n+2} − F_{n+1}) / 2``.

    Args:
        n: the member, a Python int ≥ 1.

    Returns:
        The elementwise function ``(*b) → (*b)``.
    """
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"family: the member n must be an int >= 1, got F_{n}")
    K = max(n, FAMILY_SIZE)

    def member(t2):
        return family_upto(K)(jnp.asarray(t2))[..., n - 1]

    member.__name__ = f"F_{n}"
    return member


def sinc(t2: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """``sin θ / θ`` as a function of ``θ²`` (``F_1``)."""
    return coefficients(jnp.asarray(t2))[..., 0]


def one_minus_cos_over_sq(t2: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """``(1 − cos θ) / θ²`` as a function of ``θ²`` (``F_2``)."""
    return coefficients(jnp.asarray(t2))[..., 1]


def sin_residual_over_cube(t2: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """``(θ − sin θ) / θ³`` as a function of ``θ²`` (``F_3``)."""
    return coefficients(jnp.asarray(t2))[..., 2]


def coef_d(t2: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """``(θ² + 2 cos θ − 2) / (2 θ⁴)`` as a function of ``θ²`` (``F_4``)."""
    return coefficients(jnp.asarray(t2))[..., 3]


def coef_e_from(F: Float[Array, "*b K"]) -> Float[Array, "*b"]:
    """``coef_e`` from evaluated members: ``(F_4 − 3 F_5) / 2``."""
    return (F[..., 3] - 3 * F[..., 4]) / 2


def coef_e(t2: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """``(2θ − 3 sin θ + θ cos θ) / (2 θ⁵)`` as a function of ``θ²``: ``(F_4 − 3F_5)/2``."""
    return coef_e_from(coefficients(jnp.asarray(t2)))
