"""The LAPACK-free small solves (se3jax._linalg.dense) against NumPy's."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from se3jax._linalg.dense import pivoted_solve, tridiagonal_solve

TOL = {np.float32: 1e-5, np.float64: 1e-12}


def _tridiagonal(rng, n, k, dtype):
    lower, upper = rng.normal(size=n), rng.normal(size=n)
    diag = 4 + rng.uniform(size=n)  # diagonally dominant, as the spline systems
    rhs = rng.normal(size=(n, k))
    dense = np.diag(diag) + np.diag(lower[1:], -1) + np.diag(upper[:-1], 1)
    return [x.astype(dtype) for x in (lower, diag, upper, rhs)], dense


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("batch", [(), (3,)])
def test_tridiagonal_solve_matches_a_dense_solve(dtype, batch):
    rng = np.random.default_rng(0)
    sets = [_tridiagonal(rng, 7, 2, dtype) for _ in range(int(np.prod(batch)))]
    args = [
        np.stack([s[0][i] for s in sets]).reshape(*batch, *sets[0][0][i].shape)
        for i in range(4)
    ]
    x = jax.jit(jnp.vectorize(tridiagonal_solve, signature="(n),(n),(n),(n,k)->(n,k)"))(
        *args
    )
    assert x.dtype == dtype
    want = np.stack([np.linalg.solve(d, a[3]) for a, d in sets])
    np.testing.assert_allclose(
        np.asarray(x).reshape(want.shape), want, rtol=TOL[dtype], atol=TOL[dtype]
    )


def test_tridiagonal_solve_promotes_and_checks_shapes():
    rng = np.random.default_rng(1)
    (lower, diag, upper, rhs), dense = _tridiagonal(rng, 5, 1, np.float64)
    x = tridiagonal_solve(lower, diag, upper, rhs.astype(np.float32))
    assert x.dtype == jnp.float64  # the widest input's dtype, numpy inputs accepted
    np.testing.assert_allclose(
        x, np.linalg.solve(dense, rhs.astype(np.float32)), rtol=1e-12
    )
    with pytest.raises(ValueError, match="rhs"):
        tridiagonal_solve(lower, diag, upper, rhs[:, 0])
    with pytest.raises(ValueError, match="rhs"):
        tridiagonal_solve(lower, diag, upper, np.float64(1.0))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_pivoted_solve_matches_numpy_with_row_exchanges(dtype):
    rng = np.random.default_rng(2)
    swap = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    A = np.stack([swap, rng.normal(size=(3, 3)), rng.normal(size=(3, 3))]).astype(dtype)
    B = rng.normal(size=(3, 3, 2)).astype(dtype)
    X = jax.jit(jax.vmap(pivoted_solve))(A, B)
    assert X.dtype == dtype
    np.testing.assert_allclose(
        X, np.linalg.solve(A, B), rtol=100 * TOL[dtype], atol=100 * TOL[dtype]
    )


def test_pivoted_solve_gradient_singular_and_shapes():
    rng = np.random.default_rng(3)
    A, B = jnp.asarray(rng.normal(size=(6, 6))), jnp.asarray(rng.normal(size=(6, 2)))

    def loss(solve, A, B):
        return jnp.sum(jnp.sin(solve(A, B)))

    got = jax.jit(jax.grad(lambda a, b: loss(pivoted_solve, a, b), argnums=(0, 1)))(
        A, B
    )
    want = jax.grad(lambda a, b: loss(jnp.linalg.solve, a, b), argnums=(0, 1))(A, B)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-10, atol=1e-12)
    singular = jnp.asarray([[1.0, 2.0], [2.0, 4.0]])
    assert not np.all(np.isfinite(pivoted_solve(singular, jnp.ones((2, 1)))))
    with pytest.raises(ValueError, match="pivoted_solve"):
        pivoted_solve(jnp.ones((2, 3)), jnp.ones((2, 1)))
