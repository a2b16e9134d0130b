"""Ragged batches through min_accel with the fd scheme (certified) and Newton
(Klein): a padded member's result, inertia included, equals its own unpadded
solve (fixtures: tests/ragged.py). Each distinct keyframe count is a
compilation of a whole solver, so these batches draw from few lengths (the
certified fd solve, the costliest, from two: one segment padded by one
keyframe, and none).
"""

import pytest
from ragged import SHORT, compare_with_individual, ragged_sets

import se3jax as sj


@pytest.mark.slow
def test_min_accel_fd_ragged():
    sets = ragged_sets(24, SHORT, twists=False, seed=2)
    worst = compare_with_individual(
        sets,
        lambda k: sj.min_accel(k, scheme="fd", samples_per_segment=8, certify=True),
        1e-9,
        info_keys=("converged", "iterations", "inertia"),
    )
    print(f"fd natural: max relative pose difference {worst:.2e}")


@pytest.mark.slow
def test_min_accel_newton_ragged():
    sets = ragged_sets(24, (2, 5), seed=3)
    compare_with_individual(
        sets,
        lambda k: sj.min_accel(k, sj.Klein(), solver="newton"),
        1e-9,
        info_keys=("converged", "iterations", "inertia"),
    )
