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
``F_n' = (n F_{n+2} − F_{n+1}) / 2`` exactly (differentiate the series). Each
function carries that rule as its ``custom_jvp``, so its derivatives of any
order are a few multiply-adds of other members instead of JAX differentiating
both branches, the double ``where`` and the trigonometry. That matters because
the solver's linearisation differentiates Φ's coefficients twice at every
quadrature point and the exact Hessian three times: measured (n = 5, default
m, one problem, four quadrature points per step), the element Jacobians of a Gauss–Newton linearisation run in
1.1–1.6 ms instead of 2.2 and the exact Hessian in 7.3–7.7 ms instead of 13.6,
and third derivatives are accurate to 5e-12 where autodiff of the direct
formulas lost 1.5e-3 near the switch (float32: 2e-5 against 170%).
Members past ``F_4`` occur only in derivatives; they are a 14-term Taylor
polynomial up to θ = 4, above which the upward recurrence
``F_{n+2} = (1/n! − F_n)/s`` from ``F_1``, ``F_2`` is stable. Each function is
also a ``jax.jit``: traced once per shape however often a trace calls it.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = [
    "coef_d",
    "coef_e",
    "coef_k",
    "family",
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


def sinc(t2: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """``sin θ / θ`` as a function of ``θ²``."""
    return _branch(
        t2,
        lambda t: jnp.sin(t) / t,
        (1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800),
    )


def one_minus_cos_over_sq(t2: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """``(1 − cos θ) / θ²`` as a function of ``θ²``."""
    return _branch(
        t2,
        lambda t: (1 - jnp.cos(t)) / (t * t),
        (1 / 2, -1 / 24, 1 / 720, -1 / 40320, 1 / 3628800, -1 / 479001600),
    )


def sin_residual_over_cube(t2: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """``(θ − sin θ) / θ³`` as a function of ``θ²``."""
    return _branch(
        t2,
        lambda t: (t - jnp.sin(t)) / (t * t * t),
        (1 / 6, -1 / 120, 1 / 5040, -1 / 362880, 1 / 39916800, -1 / 6227020800),
    )


def coef_d(t2: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """``(θ² + 2 cos θ − 2) / (2 θ⁴)`` as a function of ``θ²``."""
    return _branch(
        t2,
        lambda t: (t * t + 2 * jnp.cos(t) - 2) / (2 * t**4),
        (1 / 24, -1 / 720, 1 / 40320, -1 / 3628800, 1 / 479001600, -1 / 87178291200),
    )


def coef_e(t2: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """``(2θ − 3 sin θ + θ cos θ) / (2 θ⁵)`` as a function of ``θ²``."""
    return _branch(
        t2,
        lambda t: (2 * t - 3 * jnp.sin(t) + t * jnp.cos(t)) / (2 * t**5),
        (
            1 / 120,
            -1 / 2520,
            1 / 120960,
            -1 / 9979200,
            1 / 1245404160,
            -1 / 217945728000,
        ),
    )


def coef_k(t2: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """``(1 − (θ/2) cot(θ/2)) / θ²`` as a function of ``θ²``.

    The ω̂² coefficient of the inverse SO(3) Jacobian. Written with ``cot(θ/2)``
    rather than ``(1 + cos θ) / (2θ sin θ)`` so that it stays finite at θ = π
    (it is singular only at θ = 2π, outside the range of ``log``).
    """

    def direct(t):
        h = t / 2
        return (1 - h * jnp.cos(h) / jnp.sin(h)) / (t * t)

    return _branch(
        t2,
        direct,
        (1 / 12, 1 / 720, 1 / 30240, 1 / 1209600, 1 / 47900160, 691 / 1307674368000),
    )


# -- closed-form derivatives (module docstring) --------------------------------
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
    return _NAMED[n] if n in _NAMED else _tail(n)


def _family_derivative(n: int, t2: Array) -> Array:
    return (n * family(n + 2)(t2) - family(n + 1)(t2)) / 2


def _with_derivative(fn, derivative):
    fn = jax.custom_jvp(fn)
    fn.defjvp(lambda p, t: (fn(p[0]), derivative(p[0]) * t[0]))
    # jit: traced once per shape and dtype, however often it is called (and
    # differentiated) in a trace; lowered as one function called many times.
    return jax.jit(fn)


# Beyond θ = 4 the Taylor series of F_n (n ≥ 5) needs more than 14 terms; from
# there the upward recurrence loses at most a factor (n+1)(n+2)/θ² per step.
_TAIL_SWITCH = 16.0
_TAIL_TERMS = 14


@functools.cache
def _tail(n: int):
    coefs = tuple((-1) ** k / math.factorial(2 * k + n) for k in range(_TAIL_TERMS))

    def f(t2):
        big = t2 > _TAIL_SWITCH
        s = jnp.where(big, t2, _TAIL_SWITCH)  # the unselected branch stays finite
        t = jnp.sqrt(s)
        j, fj = (1, jnp.sin(t) / t) if n % 2 else (2, 2 * jnp.sin(t / 2) ** 2 / s)
        while j < n:
            fj = (1 / math.factorial(j) - fj) / s
            j += 2
        return jnp.where(big, fj, _poly(jnp.where(big, 0, t2), coefs))

    f.__name__ = f"F_{n}"
    return _with_derivative(f, functools.partial(_family_derivative, n))


sinc = _with_derivative(sinc, functools.partial(_family_derivative, 1))
one_minus_cos_over_sq = _with_derivative(
    one_minus_cos_over_sq, functools.partial(_family_derivative, 2)
)
sin_residual_over_cube = _with_derivative(
    sin_residual_over_cube, functools.partial(_family_derivative, 3)
)
coef_d = _with_derivative(coef_d, functools.partial(_family_derivative, 4))
# coef_e = (F_4 − 3 F_5) / 2, so coef_e' = (7 F_6 − F_5 − 15 F_7) / 4.
coef_e = _with_derivative(
    coef_e, lambda t2: (7 * _tail(6)(t2) - _tail(5)(t2) - 15 * _tail(7)(t2)) / 4
)
_NAMED = {1: sinc, 2: one_minus_cos_over_sq, 3: sin_residual_over_cube, 4: coef_d}
