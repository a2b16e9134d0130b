"""Tests for se3jax._linalg.bandjac: banded Jacobians by colouring, block-tridiagonal solve."""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from se3jax._linalg.bandjac import block_thomas_solve, tridiagonal_jacobian  # noqa: E402

DTYPES = [jnp.float32, jnp.float64]
RTOL = {jnp.float32: 2e-5, jnp.float64: 1e-13}


def _map(n: int, d: int, seed: int = 0):
    """A nonlinear nearest-neighbour map (N, d) → (N, d)."""
    rng = np.random.default_rng(seed)
    A, B, C = (jnp.asarray(rng.normal(size=(3, d, d))) for _ in range(3))
    Q = jnp.asarray(rng.normal(size=(d, d, d)))

    def fn(x):
        pad = jnp.zeros((1, d), x.dtype)
        xm = jnp.concatenate([pad, x[:-1]])  # x_{i-1}
        xp = jnp.concatenate([x[1:], pad])  # x_{i+1}
        lin = xm @ A[0].T.astype(x.dtype) + x @ B[0].T.astype(x.dtype)
        lin = lin + xp @ C[0].T.astype(x.dtype)
        q = jnp.einsum("ijk,nj,nk->ni", Q.astype(x.dtype), xm, xp + x)
        out = lin + q + 1.0
        return out + jnp.sin(x * xp)

    return fn


def _dense_blocks(fn, x):
    n, d = x.shape
    J = jax.jacfwd(fn)(x).reshape(n, d, n, d)
    i = np.arange(n)
    return J[i[1:], :, i[:-1]], J[i, :, i], J[i[:-1], :, i[1:]]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("n,d", [(1, 3), (2, 6), (7, 6)])
def test_blocks_match_the_dense_jacobian(n, d, dtype):
    fn = _map(n, d)
    x = 3 * jnp.asarray(np.random.default_rng(1).normal(size=(n, d)), dtype)
    y, lo, di, up = jax.jit(lambda x: tridiagonal_jacobian(fn, x))(x)
    ref = _dense_blocks(fn, x)
    scale = max(float(jnp.max(jnp.abs(b))) for b in ref if b.size) + 1
    np.testing.assert_allclose(y, fn(x), rtol=RTOL[dtype], atol=RTOL[dtype] * scale)
    for got, want in zip((lo, di, up), ref, strict=True):
        assert got.shape == want.shape and got.dtype == dtype
        np.testing.assert_allclose(got, want, atol=10 * RTOL[dtype] * scale)


@pytest.mark.parametrize("dtype", DTYPES)
def test_block_thomas_solve_matches_dense(dtype):
    n, d = 6, 4
    rng = np.random.default_rng(3)
    lo = jnp.asarray(rng.normal(size=(n - 1, d, d)), dtype)
    up = jnp.asarray(rng.normal(size=(n - 1, d, d)), dtype)
    di = jnp.asarray(rng.normal(size=(n, d, d)) + 6 * np.eye(d), dtype)
    rhs = jnp.asarray(rng.normal(size=(n, d)), dtype)
    M = np.zeros((n * d, n * d))
    for k in range(n):
        M[k * d : (k + 1) * d, k * d : (k + 1) * d] = di[k]
    for k in range(n - 1):
        M[(k + 1) * d : (k + 2) * d, k * d : (k + 1) * d] = lo[k]
        M[k * d : (k + 1) * d, (k + 1) * d : (k + 2) * d] = up[k]
    x = jax.jit(block_thomas_solve)(lo, di, up, rhs)
    want = np.linalg.solve(M, np.asarray(rhs, np.float64).reshape(-1)).reshape(n, d)
    np.testing.assert_allclose(x, want, rtol=50 * RTOL[dtype], atol=50 * RTOL[dtype])
    with pytest.raises(ValueError, match="block_thomas_solve"):
        block_thomas_solve(lo[:-1], di, up, rhs)
