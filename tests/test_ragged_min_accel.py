"""Ragged batches through min_accel: every solver's result (and gradient) for a
padded member equals its own unpadded solve (fixtures: tests/ragged.py).

Each distinct keyframe count is a compilation of a whole solver, so these
batches draw from few lengths (Newton, the costliest to compile, from two).
Solving in chunks (``batch_chunk``) is checked here too, on the same
compilations: the padded batches are chunked, the individual solves are not.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_keyframes
from ragged import NARROW, SHORT, WIDE, compare_with_individual, ragged_sets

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
def test_min_accel_fd_ragged():
    sets = ragged_sets(24, NARROW, twists=False, seed=2)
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


@pytest.mark.slow
def test_gradient_through_a_padded_chunked_batch():
    # Five sets of 3 keyframes, padded to 5 and solved in chunks of 2 (three
    # chunks, one padding member), against the plain batch: the gradient with
    # respect to every real pose, time and the metric is the same, and zero on
    # the padded poses.
    sets = [random_keyframes(5 + i, n=3) for i in range(5)]
    plain = jax.tree.map(lambda *xs: jnp.stack(xs), *sets)
    padded = sj.stack(sets, pad_to=5)
    s = jnp.linspace(0.0, 1.0, 17)

    def loss(poses, times, metric, valid, chunk):
        kf = sj.Keyframes(poses, times, plain.twist_start, plain.twist_end, valid=valid)

        def one(k):
            tr = sj.min_accel(k, metric, certify=False, batch_chunk=chunk)
            P = tr.pose(tr.t0 + s * (tr.t1 - tr.t0))
            return jnp.sum(jnp.sin(P[:, :3]) ** 2)

        return jnp.sum(jax.vmap(one)(kf))

    grad = jax.jit(jax.grad(loss, argnums=(0, 1, 2)), static_argnums=4)
    metric = sj.ParkBrockett(1.2, 0.8)
    gp, gt, gm = grad(plain.poses, plain.times, metric, None, None)
    gpp, gtp, gmp = grad(padded.poses, padded.times, metric, padded.valid, 2)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in (gp, gt, gpp, gtp))
    np.testing.assert_allclose(gpp[:, :3], gp, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(gtp[:, :3], gt, rtol=1e-7, atol=1e-9)
    np.testing.assert_array_equal(gpp[:, 3:], 0)
    np.testing.assert_allclose(gmp.alpha, gm.alpha, rtol=1e-7)
    np.testing.assert_allclose(gmp.beta, gm.beta, rtol=1e-7)
