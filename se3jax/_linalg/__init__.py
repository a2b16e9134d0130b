"""Linear algebra: block-banded operators (solve, Cholesky, LDLᵀ inertia) and banded Jacobians.

Imports nothing from se3jax but itself.
"""
