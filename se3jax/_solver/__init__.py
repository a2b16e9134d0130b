"""Solvers on a discretised energy: the RESULTS enumeration, Gauss–Newton and
Newton (init / step / terminate over one loop), the optax / jaxopt baselines,
and the implicit gradient at an optimum.

Built on ``se3jax._linalg``; knows nothing of SE(3), keyframes or metrics.
"""
