"""Conversions between se3jax's conventions and jaxlie's.

se3jax poses are ``(..., 4, 4)`` matrices and twists are ordered ``(ω, v)``;
jaxlie's ``SE3`` stores ``(qw, qx, qy, qz, x, y, z)`` and orders its tangent
``(v, ω)``. Everything that accepts a pose accepts a ``jaxlie.SE3`` too (via
:func:`as_matrix`); twists cross the boundary with :func:`twist_from_jaxlie` /
:func:`twist_to_jaxlie`, which swap the halves.
"""

from __future__ import annotations

import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, Float

__all__ = [
    "as_matrix",
    "from_jaxlie",
    "to_jaxlie",
    "twist_from_jaxlie",
    "twist_to_jaxlie",
]


def as_matrix(pose) -> Array:
    """A pose as a ``(..., 4, 4)`` array: jaxlie ``SE3`` objects are converted."""
    if isinstance(pose, jaxlie.SE3):
        return pose.as_matrix()
    return jnp.asarray(pose)


def from_jaxlie(pose: jaxlie.SE3) -> Float[Array, "*b 4 4"]:
    """``(..., 4, 4)`` matrix of a jaxlie ``SE3`` (with any batch axes)."""
    if not isinstance(pose, jaxlie.SE3):
        raise ValueError(
            f"from_jaxlie: pose must be a jaxlie.SE3, got {type(pose).__name__}"
        )
    return pose.as_matrix()


def to_jaxlie(T: Float[Array, "*b 4 4"]) -> jaxlie.SE3:
    """jaxlie ``SE3`` of a ``(..., 4, 4)`` pose matrix."""
    T = jnp.asarray(T)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"to_jaxlie: T must have shape (..., 4, 4), got {T.shape}")
    return jaxlie.SE3.from_matrix(T)


def twist_to_jaxlie(xi: Float[Array, "*b 6"]) -> Float[Array, "*b 6"]:
    """se3jax twist ``(ω, v)`` → jaxlie tangent ``(v, ω)``."""
    xi = jnp.asarray(xi)
    if xi.shape[-1:] != (6,):
        raise ValueError(
            f"twist_to_jaxlie: xi must have shape (..., 6), got {xi.shape}"
        )
    return jnp.concatenate([xi[..., 3:], xi[..., :3]], axis=-1)


def twist_from_jaxlie(tangent: Float[Array, "*b 6"]) -> Float[Array, "*b 6"]:
    """jaxlie tangent ``(v, ω)`` → se3jax twist ``(ω, v)``."""
    tangent = jnp.asarray(tangent)
    if tangent.shape[-1:] != (6,):
        raise ValueError(
            f"twist_from_jaxlie: tangent must have shape (..., 6), got {tangent.shape}"
        )
    return jnp.concatenate([tangent[..., 3:], tangent[..., :3]], axis=-1)
