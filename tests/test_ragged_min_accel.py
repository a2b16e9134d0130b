"""Ragged batches through min_accel: every solver's result (and gradient) for a
padded member equals its own unpadded solve (fixtures: tests/ragged.py).

Each distinct keyframe count is a compilation of a whole solver, so these
batches draw from few lengths (Newton, the costliest to compile, from two).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_keyframes
from ragged import NARROW, WIDE, compare_with_individual, ragged_sets

import se3jax as sj


@pytest.mark.slow
@pytest.mark.parametrize("twists", [True, False], ids=["clamped", "natural"])
def test_min_accel_hermite_ragged_batch_of_256(twists):
    sets = ragged_sets(256, WIDE, twists=twists, seed=1)
    worst = compare_with_individual(
        sets,
        lambda k: sj.min_accel(k, certify=False),
        1e-9,
        info_keys=("converged", "iterations"),
    )
    print(f"hermite {twists}: max relative pose difference {worst:.2e}")


@pytest.mark.slow
def test_min_accel_fd_ragged():
    sets = ragged_sets(24, NARROW, twists=False, seed=2)
    worst = compare_with_individual(
        sets,
        lambda k: sj.min_accel(k, scheme="fd", samples_per_segment=8),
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


@pytest.mark.slow
def test_gradient_of_padded_member_equals_unpadded():
    kf = random_keyframes(5, n=3)
    padded = jax.tree.map(lambda x: x[0], sj.stack([kf], pad_to=5))
    ts = jnp.linspace(kf.times[0], kf.times[-1], 17)

    def loss(poses, times, metric, valid):
        k = sj.Keyframes(poses, times, kf.twist_start, kf.twist_end, valid=valid)
        tr = sj.min_accel(k, metric, certify=False)
        return jnp.sum(jnp.sin(tr.pose(ts)[:, :3]) ** 2)

    grad = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))
    metric = sj.ParkBrockett(1.2, 0.8)
    gp, gt, gm = grad(kf.poses, kf.times, metric, None)
    gpp, gtp, gmp = grad(padded.poses, padded.times, metric, padded.valid)
    np.testing.assert_allclose(gpp[:3], gp, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(gtp[:3], gt, rtol=1e-7, atol=1e-9)
    np.testing.assert_array_equal(gpp[3:], 0)
    np.testing.assert_allclose(gmp.alpha, gm.alpha, rtol=1e-7)
    np.testing.assert_allclose(gmp.beta, gm.beta, rtol=1e-7)
