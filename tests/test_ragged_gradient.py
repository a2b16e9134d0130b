"""The gradient through a padded, chunked batch of min_accel solves equals the
plain batch's, and is zero on the padding."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_keyframes

import se3jax as sj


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
    # Under Park–Brockett the curve does not depend on α, β: both gradients
    # are rounding (~1e-9 against pose gradients of order 1).
    np.testing.assert_allclose(gmp.alpha, gm.alpha, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(gmp.beta, gm.beta, rtol=1e-7, atol=1e-8)
