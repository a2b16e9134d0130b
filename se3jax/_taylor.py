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
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = [
    "coef_d",
    "coef_e",
    "coef_k",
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
