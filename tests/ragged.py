"""Ragged-batch fixtures: random sets of mixed lengths, and the check that a
padded batch solve equals each member's own unpadded solve.

The individual solves are grouped by length and vmapped (vmap computes each
member on its own), so a batch costs one compilation per length. The lengths
are drawn from a few values rather than a whole range, since every distinct
length is a compilation of its own: the shortest set (one segment, the most
padding), one padded by a single keyframe and the longest (no padding at all).
"""

import collections

import jax
import jax.numpy as jnp
import numpy as np
from helpers import random_keyframes

import se3jax as sj

SAMPLES = 23  # per member, across its own range and a little beyond
WIDE = (2, 8, 9)  # keyframe counts a batch draws from, padded to 9
NARROW = (2, 4, 5)  # for the costlier compilations (float32)
SHORT = (2, 3)  # one segment padded by one keyframe, and no padding (the costliest)


def ragged_sets(count, lengths, twists=True, dtype=np.float64, seed=0):
    """``count`` random sets, each keyframe count in ``lengths`` at least once."""
    rng = np.random.default_rng(seed)
    lengths = np.asarray(lengths)
    ns = np.concatenate([lengths, rng.choice(lengths, size=count - len(lengths))])
    rng.shuffle(ns)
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


def compare_with_individual(sets, solve, rtol, info_keys=(), batched_solve=None):
    """The padded batch solve against per-length vmapped unpadded solves.

    ``batched_solve`` (default ``solve``) solves the padded batch: the same
    solve with options that must not change a member's result, such as
    ``batch_chunk``.
    """

    def runner(solve):
        def run(kf):
            tr = solve(kf)
            return sample(tr), {k: tr.info[k] for k in info_keys}

        return run

    run = runner(solve)
    batched = jax.jit(jax.vmap(runner(batched_solve or solve)))(sj.stack(sets))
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
        # (atol: a set at rest or on a geodesic has an energy of pure rounding.)
        np.testing.assert_allclose(Eb, E, rtol=rtol * 100, atol=1e-20)
        for k in info_keys:
            np.testing.assert_array_equal(infob[k], info[k])
    return worst
