"""The ``se3jax`` command line (``demo``, ``interpolate``) and its file formats.

An application of the public API (``import se3jax``); nothing in the library
imports it.
"""

from se3jax.cli._main import main

__all__ = ["main"]
