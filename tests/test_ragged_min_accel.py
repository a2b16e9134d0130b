"""Ragged batches through min_accel, Gauss–Newton on hermite (and quintic) elements: a padded
member's result equals its own unpadded solve (fixtures: tests/ragged.py).
Other solvers: test_ragged_solvers.py; gradients: test_ragged_gradient.py.

Each distinct keyframe count is a compilation of a whole solver, so these
batches draw from few lengths.
Solving in chunks (``batch_chunk``) is checked here too, on the same
compilations: the padded batches are chunked, the individual solves are not.
"""

import pytest
from ragged import SHORT, WIDE, compare_with_individual, ragged_sets

import se3jax as sj


@pytest.mark.slow
@pytest.mark.parametrize("twists", [True, False], ids=["clamped", "natural"])
def test_min_accel_hermite_ragged_batch_of_256(twists):
    # The padded batch is also solved in chunks (batch_chunk = 96: three chunks
    # of 86, two padding members): a member's result may depend on neither.
    # Natural ends draw from two lengths (one segment padded by one keyframe,
    # and no padding): each length is a compilation, and the wide padding is
    # the clamped case's.
    sets = ragged_sets(256, WIDE if twists else SHORT, twists=twists, seed=1)
    worst = compare_with_individual(
        sets,
        lambda k: sj.min_accel(k, certify=False),
        1e-9,
        info_keys=("converged", "iterations"),
        batched_solve=lambda k: sj.min_accel(k, certify=False, batch_chunk=96),
    )
    print(f"hermite {twists}: max relative pose difference {worst:.2e}")


@pytest.mark.slow
def test_min_accel_quintic_ragged_batch():
    # One segment padded by one keyframe, and no padding: the twist rates of
    # the padded nodes are fixed at rest and never evaluated.
    sets = ragged_sets(8, SHORT, twists=True, seed=2)
    worst = compare_with_individual(
        sets,
        lambda k: sj.min_accel(k, scheme="quintic"),
        1e-9,
        info_keys=("converged", "iterations"),
    )
    print(f"quintic: max relative pose difference {worst:.2e}")
