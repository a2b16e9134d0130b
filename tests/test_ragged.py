"""Ragged batches: sj.stack pads keyframe sets of different lengths, and the
closed-form methods' result for a padded member equals its own unpadded solve
(min_accel: tests/test_ragged_min_accel.py, test_ragged_solvers.py,
test_ragged_gradient.py; the fixtures: tests/ragged.py).
"""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tol
from helpers import random_keyframes
from ragged import NARROW, SHORT, WIDE, compare_with_individual, ragged_sets

import se3jax as sj


def test_stack_pads_and_unstacks():
    sets = ragged_sets(5, (2, 3, 4, 6))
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


# Each length in a case is a compilation. The wide padding (2, 8, 9) is
# checked with both end twists given; a missing end twist (a natural end, which
# must sit at the last real keyframe, not at the padding) with one segment
# padded by one keyframe and one set not padded.
EXPMAP_CASES = [
    (chart, twists, np.float64, WIDE if twists is True else SHORT)
    for chart in ("global", "local")
    for twists in (True, "start", False)
] + [("local", True, np.float32, NARROW), ("global", False, np.float32, NARROW)]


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
    sets = ragged_sets(32, (2, 3, 4, 6), dtype=dtype)
    # Screws (one piece per segment); the Park–Brockett default, whose energy is
    # ~0 and so has no relative tolerance, is covered in test_geodesic.py.
    compare_with_individual(
        sets, lambda k: sj.geodesic_path(k, sj.Klein()), tol(dtype, 1e-12, 1e-5)
    )
