"""Ragged batches: sj.stack pads keyframe sets of different lengths, and every
solver's result for a padded member equals its own unpadded solve.

The individual solves are grouped by length and vmapped (vmap computes each
member on its own), so a batch of 256 sets costs one compilation per length.
"""

import collections

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tol
from helpers import random_keyframes

import se3jax as sj

SAMPLES = 23  # per member, across its own range and a little beyond


def ragged_sets(count, lengths, twists=True, dtype=np.float64, seed=0):
    rng = np.random.default_rng(seed)
    ns = rng.integers(lengths[0], lengths[1] + 1, size=count)
    sets = [
        random_keyframes(1000 * seed + i, n=int(n), twists=twists, dtype=dtype)
        for i, n in enumerate(ns)
    ]
    if twists == "start":
        sets = [sj.Keyframes(k.poses, k.times, k.twist_start) for k in sets]
    return sets


def sample(tr):
    """Poses, twists and twist rates over [t0 − 5%, t1 + 5%], and the energy."""
    span = tr.t1 - tr.t0
    ts = jnp.linspace(tr.t0 - 0.05 * span, tr.t1 + 0.05 * span, SAMPLES)
    V, Vd = tr.twist_and_rate(ts)
    return tr.pose(ts), V, Vd, tr.energy(sj.ParkBrockett()), tr.t1


def compare_with_individual(sets, solve, rtol, info_keys=()):
    """The padded batch solve against per-length vmapped unpadded solves."""

    def run(kf):
        tr = solve(kf)
        return sample(tr), {k: tr.info[k] for k in info_keys}

    batched = jax.jit(jax.vmap(run))(sj.stack(sets))
    groups = collections.defaultdict(list)
    for i, k in enumerate(sets):
        groups[k.n].append(i)
    worst = 0.0
    for idx in groups.values():
        group = jax.tree.map(lambda *xs: jnp.stack(xs), *[sets[i] for i in idx])
        single = jax.jit(jax.vmap(run))(group)
        picked = jax.tree.map(lambda x, idx=idx: x[np.asarray(idx)], batched)
        (P, V, Vd, E, t1), info = single
        (Pb, Vb, Vdb, Eb, t1b), infob = picked
        scale = max(1.0, float(jnp.max(jnp.abs(P))))
        worst = max(worst, float(jnp.max(jnp.abs(P - Pb))) / scale)
        np.testing.assert_allclose(Pb, P, atol=rtol * scale)
        np.testing.assert_allclose(t1b, t1, rtol=0)
        vs = max(1.0, float(jnp.max(jnp.abs(V))))
        np.testing.assert_allclose(Vb, V, atol=rtol * vs * 10)
        rs = max(1.0, float(jnp.max(jnp.abs(Vd))))
        np.testing.assert_allclose(Vdb, Vd, atol=rtol * rs * 100)
        np.testing.assert_allclose(Eb, E, rtol=rtol * 100)
        for k in info_keys:
            np.testing.assert_array_equal(infob[k], info[k])
    return worst


def test_stack_pads_and_unstacks():
    sets = ragged_sets(5, (2, 6))
    b = sj.stack(sets, pad_to=7)
    assert b.poses.shape == (5, 7, 4, 4) and b.valid.shape == (5, 7)
    for i, k in enumerate(sets):
        assert int(b.valid[i].sum()) == k.n and bool(b.valid[i, : k.n].all())
        assert bool(jnp.all(jnp.diff(b.times[i]) > 0))
        np.testing.assert_array_equal(
            b.poses[i, k.n :], jnp.broadcast_to(k.poses[-1], (7 - k.n, 4, 4))
        )
    for k, u in zip(sets, sj.unstack(b), strict=True):
        np.testing.assert_array_equal(u.poses, k.poses)
        np.testing.assert_array_equal(u.times, k.times)
        np.testing.assert_array_equal(u.twist_end, k.twist_end)


def test_stack_rejects_bad_batches():
    a, b = ragged_sets(2, (3, 4))
    with pytest.raises(
        ValueError, match="twist_end is given for some sets but not for sets \\[1\\]"
    ):
        sj.stack([a, sj.Keyframes(b.poses, b.times, b.twist_start)])
    with pytest.raises(ValueError, match="pad_to = 2 is shorter than set"):
        sj.stack([a, b], pad_to=2)
    with pytest.raises(ValueError, match="kfs is empty"):
        sj.stack([])
    with pytest.raises(ValueError, match="kfs\\[0\\] must be one keyframe set"):
        sj.stack([sj.stack([a, b])])
    with pytest.raises(ValueError, match="valid must be a bool array"):
        sj.Keyframes(a.poses, a.times, valid=jnp.ones(a.n))


EXPMAP_CASES = [
    (chart, twists, np.float64, (2, 9))
    for chart in ("global", "local")
    for twists in (True, "start", False)
] + [("local", True, np.float32, (2, 5)), ("global", False, np.float32, (2, 5))]


@pytest.mark.parametrize(("chart", "twists", "dtype", "lengths"), EXPMAP_CASES)
def test_expmap_ragged_batch_of_256(chart, twists, dtype, lengths):
    sets = ragged_sets(256, lengths, twists=twists, dtype=dtype)
    if chart == "global":  # within the global chart
        sets = [
            random_keyframes(
                i, n=k.n, twists=twists is not False, cumulative=False, dtype=dtype
            )
            for i, k in enumerate(sets)
        ]
        if twists == "start":
            sets = [sj.Keyframes(k.poses, k.times, k.twist_start) for k in sets]
    worst = compare_with_individual(
        sets, lambda k: sj.expmap_spline(k, chart), tol(dtype, 1e-11, 1e-4)
    )
    print(f"expmap {chart} {twists}: max relative pose difference {worst:.2e}")


def test_geodesic_ragged(dtype):
    sets = ragged_sets(32, (2, 6), dtype=dtype)
    # Screws (one piece per segment); the Park–Brockett default, whose energy is
    # ~0 and so has no relative tolerance, is covered in test_geodesic.py.
    compare_with_individual(
        sets, lambda k: sj.geodesic_path(k, sj.Klein()), tol(dtype, 1e-12, 1e-5)
    )


@pytest.mark.slow
@pytest.mark.parametrize("twists", [True, False], ids=["clamped", "natural"])
def test_min_accel_hermite_ragged_batch_of_256(twists):
    sets = ragged_sets(256, (2, 9), twists=twists, seed=1)
    worst = compare_with_individual(
        sets,
        lambda k: sj.min_accel(k, certify=False),
        1e-9,
        info_keys=("converged", "iterations"),
    )
    print(f"hermite {twists}: max relative pose difference {worst:.2e}")


@pytest.mark.slow
def test_min_accel_fd_and_newton_ragged():
    sets = ragged_sets(24, (2, 5), twists=False, seed=2)
    worst = compare_with_individual(
        sets,
        lambda k: sj.min_accel(k, scheme="fd", samples_per_segment=8),
        1e-9,
        info_keys=("converged", "iterations", "inertia"),
    )
    print(f"fd natural: max relative pose difference {worst:.2e}")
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
