"""Value checks that work eagerly (ValueError) and under jit (equinox.error_if)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, PyTree

__all__ = ["as_array", "check_value", "is_concrete"]


def is_concrete(x: ArrayLike) -> bool:
    """True when ``x`` has a value now (not a tracer inside jit/vmap/grad)."""
    return not isinstance(x, jax.core.Tracer)


def as_array(x: ArrayLike, dtype=None) -> Array:
    """``jnp.asarray(x, dtype)``; a host value (Python or NumPy) is placed by
    ``jax.device_put``, which, unlike a conversion, compiles no small program."""
    if isinstance(x, (bool, int, float, complex, np.ndarray, np.generic)):
        return jax.device_put(np.asarray(x, dtype=dtype))
    return jnp.asarray(x, dtype=dtype)


def check_value(x: PyTree, bad: ArrayLike, message: str) -> PyTree:
    """Raise if ``bad`` holds; return ``x`` (tied to the check under jit).

    Eagerly, a concrete ``bad`` raises ``ValueError(message)`` at once. Under a
    transformation the check is staged with ``equinox.error_if``, which raises
    at run time with the same message (an ``EquinoxRuntimeError`` under
    ``equinox.filter_jit``, a ``JaxRuntimeError`` under ``jax.jit``) and, under
    ``vmap``, fails if any member is bad.

    Args:
        x: the pytree of arrays the check guards (returned unchanged).
        bad: boolean array; any True is an error.
        message: what is wrong, naming the argument.

    Returns:
        ``x``.
    """
    if is_concrete(bad):
        if bool(np.any(np.asarray(bad))):
            raise ValueError(message)
        return x
    # Every array leaf carries the check, so none can be used without it.
    return eqx.error_if(x, jnp.any(bad), message)
