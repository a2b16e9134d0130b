"""Large batches solved in chunks (``min_accel(batch_chunk=...)``, ``se3jax/_util/chunks.py``)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_keyframes

import se3jax as sj
from se3jax._util.chunks import _split, in_chunks


def _loop(x, a):
    # A while loop whose trip count depends on the member.
    def body(c):
        return c[0] * 0.5 + a, c[1] + 1

    return jax.lax.while_loop(
        lambda c: jnp.abs(c[0] - 2 * a) > 1e-3 * x, body, (x, jnp.asarray(0))
    )


@pytest.mark.parametrize("B", [1, 4, 5, 11, 16])
def test_helper_equals_vmap(B):
    x = jnp.linspace(1.0, 30.0, B)
    ref = jax.vmap(_loop, (0, None))(x, 1.0)
    f = in_chunks(_loop, 4)
    for out in [
        jax.vmap(f, (0, None))(x, 1.0),
        jax.jit(jax.vmap(f, (0, None)))(x, 1.0),
        jax.vmap(f)(x, jnp.full(B, 1.0)),  # both arguments batched
    ]:
        np.testing.assert_array_equal(out[0], ref[0])
        np.testing.assert_array_equal(out[1], ref[1])
    # Nested vmap (the inner level is chunked) and a plain call.
    xx = jnp.stack([x, 2 * x])
    out = jax.vmap(jax.vmap(f, (0, None)), (0, None))(xx, 1.0)
    ref2 = jax.vmap(jax.vmap(_loop, (0, None)), (0, None))(xx, 1.0)
    np.testing.assert_array_equal(out[0], ref2[0])
    np.testing.assert_array_equal(out[1], ref2[1])
    np.testing.assert_array_equal(f(x[0], 1.0)[1], _loop(x[0], 1.0)[1])


@pytest.mark.parametrize(("B", "k"), [(4, 0), (5, 2), (11, 3), (16, 4)])
def test_helper_really_chunks(B, k):
    # Above the chunk size the program is a sequential map over k chunks;
    # at or below it, a plain vmap (no scan at all).
    f = in_chunks(_loop, 4)
    text = str(jax.make_jaxpr(jax.vmap(f, (0, None)))(jnp.ones(B), 1.0))
    if k:
        assert f"length={k}" in text
    else:
        assert "scan" not in text


def test_split_is_least_padding():
    for B in range(1, 300):
        for chunk in [1, 3, 64, 256]:
            k, c = _split(B, chunk)
            assert c <= chunk and k * c >= B and k * c - B < k


def test_chunked_min_accel_maps_over_chunks():
    # 7 members in chunks of at most 3: k = 3 chunks of 3, two padded members.
    # (That chunked solves and their gradients equal unchunked ones is checked
    # on ragged batches, on compilations those tests make anyway:
    # tests/test_ragged_min_accel.py, tests/test_ragged_gradient.py.)
    kf = jax.tree.map(
        lambda *x: jnp.stack(x), *[random_keyframes(100 + i, n=4) for i in range(7)]
    )

    def jaxpr(chunk):
        return str(
            jax.make_jaxpr(jax.vmap(lambda k: sj.min_accel(k, batch_chunk=chunk)))(kf)
        )

    # The chunked program maps over 3 chunks, one more scan of length 3.
    # (n = 4 keyframes: the warm start has scans of length 3 of its own.)
    assert jaxpr(3).count("length=3") > jaxpr(None).count("length=3")


@pytest.mark.parametrize("bad", [0, -1, 2.5, True])
def test_bad_batch_chunk_is_refused(bad):
    with pytest.raises(ValueError, match="batch_chunk"):
        sj.min_accel(random_keyframes(0, n=3), batch_chunk=bad)
