"""SE(3) and SO(3) in se3jax's conventions (public namespace ``se3jax.lie``).

Poses are ``(..., 4, 4)`` homogeneous matrices, twists ``(..., 6)`` ordered
``(ω, v)``. ``dexp`` is the right Jacobian Φ (body velocity of ``exp(ξ(t))`` is
``Φ(ξ) ξ̇``), ``dexp_inv`` its inverse. All closed form, grad-safe at 0 and at π.
"""

from se3jax.lie.interop import (
    as_matrix,
    from_jaxlie,
    to_jaxlie,
    twist_from_jaxlie,
    twist_to_jaxlie,
)
from se3jax.lie.se3 import Ad, ad, adjoint, dexp, dexp_inv, exp, hat, inverse, log, vee
from se3jax.lie.so3 import quat_from_matrix, so3_exp, so3_log

__all__ = [
    "Ad",
    "ad",
    "adjoint",
    "as_matrix",
    "dexp",
    "dexp_inv",
    "exp",
    "from_jaxlie",
    "hat",
    "inverse",
    "log",
    "quat_from_matrix",
    "so3_exp",
    "so3_log",
    "to_jaxlie",
    "twist_from_jaxlie",
    "twist_to_jaxlie",
    "vee",
]
