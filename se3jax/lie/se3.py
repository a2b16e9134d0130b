"""SE(3) in closed form: exp, log, adjoints and the Jacobians of exp.

Conventions (README.md, "Conventions"): a pose is a 4x4 homogeneous matrix
``[[R, p], [0, 1]]``; a twist is ``ξ = (ω, v)`` (rotation first, as in the
paper) with ``hat(ξ) = [[ω̂, v], [0, 0]]``. ``dexp`` is the *right* Jacobian
Φ: the body velocity of ``exp(ξ(t))`` is ``exp(ξ)⁻¹ d/dt exp(ξ) = Φ(ξ) ξ̇``.
All functions broadcast over leading axes and are safe under ``jit``, ``vmap``
and every order of autodiff in float32 and float64.

Why not jaxlie underneath: jaxlie stores rotations as quaternions and orders its
tangent ``(v, ω)``; our contract is matrices and ``(ω, v)``, and the minimum-
acceleration solver needs closed-form right Jacobians, their inverses and their
directional derivatives with dtype-aware Taylor branches, which jaxlie does not
provide (its Jacobians are obtained by autodiff), and its small-angle branch of exp takes ``V ≈ R`` below |ω| = 1e-5 (an
O(|ω||v|) error: the ω̂ coefficient of V is ½, not 1). jaxlie is used at the
boundary only: ``SE3`` objects are accepted and can
be returned (``se3jax.lie.to_jaxlie`` / ``from_jaxlie``).
"""

from __future__ import annotations

import warnings

import jax.numpy as jnp
from jaxtyping import Array, Float

from se3jax.lie import taylor as tl
from se3jax.lie.so3 import eye_like, skew, so3_log, sq_norm, unskew

__all__ = [
    "Ad",
    "ad",
    "adjoint",
    "dexp",
    "dexp_inv",
    "exp",
    "hat",
    "inverse",
    "log",
    "vee",
]


def _check_last(x: Array, shapes: tuple[tuple[int, ...], ...], name: str, fn: str):
    x = jnp.asarray(x)
    for s in shapes:
        if x.shape[x.ndim - len(s) :] == s and x.ndim >= len(s):
            return x
    want = " or ".join("(..., " + ", ".join(map(str, s)) + ")" for s in shapes)
    raise ValueError(f"{fn}: {name} must have shape {want}, got {x.shape}")


def _check_float(x: Array, name: str, fn: str) -> Array:
    if not jnp.issubdtype(x.dtype, jnp.floating):
        raise ValueError(f"{fn}: {name} must be a floating array, got dtype {x.dtype}")
    return x


def _twist(xi, fn: str) -> Array:
    return _check_float(_check_last(xi, ((6,),), "xi", fn), "xi", fn)


def _pose(T, fn: str) -> Array:
    return _check_float(_check_last(T, ((4, 4),), "T", fn), "T", fn)


def hat(xi: Float[Array, "*b k"]) -> Float[Array, "*b n n"]:
    """Matrix form of a twist or a rotation vector.

    Args:
        xi: a twist ``(..., 6)`` ordered ``(ω, v)``, or a rotation vector ``(..., 3)``.

    Returns:
        ``(..., 4, 4)`` ``[[ω̂, v], [0, 0]]`` for a twist, ``(..., 3, 3)`` ω̂ otherwise.
    """
    xi = _check_last(xi, ((6,), (3,)), "xi", "hat")
    if xi.shape[-1] == 3:
        return skew(xi)
    top = jnp.concatenate([skew(xi[..., :3]), xi[..., 3:, None]], axis=-1)
    return jnp.concatenate([top, jnp.zeros_like(top[..., :1, :])], axis=-2)


def vee(m: Float[Array, "*b n n"]) -> Float[Array, "*b k"]:
    """Inverse of :func:`hat`: ``(..., 4, 4) → (..., 6)`` or ``(..., 3, 3) → (..., 3)``."""
    m = _check_last(m, ((4, 4), (3, 3)), "m", "vee")
    if m.shape[-1] == 3:
        return unskew(m)
    return jnp.concatenate([unskew(m[..., :3, :3]), m[..., :3, 3]], axis=-1)


def compose(R: Array, p: Array) -> Array:
    top = jnp.concatenate([R, p[..., None]], axis=-1)
    bottom = jnp.zeros_like(top[..., :1, :]).at[..., 0, 3].set(1)
    return jnp.concatenate([top, bottom], axis=-2)


def exp(xi: Float[Array, "*b 6"]) -> Float[Array, "*b 4 4"]:
    """Group exponential ``exp(hat(ξ))`` in closed form.

    Args:
        xi: twist ``(..., 6)``, ``(ω, v)``.

    Returns:
        ``(..., 4, 4)`` pose ``[[exp(ω̂), V(ω) v], [0, 1]]``, V the left SO(3) Jacobian.
    """
    xi = _twist(xi, "exp")
    w, v = xi[..., :3], xi[..., 3:]
    t2 = sq_norm(w)
    W = skew(w)
    W2 = W @ W
    F = tl.coefficients(t2)[..., None, None, :]
    a, b, c = F[..., 0], F[..., 1], F[..., 2]
    R = eye_like(w) + a * W + b * W2  # Rodrigues, from the same coefficients
    V = eye_like(w) + b * W + c * W2
    return compose(R, jnp.einsum("...ij,...j->...i", V, v))


def log(T: Float[Array, "*b 4 4"]) -> Float[Array, "*b 6"]:
    """Group logarithm: the twist ξ with ``exp(ξ) = T`` and rotation angle ≤ π.

    At a rotation of exactly π the screw is ambiguous (±ω); see :func:`so3_log`
    for the sign taken. The translation part is well defined there.

    Args:
        T: pose ``(..., 4, 4)``.

    Returns:
        twist ``(..., 6)``, ``(ω, v)``.
    """
    T = _pose(T, "log")
    R, p = T[..., :3, :3], T[..., :3, 3]
    w = so3_log(R)
    t2 = sq_norm(w)
    W = skew(w)
    k = tl.coef_k(t2)[..., None, None]
    Vinv = eye_like(w) - 0.5 * W + k * (W @ W)
    return jnp.concatenate([w, jnp.einsum("...ij,...j->...i", Vinv, p)], axis=-1)


def inverse(T: Float[Array, "*b 4 4"]) -> Float[Array, "*b 4 4"]:
    """Inverse pose ``[[Rᵀ, −Rᵀp], [0, 1]]`` (exact, no matrix inversion)."""
    T = _pose(T, "inverse")
    Rt = jnp.swapaxes(T[..., :3, :3], -1, -2)
    return compose(Rt, -jnp.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def _blocks(a: Array, b: Array, c: Array) -> Array:
    # [[a, 0], [b, c]] as a 6x6.
    top = jnp.concatenate([a, jnp.zeros_like(a)], axis=-1)
    return jnp.concatenate([top, jnp.concatenate([b, c], axis=-1)], axis=-2)


def adjoint(T: Float[Array, "*b 4 4"]) -> Float[Array, "*b 6 6"]:
    """Adjoint of a pose, ``Ad_T ξ = vee(T hat(ξ) T⁻¹)``: ``[[R, 0], [p̂R, R]]``.

    Maps body twists in the frame of ``T`` to twists in the frame ``T`` is
    expressed in. Raises ``ValueError`` if ``T`` is not ``(..., 4, 4)``.
    """
    T = _pose(T, "adjoint")
    R, p = T[..., :3, :3], T[..., :3, 3]
    return _blocks(R, skew(p) @ R, R)


def Ad(T: Float[Array, "*b 4 4"]) -> Float[Array, "*b 6 6"]:
    """Deprecated name of :func:`adjoint` (it differed from ``ad`` by case only)."""
    warnings.warn(
        "se3jax.lie.Ad is deprecated; use se3jax.lie.adjoint",
        DeprecationWarning,
        stacklevel=2,
    )
    return adjoint(T)


def ad(xi: Float[Array, "*b 6"]) -> Float[Array, "*b 6 6"]:
    """Adjoint of a twist, ``ad_ξ η = [ξ, η]``: ``[[ω̂, 0], [v̂, ω̂]]``."""
    xi = _twist(xi, "ad")
    W = skew(xi[..., :3])
    return _blocks(W, skew(xi[..., 3:]), W)


def _outer(a: Array, b: Array) -> Array:
    return a[..., :, None] * b[..., None, :]


def _jacobian_parts(xi: Array):
    """SO(3) right Jacobian, its inverse, and the coupling block Q_r of Φ."""
    w, v = xi[..., :3], xi[..., 3:]
    t2 = sq_norm(w)
    wv = jnp.sum(w * v, -1)[..., None, None]
    W, Vh = skew(w), skew(v)
    eye = eye_like(w)
    # Products of skew matrices reduced to outer products (element-wise, no
    # 3x3 matmuls): ŵ² = wwᵀ − θ²I, ŵv̂ = vwᵀ − (w·v)I, ŵv̂ŵ = −(w·v)ŵ.
    W2 = _outer(w, w) - t2[..., None, None] * eye
    F = tl.coefficients(t2)[..., None, None, :]
    b, c, d, e = F[..., 1], F[..., 2], F[..., 3], tl.coef_e_from(F)
    k = tl.coef_k(t2)[..., None, None]
    Jr = eye - b * W + c * W2
    Jr_inv = eye + 0.5 * W + k * W2
    u = jnp.cross(w, v)
    # Barfoot's Q(ρ, φ) evaluated at (−v, −ω): the right Jacobian is the left one
    # at −ξ; odd-degree terms flip sign. In outer products:
    # ŵv̂ + v̂ŵ − ŵv̂ŵ = vwᵀ + wvᵀ − 2(w·v)I + (w·v)ŵ,
    # ŵ²v̂ + v̂ŵ² − 3ŵv̂ŵ = w(w×v)ᵀ − (w×v)wᵀ − 2θ²v̂ + 3(w·v)ŵ,
    # ŵv̂ŵ·ŵ + ŵ·ŵv̂ŵ = −2(w·v)ŵ².
    Q = (
        -0.5 * Vh
        + c * (_outer(v, w) + _outer(w, v) - 2 * wv * eye + wv * W)
        - d * (_outer(w, u) - _outer(u, w) - 2 * t2[..., None, None] * Vh + 3 * wv * W)
        - 2 * e * wv * W2
    )
    return Jr, Jr_inv, Q


def dexp(xi: Float[Array, "*b 6"]) -> Float[Array, "*b 6 6"]:
    """Right Jacobian Φ(ξ) of exp: body velocity of ``exp(ξ(t))`` is ``Φ(ξ) ξ̇``.

    ``Φ(ξ) = Σ_k (−ad_ξ)^k / (k+1)!``, in closed form ``[[J_r(ω), 0], [Q_r, J_r(ω)]]``.

    Args:
        xi: twist ``(..., 6)``.

    Returns:
        ``(..., 6, 6)``.
    """
    xi = _twist(xi, "dexp")
    Jr, _, Q = _jacobian_parts(xi)
    return _blocks(Jr, Q, Jr)


def dexp_inv(xi: Float[Array, "*b 6"]) -> Float[Array, "*b 6 6"]:
    """Inverse right Jacobian Φ(ξ)⁻¹ in closed form (singular only at |ω| = 2π).

    Args:
        xi: twist ``(..., 6)``.

    Returns:
        ``(..., 6, 6)`` with ``dexp(ξ) @ dexp_inv(ξ) = I``.
    """
    xi = _twist(xi, "dexp_inv")
    _, Ji, Q = _jacobian_parts(xi)
    return _blocks(Ji, -Ji @ Q @ Ji, Ji)
