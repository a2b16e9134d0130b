"""Tests for se3jax._linalg.banded (block-tridiagonal / pentadiagonal solvers)."""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from se3jax._linalg.banded import (  # noqa: E402
    block_tridiag_cholesky,
    block_tridiag_cholesky_solve,
    block_tridiag_inertia,
    block_tridiag_ldl,
    block_tridiag_matvec,
    block_tridiag_solve,
    block_tridiag_solve_spd,
    group_pairs,
    group_rhs,
    ungroup,
)

DTYPES = [jnp.float32, jnp.float64]
SHAPES = [(1, 3), (2, 6), (50, 6), (50, 12)]
RTOL = {jnp.float32: 2e-4, jnp.float64: 1e-10}


# ---------------------------------------------------------------- helpers


def dense(D, L, L2=None):
    """Assemble the dense symmetric matrix (tests only), in float64 numpy."""
    D, L = np.asarray(D, np.float64), np.asarray(L, np.float64)
    n, b = D.shape[:2]
    M = np.zeros((n * b, n * b))
    for k in range(n):
        M[k * b : (k + 1) * b, k * b : (k + 1) * b] = D[k]
    for k in range(n - 1):
        M[(k + 1) * b : (k + 2) * b, k * b : (k + 1) * b] = L[k]
        M[k * b : (k + 1) * b, (k + 1) * b : (k + 2) * b] = L[k].T
    if L2 is not None:
        L2 = np.asarray(L2, np.float64)
        for k in range(n - 2):
            M[(k + 2) * b : (k + 3) * b, k * b : (k + 1) * b] = L2[k]
            M[k * b : (k + 1) * b, (k + 2) * b : (k + 3) * b] = L2[k].T
    return M


def dense_solve(M, rhs):
    """Reference dense solve in float64."""
    r = np.asarray(rhs, np.float64)
    return np.linalg.solve(M, r.reshape(M.shape[0], -1)).reshape(r.shape)


def random_spd(rng, n, b, dtype=np.float64):
    """SPD block-tridiagonal M = B B^T + 0.5 I from a lower block-bidiagonal B."""
    Bd = 1.5 * np.eye(b) + 0.3 * rng.standard_normal((n, b, b))
    Bs = 0.5 * rng.standard_normal((max(n - 1, 0), b, b)) / np.sqrt(b)
    D = Bd @ np.swapaxes(Bd, -1, -2) + 0.5 * np.eye(b)
    D[1:] += Bs @ np.swapaxes(Bs, -1, -2)
    L = Bs @ np.swapaxes(Bd[:-1], -1, -2)
    return jnp.asarray(D, dtype), jnp.asarray(L, dtype)


def random_indefinite(rng, n, b, dtype=np.float64):
    """Symmetric indefinite block-tridiagonal matrix with well-conditioned pivots."""
    signs = np.where(np.arange(b) % 2 == 0, 1.0, -1.0)
    diag = signs * (2.0 + rng.random((n, b)))
    noise = 0.2 * rng.standard_normal((n, b, b))
    D = np.einsum("ij,ni->nij", np.eye(b), diag) + noise + np.swapaxes(noise, -1, -2)
    L = 0.4 * rng.standard_normal((max(n - 1, 0), b, b)) / np.sqrt(b)
    return jnp.asarray(D, dtype), jnp.asarray(L, dtype)


def relerr(x, ref):
    x, ref = np.asarray(x, np.float64), np.asarray(ref, np.float64)
    return np.linalg.norm(x - ref) / np.linalg.norm(ref)


def _all_impl(D, L, rhs, rhs_k):
    """Every solver on one system, in one jitted function (one compile per shape)."""
    x, ok = block_tridiag_solve_spd(D, L, rhs)
    C, S, ok_c = block_tridiag_cholesky(D, L)
    P, SL = block_tridiag_ldl(D, L)
    return {
        "x_spd": x,
        "ok": ok,
        "ok_c": ok_c,
        "C": C,
        "S": S,
        "xk_spd": block_tridiag_cholesky_solve(C, S, rhs_k),
        "residual": block_tridiag_matvec(D, L, x) - rhs,
        "x_gen": block_tridiag_solve(D, L, rhs),
        "xk_gen": block_tridiag_solve(D, L, rhs_k),
        "P": P,
        "SL": SL,
        "inertia": block_tridiag_inertia(D, L),
    }


_all = jax.jit(_all_impl)


def _rhs(rng, n, b, dtype):
    return (
        jnp.asarray(rng.standard_normal((n, b)), dtype),
        jnp.asarray(rng.standard_normal((n, b, 2)), dtype),
    )


# ---------------------------------------------------------------- tests


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("n,b", SHAPES)
def test_solvers_match_dense(dtype, n, b):
    rng = np.random.default_rng(n * 100 + b)
    rtol = RTOL[dtype]

    # SPD system: Cholesky and LDL^T solvers both work, ok is True.
    D, L = random_spd(rng, n, b, dtype)
    rhs, rhs_k = _rhs(rng, n, b, dtype)
    M = dense(D, L)
    out = _all(D, L, rhs, rhs_k)
    assert all(v.dtype == dtype for k, v in out.items() if k[0] in "xrCSP")
    assert out["x_spd"].shape == (n, b) and out["xk_spd"].shape == (n, b, 2)
    assert out["C"].shape == (n, b, b) and out["S"].shape == (n - 1, b, b)
    assert out["P"].shape == (n, b, b) and out["SL"].shape == (n - 1, b, b)
    assert bool(out["ok"]) and bool(out["ok_c"])
    assert np.allclose(np.triu(np.asarray(out["C"]), 1), 0.0)
    ref, ref_k = dense_solve(M, rhs), dense_solve(M, rhs_k)
    assert relerr(out["x_spd"], ref) < rtol
    assert relerr(out["xk_spd"], ref_k) < rtol
    assert relerr(out["x_gen"], ref) < rtol
    assert relerr(out["xk_gen"], ref_k) < rtol
    assert relerr(out["residual"] + rhs, rhs) < 10 * rtol  # O(N) matvec
    assert out["inertia"][0].dtype == jnp.int32
    assert tuple(map(int, out["inertia"])) == (n * b, 0, 0)

    # Symmetric indefinite system: ok is False (no silent NaN), LDL^T solves it.
    D, L = random_indefinite(rng, n, b, dtype)
    M = dense(D, L)
    eig = np.linalg.eigvalsh(M)
    assert (eig < 0).any() and (eig > 0).any()
    out = _all(D, L, rhs, rhs_k)
    assert not bool(out["ok"]) and not bool(out["ok_c"])
    assert relerr(out["x_gen"], dense_solve(M, rhs)) < rtol
    assert relerr(out["xk_gen"], dense_solve(M, rhs_k)) < rtol
    expected = (int((eig > 0).sum()), int((eig < 0).sum()), 0)
    assert tuple(map(int, out["inertia"])) == expected


@pytest.mark.parametrize("dtype", DTYPES)
def test_ok_flag_and_singular_inertia(dtype):
    n, b = 50, 6  # same shapes as in test_solvers_match_dense: no recompilation
    rng = np.random.default_rng(11)
    D, L = random_spd(rng, n, b, dtype)
    rhs, rhs_k = _rhs(rng, n, b, dtype)
    assert bool(_all(D, L, rhs, rhs_k)["ok"])
    # A single non-PD pivot in the middle, or only the last one.
    for k in (10, n - 1):
        D_bad = D.at[k].add(-50.0 * jnp.eye(b, dtype=dtype))
        assert not bool(_all(D_bad, L, rhs, rhs_k)["ok"])
        assert not bool(_all(D_bad, L, rhs, rhs_k)["ok_c"])
    assert not bool(_all(-D, L, rhs, rhs_k)["ok"])

    # Singular PSD: M = B B^T with a zero row in the last block row of B.
    Bd = 1.5 * np.eye(b) + 0.3 * rng.standard_normal((n, b, b))
    Bs = 0.3 * rng.standard_normal((n - 1, b, b))
    Bd[-1, 0, :] = 0.0
    Bs[-1, 0, :] = 0.0
    Dn = Bd @ np.swapaxes(Bd, -1, -2)
    Dn[1:] += Bs @ np.swapaxes(Bs, -1, -2)
    Ln = Bs @ np.swapaxes(Bd[:-1], -1, -2)
    eig = np.linalg.eigvalsh(dense(Dn, Ln))
    assert np.sum(np.abs(eig) < 1e-6 * np.abs(eig).max()) == 1
    out = _all(jnp.asarray(Dn, dtype), jnp.asarray(Ln, dtype), rhs, rhs_k)
    assert tuple(map(int, out["inertia"])) == (n * b - 1, 0, 1)


def test_vmap_matches_loop():
    n, b, dtype = 50, 6, jnp.float64
    rng = np.random.default_rng(5)
    systems = [random_spd(rng, n, b, dtype) for _ in range(2)]
    systems.append(random_indefinite(rng, n, b, dtype))
    Ds = jnp.stack([s[0] for s in systems])
    Ls = jnp.stack([s[1] for s in systems])
    rhs = jnp.asarray(rng.standard_normal((3, n, b)), dtype)
    rhs_k = jnp.asarray(rng.standard_normal((3, n, b, 2)), dtype)
    batched = jax.jit(jax.vmap(_all_impl))(Ds, Ls, rhs, rhs_k)
    for i in range(3):
        single = _all(Ds[i], Ls[i], rhs[i], rhs_k[i])
        assert bool(batched["ok"][i]) == bool(single["ok"]) == (i < 2)
        for key in ("x_gen", "xk_gen", "inertia"):
            for got, want in zip(
                jax.tree.leaves(batched[key]), jax.tree.leaves(single[key]), strict=True
            ):
                np.testing.assert_allclose(got[i], want, rtol=1e-10, atol=1e-12)
        if i < 2:
            np.testing.assert_allclose(
                batched["x_spd"][i], single["x_spd"], rtol=1e-10, atol=1e-12
            )


def test_grad_matches_finite_differences():
    rng = np.random.default_rng(17)
    n, b = 6, 3
    D, L = random_spd(rng, n, b)
    Di, Li = random_indefinite(rng, n, b)
    rhs = jnp.asarray(rng.standard_normal((n, b)))
    w = jnp.asarray(rng.standard_normal((n, b)))

    @jax.jit
    def f(D, L, Di, Li):
        x = block_tridiag_solve_spd(D, L, rhs)[0]
        y = block_tridiag_solve(Di, Li, rhs)
        return jnp.sum(w * jnp.sin(x)) + jnp.sum(w * jnp.cos(y))

    args = (D, L, Di, Li)
    grads = jax.jit(jax.grad(f, argnums=(0, 1, 2, 3)))(*args)
    h = 1e-6
    for i, g in enumerate(grads):
        assert g.dtype == jnp.float64
        V = jnp.asarray(rng.standard_normal(g.shape))
        plus = list(args)
        minus = list(args)
        plus[i] = args[i] + h * V
        minus[i] = args[i] - h * V
        fd = (f(*plus) - f(*minus)) / (2 * h)
        np.testing.assert_allclose(jnp.sum(g * V), fd, rtol=1e-6, atol=1e-8)


_solve_spd = jax.jit(block_tridiag_solve_spd)


def random_spd_penta(rng, n, b, dtype):
    """SPD block-pentadiagonal matrix M = B B^T + I, B lower with two sub-diagonals."""
    nb = n * b
    B = np.zeros((nb, nb))
    for k in range(n):
        for j in range(max(0, k - 2), k + 1):
            scale = 1.0 if j == k else 0.3
            blk = scale * rng.standard_normal((b, b)) + (j == k) * 1.5 * np.eye(b)
            B[k * b : (k + 1) * b, j * b : (j + 1) * b] = blk
    M = B @ B.T + np.eye(nb)
    M4 = M.reshape(n, b, n, b).transpose(0, 2, 1, 3)
    k = np.arange(n)
    D, L1, L2 = M4[k, k], M4[k[1:], k[:-1]], M4[k[2:], k[:-2]]
    assert np.allclose(dense(D, L1, L2), M)
    return M, jnp.asarray(D, dtype), jnp.asarray(L1, dtype), jnp.asarray(L2, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("n,b", [(1, 3), (2, 3), (9, 6), (10, 6)])
def test_pentadiagonal_grouping(dtype, n, b):
    rng = np.random.default_rng(n + 1000 * b)
    M, D, L1, L2 = random_spd_penta(rng, n, b, dtype)
    rhs = jnp.asarray(rng.standard_normal((n, b)), dtype)
    D2, L2b = group_pairs(D, L1, L2)
    m = (n + 1) // 2
    assert D2.shape == (m, 2 * b, 2 * b) and L2b.shape == (m - 1, 2 * b, 2 * b)
    assert D2.dtype == dtype
    # The grouped tridiagonal matrix equals M (padded with an identity block).
    M2 = dense(D2, L2b)
    np.testing.assert_allclose(M2[: n * b, : n * b], M, rtol=1e-6, atol=1e-5)
    r2 = group_rhs(rhs)
    assert r2.shape == (m, 2 * b)
    x2, ok = _solve_spd(D2, L2b, r2)
    assert bool(ok)
    x = ungroup(x2, n)
    assert x.shape == (n, b) and x.dtype == dtype
    assert relerr(x, dense_solve(M, rhs)) < RTOL[dtype]


def test_shape_validation():
    D = jnp.zeros((5, 6, 6))
    with pytest.raises(ValueError, match=r"L must have shape \(N-1, b, b\)"):
        block_tridiag_cholesky(D, jnp.zeros((5, 6, 6)))
    with pytest.raises(ValueError, match="L must have shape"):
        block_tridiag_solve(D, jnp.zeros((4, 6, 3)), jnp.zeros((5, 6)))
    with pytest.raises(ValueError, match="D must have shape"):
        block_tridiag_ldl(jnp.zeros((5, 6, 5)), jnp.zeros((4, 6, 5)))
    with pytest.raises(ValueError, match="rhs must have shape"):
        block_tridiag_solve_spd(D + jnp.eye(6), jnp.zeros((4, 6, 6)), jnp.zeros((4, 6)))
    with pytest.raises(ValueError, match="L2 must have shape"):
        group_pairs(D, jnp.zeros((4, 6, 6)), jnp.zeros((4, 6, 6)))
    with pytest.raises(ValueError, match="x2 must have shape"):
        ungroup(jnp.zeros((2, 12)), 5)
    # Validation happens at trace time under jit too.
    with pytest.raises(ValueError, match="L must have shape"):
        jax.jit(block_tridiag_inertia)(D, jnp.zeros((3, 6, 6)))
