"""SO(3) building blocks: skew matrices, the rotation exp/log, Jacobian pieces.

Rotation vectors ω ∈ ℝ³, rotations R as 3x3 matrices; everything broadcasts
over leading axes. The logarithm goes through a unit quaternion (Shepperd's
branch choice) and ``θ = 2 atan2(|q_v|, q_w)``: unlike ``arccos((tr R − 1)/2)``
this has a finite derivative at θ = π, and the axis comes out well conditioned
there, so ``log`` and its gradient are usable right up to and including π.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from se3jax.lie import taylor as tl

__all__ = [
    "quat_exp",
    "quat_from_matrix",
    "quat_log",
    "quat_mul",
    "skew",
    "so3_exp",
    "so3_log",
    "unskew",
]


def skew(w: Float[Array, "*b 3"]) -> Float[Array, "*b 3 3"]:
    """The matrix ŵ with ``ŵ x = w × x``."""
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [
            jnp.stack([o, -z, y], axis=-1),
            jnp.stack([z, o, -x], axis=-1),
            jnp.stack([-y, x, o], axis=-1),
        ],
        axis=-2,
    )


def unskew(m: Float[Array, "*b 3 3"]) -> Float[Array, "*b 3"]:
    """The vector of the skew part of ``m`` (exact inverse of :func:`skew`)."""
    return 0.5 * jnp.stack(
        [
            m[..., 2, 1] - m[..., 1, 2],
            m[..., 0, 2] - m[..., 2, 0],
            m[..., 1, 0] - m[..., 0, 1],
        ],
        axis=-1,
    )


def sq_norm(w: Float[Array, "*b 3"]) -> Float[Array, "*b"]:
    """``w · w`` (θ², smooth everywhere unlike θ)."""
    return jnp.sum(w * w, axis=-1)


def eye_like(x: Array, n: int = 3) -> Array:
    """An identity of size n with the dtype of ``x``, broadcastable to ``x``."""
    return jnp.eye(n, dtype=x.dtype)


def so3_exp(w: Float[Array, "*b 3"]) -> Float[Array, "*b 3 3"]:
    """Rodrigues: ``exp(ŵ) = I + (sin θ/θ) ŵ + ((1 − cos θ)/θ²) ŵ²``."""
    t2 = sq_norm(w)
    W = skew(w)
    F = tl.coefficients(t2)[..., None, None, :]
    return eye_like(w) + F[..., 0] * W + F[..., 1] * (W @ W)


def quat_from_matrix(R: Float[Array, "*b 3 3"]) -> Float[Array, "*b 4"]:
    """Unit quaternion ``(w, x, y, z)`` with ``w ≥ 0`` of a rotation matrix.

    Shepperd's method: of the four algebraically equivalent formulas, use the one
    whose pivot (``4q_i²``) is largest, so the division is always by a number
    ≥ 1. The other three are evaluated with a clamped square root so that their
    (discarded) derivatives stay finite.
    """
    r00, r11, r22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = r00 + r11 + r22
    d21 = R[..., 2, 1] - R[..., 1, 2]
    d02 = R[..., 0, 2] - R[..., 2, 0]
    d10 = R[..., 1, 0] - R[..., 0, 1]
    s10 = R[..., 1, 0] + R[..., 0, 1]
    s02 = R[..., 0, 2] + R[..., 2, 0]
    s21 = R[..., 2, 1] + R[..., 1, 2]
    pivots = jnp.stack(
        [1 + tr, 1 + 2 * r00 - tr, 1 + 2 * r11 - tr, 1 + 2 * r22 - tr], -1
    )
    # Each candidate is (4q_i²) scaled: q = candidate / (2 sqrt(pivot)).
    cand = jnp.stack(
        [
            jnp.stack([1 + tr, d21, d02, d10], -1),
            jnp.stack([d21, 1 + 2 * r00 - tr, s10, s02], -1),
            jnp.stack([d02, s10, 1 + 2 * r11 - tr, s21], -1),
            jnp.stack([d10, s02, s21, 1 + 2 * r22 - tr], -1),
        ],
        -2,
    )
    k = jnp.argmax(pivots, axis=-1)
    piv = jnp.take_along_axis(pivots, k[..., None], axis=-1)
    row = jnp.take_along_axis(cand, k[..., None, None], axis=-2)[..., 0, :]
    q = row / (2 * jnp.sqrt(jnp.maximum(piv, jnp.finfo(R.dtype).tiny)))
    return jnp.where(q[..., :1] < 0, -q, q)


def so3_log(R: Float[Array, "*b 3 3"]) -> Float[Array, "*b 3"]:
    """Rotation vector ω with ``exp(ω̂) = R`` and ``|ω| ≤ π``.

    At exactly θ = π both ±ω are logarithms; the sign follows the quaternion
    with ``q_w ≥ 0`` (at ``q_w = 0`` the one Shepperd's branch returns).
    """
    return quat_log(quat_from_matrix(R))


def quat_log(q: Float[Array, "*b 4"]) -> Float[Array, "*b 3"]:
    """Rotation vector of a unit quaternion ``(w, x, y, z)``, ``|ω| ≤ π``.

    ``q`` and ``−q`` are the same rotation: the one with ``w ≥ 0`` is used.
    Grad-safe at the identity (a series branch) and up to π.
    """
    q = jnp.where(q[..., :1] < 0, -q, q)
    qw, qv = q[..., 0], q[..., 1:]
    n2 = sq_norm(qv)
    # ω = (2 atan2(n, w) / n) q_v; near n = 0 use atan(x)/x = Σ (−x²)^k/(2k+1)
    # with x = n / w (w ≈ 1 there).
    # atan2(n, w)/n itself has no cancellation; only its derivatives lose
    # eps/n², hence a smaller switch-over than the other coefficients.
    thr = 0.03 if jnp.finfo(q.dtype).bits >= 64 else 0.3
    small = n2 < thr * thr
    n_safe = jnp.sqrt(jnp.where(small, jnp.ones_like(n2), n2))
    w_safe = jnp.where(small, qw, jnp.ones_like(qw))
    direct = 2 * jnp.arctan2(n_safe, qw) / n_safe
    x2 = n2 / jnp.where(small, w_safe * w_safe, jnp.ones_like(qw))
    series = (2 / w_safe) * (
        1 + x2 * (-1 / 3 + x2 * (1 / 5 + x2 * (-1 / 7 + x2 * (1 / 9 - x2 / 11))))
    )
    f = jnp.where(small, series, direct)
    return f[..., None] * qv


def quat_exp(w: Float[Array, "*b 3"]) -> Float[Array, "*b 4"]:
    """Unit quaternion ``(cos(θ/2), sin(θ/2) ω/θ)`` of a rotation vector (grad-safe)."""
    s = 0.25 * sq_norm(w)  # (θ/2)²
    F = tl.coefficients(s)  # sin x / x = F_1(x²), 1 − cos x = x² F_2(x²)
    return jnp.concatenate([(1 - s * F[..., 1])[..., None], 0.5 * F[..., :1] * w], -1)


def quat_mul(a: Float[Array, "*b 4"], b: Float[Array, "*b 4"]) -> Float[Array, "*b 4"]:
    """Hamilton product: the quaternion of ``R(a) R(b)``."""
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - jnp.sum(av * bv, -1, keepdims=True)
    v = aw * bv + bw * av + jnp.cross(av, bv)
    return jnp.concatenate([w, v], -1)
