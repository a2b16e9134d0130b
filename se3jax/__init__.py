"""se3jax: interpolating and optimising rigid-body motions on SE(3), in JAX.

Both methods of Žefran & Kumar, "Two methods for interpolating rigid body
motions": the bi-invariant exponential-map spline and minimum-acceleration
motions under a left-invariant metric, and minimum-jerk motions. Poses are ``(..., 4, 4)`` matrices,
twists are body twists ordered ``(ω, v)``.
"""

from se3jax import lie
from se3jax._methods.expmap import expmap_spline
from se3jax._methods.geodesic import geodesic_path
from se3jax._methods.minaccel import min_accel
from se3jax._methods.minjerk import min_jerk
from se3jax._model.keyframes import Keyframes
from se3jax._model.metrics import (
    Klein,
    LeftInvariant,
    Metric,
    ParkBrockett,
    ProductMetric,
)
from se3jax._model.ragged import stack, unstack
from se3jax._model.trajectory import Trajectory
from se3jax._model.validate import describe_fault
from se3jax._solver.results import RESULTS, Statistics
from se3jax._util.compile import compiler_options

__version__ = "0.1.0"

__all__ = [
    "RESULTS",
    "Keyframes",
    "Klein",
    "LeftInvariant",
    "Metric",
    "ParkBrockett",
    "ProductMetric",
    "Statistics",
    "Trajectory",
    "compiler_options",
    "describe_fault",
    "expmap_spline",
    "geodesic_path",
    "lie",
    "min_accel",
    "min_jerk",
    "stack",
    "unstack",
]
