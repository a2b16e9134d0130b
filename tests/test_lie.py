"""se3jax.lie: identities, Jacobians, grad safety at 0 and π, dtypes, shapes."""

import functools

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from conftest import tol
from hypothesis import given
from hypothesis import strategies as st
from scipy.linalg import expm
from strategies import poses, twists

import se3jax as sj

L = sj.lie

# Hypothesis draws many examples: run each composite check as one jitted call
# (compiled once per dtype) rather than op by op.
_log_exp = jax.jit(lambda x: L.log(L.exp(x)))
_exp_log = jax.jit(lambda T: L.exp(L.log(T)))
_exp = jax.jit(L.exp)


@jax.jit
def _dexp_check(xi):
    f = lambda e: L.log(L.inverse(L.exp(xi)) @ L.exp(xi + e))  # noqa: E731
    return jax.jacfwd(f)(jnp.zeros_like(xi)), L.dexp(xi), L.dexp(xi) @ L.dexp_inv(xi)


@jax.jit
def _adjoint_check(xi, C):
    Cinv = L.inverse(C)
    return (
        L.adjoint(C) @ xi,
        L.vee(C @ L.hat(xi) @ Cinv),
        L.exp(L.adjoint(C) @ xi),
        C @ L.exp(xi) @ Cinv,
    )


def _twist(theta, seed=0, dtype=np.float64):
    rng = np.random.default_rng(seed)
    ax = rng.normal(size=3)
    ax /= np.linalg.norm(ax)
    return np.concatenate([theta * ax, rng.normal(size=3)]).astype(dtype)


SPECIAL = [0.0, 1e-8, 1e-4, 0.29, 0.31, 0.99, 1.01, 2.0, np.pi - 1e-3]


@pytest.mark.parametrize("theta", SPECIAL)
def test_exp_matches_matrix_exponential(theta, dtype):
    xi = _twist(theta, dtype=dtype)
    T = L.exp(xi)
    assert T.dtype == dtype
    ref = expm(np.asarray(L.hat(xi), np.float64))
    np.testing.assert_allclose(T, ref, atol=tol(dtype, 1e-13, 2e-6))


@given(twists(max_angle=np.pi - 1e-6))
def test_log_exp_roundtrip(xi):
    np.testing.assert_allclose(_log_exp(xi), xi, atol=1e-9)


@given(twists())
def test_log_exp_roundtrip_f32(xi):
    xi32 = xi.astype(np.float32)
    out = L.log(L.exp(xi32))
    assert out.dtype == np.float32
    # Far from π the twist is recovered; at π only up to the sign of the axis.
    np.testing.assert_allclose(
        L.exp(out), L.exp(xi32), atol=5e-5 * (1 + np.abs(xi).max())
    )


@given(poses())
def test_exp_log_roundtrip(T):
    np.testing.assert_allclose(_exp_log(T), T, atol=1e-9)


@pytest.mark.parametrize("gap", [1e-6, 0.0])
def test_log_at_and_near_pi(gap, dtype):
    xi = _twist(np.pi - gap, seed=3, dtype=dtype)
    T = L.exp(xi)
    out = L.log(T)
    assert np.isfinite(out).all()
    np.testing.assert_allclose(
        np.linalg.norm(out[:3]), np.pi - gap, atol=tol(dtype, 1e-7, 1e-3)
    )
    np.testing.assert_allclose(L.exp(out), T, atol=tol(dtype, 1e-9, 1e-5))


def test_log_at_pi_exact_rotations():
    # Exactly diagonal rotations by π: the quaternion has q_w = 0 exactly.
    for R in [np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]:
        T = np.eye(4)
        T[:3, :3] = R
        xi = L.log(T)
        np.testing.assert_allclose(np.linalg.norm(xi[:3]), np.pi, atol=1e-12)
        np.testing.assert_allclose(L.exp(xi), T, atol=1e-12)
        g = jax.jacfwd(L.log)(jnp.asarray(T))
        assert np.isfinite(g).all()


def _fd(f, x, h):
    x = np.asarray(x, np.float64)
    cols = []
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = h
        e = e.reshape(x.shape)
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("theta", [1e-3, 0.2, 0.5, 1.5, 3.0])
def test_exp_jacobian_matches_fd(theta):
    xi = _twist(theta, seed=1)
    J = jax.jacfwd(L.exp)(xi).reshape(16, 6)
    Jr = jax.jacrev(L.exp)(xi).reshape(16, 6)
    fd = _fd(L.exp, xi, 1e-6).reshape(16, 6)
    np.testing.assert_allclose(J, fd, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(Jr, J, atol=1e-12)


@pytest.mark.parametrize("theta", [1e-3, 0.2, 0.5, 1.5, np.pi - 1e-3])
def test_log_jacobian_matches_fd(theta):
    # Perturb on the group (T exp(ε)) so the finite difference stays on SE(3).
    T = L.exp(_twist(theta, seed=2))
    f = lambda e: L.log(T @ L.exp(e))  # noqa: E731
    z = np.zeros(6)
    J = jax.jacfwd(f)(z)
    Jr = jax.jacrev(f)(jnp.zeros(6))
    fd = _fd(f, z, 1e-7)
    np.testing.assert_allclose(J, fd, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(Jr, J, atol=1e-10)
    # d log(T exp(ε)) / dε at 0 is Φ(log T)⁻¹.
    np.testing.assert_allclose(J, L.dexp_inv(L.log(T)), atol=1e-9)


@pytest.mark.parametrize("theta", [0.0, 1e-8, np.pi - 1e-6, np.pi])
def test_derivatives_finite_at_singular_points(theta, dtype):
    xi = jnp.asarray(_twist(theta, seed=4, dtype=dtype))
    T = L.exp(xi)
    for f, x in [(L.exp, xi), (L.log, T), (L.dexp, xi), (L.dexp_inv, xi)]:
        for jac in (jax.jacfwd, jax.jacrev):
            g = _jitted(jac, f)(x)
            assert g.dtype == dtype
            assert np.isfinite(g).all(), (f.__name__, jac.__name__, theta)
    # Second order (Newton's Hessians go through these).
    h = _jitted(jax.hessian, _exp_dexp_sq)(xi)
    assert np.isfinite(h).all()


def _exp_dexp_sq(x):
    return jnp.sum(L.exp(x) ** 2) + jnp.sum(L.dexp(x) ** 2)


@functools.cache
def _jitted(transform, f):
    # One program per derivative, shared by every angle (same shapes), rather
    # than op-by-op dispatch of the derivative's many small operations.
    return jax.jit(transform(f))


def test_exp_jacobian_at_zero_is_hat_basis():
    J = jax.jacfwd(L.exp)(jnp.zeros(6))
    for i in range(6):
        np.testing.assert_allclose(J[..., i], L.hat(jnp.eye(6)[i]), atol=1e-15)


@given(twists(max_angle=3.0))
def test_dexp_is_body_velocity_jacobian(xi):
    J, Phi, prod = _dexp_check(xi)
    np.testing.assert_allclose(Phi, J, atol=1e-9)
    np.testing.assert_allclose(prod, np.eye(6), atol=1e-9)


def test_dexp_matches_series():
    xi = _twist(0.7, seed=5)
    A = np.asarray(L.ad(xi))
    series = sum(
        np.linalg.matrix_power(-A, k) / np.prod(np.arange(1, k + 2)) for k in range(30)
    )
    np.testing.assert_allclose(L.dexp(xi), series, atol=1e-14)


@given(twists(), poses())
def test_adjoint_identities(xi, C):
    ad_xi, conj, exp_ad, conj_exp = _adjoint_check(xi, C)
    np.testing.assert_allclose(ad_xi, conj, atol=1e-9 * (1 + np.abs(C).max()))
    np.testing.assert_allclose(exp_ad, conj_exp, atol=1e-8 * (1 + np.abs(C).max()) ** 2)


def test_Ad_is_a_deprecated_alias_of_adjoint():
    T = L.exp(jnp.array([0.3, -0.2, 0.5, 1.0, 2.0, -1.0]))
    with pytest.warns(DeprecationWarning, match="adjoint"):
        old = L.Ad(T)
    np.testing.assert_array_equal(old, L.adjoint(T))


@given(twists(), twists())
def test_ad_is_lie_bracket(a, b):
    bracket = L.hat(a) @ L.hat(b) - L.hat(b) @ L.hat(a)
    np.testing.assert_allclose(L.ad(a) @ b, L.vee(bracket), atol=1e-10)


@given(poses())
def test_inverse(T):
    np.testing.assert_allclose(L.inverse(T) @ T, np.eye(4), atol=1e-10)


@pytest.mark.parametrize("theta", [1e-3, 0.05, 0.2, 0.6, 0.95, 1.2, 2.5])
def test_float32_thresholds_are_dtype_aware(theta):
    # With float64's switch-over (θ = 0.3) the direct formula for the Φ coupling
    # block loses eps/θ⁴ in float32; the float32 threshold keeps every entry of
    # Φ, Φ⁻¹ and their derivatives close to the float64 values.
    xi64 = _twist(theta, seed=6)
    xi32 = xi64.astype(np.float32)
    for f in (L.dexp, L.dexp_inv, L.exp):
        np.testing.assert_allclose(f(xi32), f(xi64), atol=3e-6)
        g32 = jax.jacfwd(f)(jnp.asarray(xi32))
        g64 = jax.jacfwd(f)(jnp.asarray(xi64))
        np.testing.assert_allclose(g32, g64, atol=3e-5)


def test_float64_threshold_would_break_float32():
    # The reason for dtype-aware thresholds: just above float64's switch-over
    # (θ = 0.3) the direct formula (θ² + 2cos θ − 2)/(2θ⁴) loses eps/θ⁴ in float32
    # (here ~1e-4 relative, a thousand ulps); the float32 Taylor branch does not.
    t = np.float32(0.31)
    exact = 1 / 24 - 0.31**2 / 720 + 0.31**4 / 40320
    direct = (t * t + 2 * np.cos(t) - 2) / (2 * t**4)
    assert abs(direct - exact) / exact > 3e-5
    from se3jax.lie.taylor import coef_d

    assert abs(float(coef_d(jnp.float32(t * t))) - exact) / exact < 1e-6


@pytest.mark.parametrize("batch", [(), (1,), (3, 1, 2)])
def test_batch_shapes(batch, dtype):
    rng = np.random.default_rng(7)
    xi = (rng.normal(size=(*batch, 6))).astype(dtype)
    T = L.exp(xi)
    assert T.shape == (*batch, 4, 4) and T.dtype == dtype
    assert L.log(T).shape == (*batch, 6)
    assert L.dexp(xi).shape == (*batch, 6, 6)
    assert L.dexp_inv(xi).shape == (*batch, 6, 6)
    assert L.adjoint(T).shape == (*batch, 6, 6)
    assert L.ad(xi).shape == (*batch, 6, 6)
    assert L.inverse(T).shape == (*batch, 4, 4)
    assert L.hat(xi).shape == (*batch, 4, 4)
    assert L.vee(L.hat(xi)).shape == (*batch, 6)
    # Broadcasting agrees with vmap over the flattened batch.
    flat = xi.reshape(-1, 6)
    np.testing.assert_allclose(
        L.exp(xi).reshape(-1, 4, 4), jax.vmap(L.exp)(flat), atol=tol(dtype, 1e-14, 1e-6)
    )


def test_jit_and_vmap():
    xi = np.random.default_rng(8).normal(size=(5, 6))
    f = jax.jit(jax.vmap(lambda x: L.log(L.exp(x))))
    np.testing.assert_allclose(
        f(xi), jax.vmap(lambda x: L.log(L.exp(x)))(xi), atol=1e-14
    )


@pytest.mark.parametrize(
    "fn, arg",
    [
        (L.exp, np.zeros(5)),
        (L.exp, np.zeros((2, 3))),
        (L.log, np.zeros((3, 3))),
        (L.log, np.zeros((4, 3))),
        (L.dexp, np.zeros(4)),
        (L.adjoint, np.zeros((6, 6))),
        (L.hat, np.zeros(4)),
    ],
)
def test_bad_shapes_raise_at_trace_time(fn, arg):
    with pytest.raises(ValueError, match=r"must have shape \(\.\.\., "):
        fn(arg)
    with pytest.raises(ValueError, match="must have shape"):
        jax.jit(fn)(arg)


def test_integer_input_rejected():
    with pytest.raises(ValueError, match="floating"):
        L.exp(np.zeros(6, dtype=np.int32))


@given(twists())
def test_jaxlie_interop(xi):
    T = L.exp(xi)
    # jaxlie orders its tangent (v, ω). Below |ω| = 1e-5 jaxlie 1.5's exp takes
    # V ≈ R (first-order wrong: the ω̂ coefficient is ½, not 1), so compare there
    # only to O(|ω||v|).
    Tj = jaxlie.SE3.exp(L.twist_to_jaxlie(xi))
    atol = 1e-9 if np.linalg.norm(xi[:3]) > 1e-5 else 1e-5 * (1 + np.abs(xi).max())
    np.testing.assert_allclose(Tj.as_matrix(), T, atol=atol)
    np.testing.assert_allclose(L.from_jaxlie(L.to_jaxlie(T)), T, atol=1e-9)
    np.testing.assert_allclose(L.twist_from_jaxlie(L.twist_to_jaxlie(xi)), xi)
    np.testing.assert_allclose(L.as_matrix(Tj), Tj.as_matrix())


@given(st.floats(0, np.pi))
def test_so3_log_norm_is_angle(theta):
    w = np.array([0.0, 0.6, 0.8]) * theta
    np.testing.assert_allclose(
        np.linalg.norm(L.so3_log(L.so3_exp(w))), theta, atol=1e-7
    )
