"""se3jax: interpolating and optimising rigid-body motions on SE(3), in JAX."""

from se3jax import lie

__version__ = "0.1.0"

__all__ = ["lie"]
