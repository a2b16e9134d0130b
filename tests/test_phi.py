"""Matrix-free Φ actions (``se3jax.lie.phi``) and the Gauss–Newton linear residual.

The fast path must agree with the matrix forms of ``se3jax.lie`` everywhere,
including the Taylor branches near 0 and the region near π, and its derivatives
must stay finite at the singular points.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tol
from hypothesis import given
from strategies import twists

import se3jax as sj
from se3jax import lie as L
from se3jax.lie import phi as P

jax.config.update("jax_enable_x64", True)


def _hessian(f):
    # Forward over forward: the same autodiff Hessian as jax.hessian (forward
    # over reverse), a smaller program to compile for these few inputs.
    return jax.jacfwd(jax.jacfwd(f))


def _pair(theta, seed, dtype=np.float64):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    xi = np.concatenate([theta * axis, rng.normal(size=3)])
    return jnp.asarray(xi, dtype), jnp.asarray(rng.normal(size=6), dtype)


@given(twists(max_angle=3.1), twists(max_angle=3.1))
def test_actions_match_matrices(xi, eta):
    xi, eta = jnp.asarray(xi), jnp.asarray(eta)
    np.testing.assert_allclose(P.dexp_apply(xi, eta), L.dexp(xi) @ eta, atol=1e-12)
    np.testing.assert_allclose(
        P.dexp_inv_apply(xi, eta), L.dexp_inv(xi) @ eta, atol=1e-11
    )
    np.testing.assert_allclose(
        P.so3_exp_apply(xi[:3], eta[:3]), L.so3_exp(xi[:3]) @ eta[:3], atol=1e-12
    )
    # Rounding relative to |a||b| (XLA may fuse a multiply-add, and flushes
    # subnormal products to zero, where numpy keeps them).
    a, b = np.asarray(xi[:3]), np.asarray(eta[:3])
    scale = np.linalg.norm(a) * np.linalg.norm(b)
    np.testing.assert_allclose(
        P.cross(xi[:3], eta[:3]),
        np.cross(a, b),
        rtol=1e-12,
        atol=1e-15 * scale + 1e-300,
    )


@pytest.mark.parametrize("theta", [0.0, 1e-7, 0.2, 0.9, 1.1, 2.5, np.pi - 1e-6, np.pi])
def test_actions_match_matrices_by_dtype(theta, dtype):
    # θ on both sides of each dtype's Taylor threshold (0.3 f64, 1.0 f32).
    xi, eta = _pair(theta, seed=3, dtype=dtype)
    scale = 1 + float(jnp.abs(xi).max()) ** 3
    t = tol(dtype, 1e-13, 2e-5) * scale
    np.testing.assert_allclose(P.dexp_apply(xi, eta), L.dexp(xi) @ eta, atol=t)
    np.testing.assert_allclose(
        P.dexp_inv_apply(xi, eta), L.dexp_inv(xi) @ eta, atol=50 * t
    )
    assert P.dexp_apply(xi, eta).dtype == dtype


def test_broadcasting():
    xi, eta = _pair(1.3, seed=1)
    xs = jnp.stack([xi, 0.5 * xi, 0 * xi])
    out = P.dexp_apply(xs[:, None], eta)  # (3, 1, 6) with (6,)
    assert out.shape == (3, 1, 6)
    for i in range(3):
        np.testing.assert_allclose(out[i, 0], L.dexp(xs[i]) @ eta, atol=1e-13)


@pytest.mark.parametrize("theta", [0.0, 1e-8, np.pi - 1e-6, np.pi])
def test_derivatives_finite_at_singular_points(theta, dtype):
    xi, eta = _pair(theta, seed=4, dtype=dtype)
    for f in (P.dexp_apply, P.dexp_inv_apply):
        for jac in (jax.jacfwd, jax.jacrev):
            g = jac(f, argnums=(0, 1))(xi, eta)
            assert all(np.isfinite(x).all() for x in g), (f.__name__, theta)
    h = jax.hessian(lambda x: jnp.sum(P.dexp_apply(x, eta) ** 2))(xi)
    assert np.isfinite(h).all()


@pytest.mark.parametrize("theta", [0.0, 1e-7, 0.9, 2.5, np.pi - 1e-6, np.pi])
def test_chart_rates_invert_the_body_rates(theta, dtype):
    # ξ̇, ξ̈, ξ⃛ from the body twist and its rates, against the forward map
    # (twist_rate_jerk, Φ's series); the lower orders need no higher rates,
    # and SO(3)'s rates are the rotational parts.
    xi, d1 = _pair(theta, seed=11, dtype=dtype)
    _, d2 = _pair(theta, seed=12, dtype=dtype)
    _, d3 = _pair(theta, seed=13, dtype=dtype)
    rates = P.twist_rate_jerk(xi, d1, d2, d3)
    got = P.chart_rates(xi, *rates)
    t = tol(dtype, 1e-11, 2e-5)
    for g, want in zip(got, (d1, d2, d3), strict=True):
        assert g.dtype == dtype
        np.testing.assert_allclose(
            g, want, rtol=t, atol=t * (1 + float(jnp.abs(want).max()))
        )
    for k in (1, 2):
        for a, b in zip(P.chart_rates(xi, *rates[:k]), got, strict=False):
            np.testing.assert_allclose(a, b, rtol=t, atol=t)
    rot = P.so3_chart_rates(xi[:3], *(r[:3] for r in rates))
    for a, want in zip(rot, (d1, d2, d3), strict=True):
        np.testing.assert_allclose(
            a, want[:3], rtol=t, atol=t * (1 + float(jnp.abs(want).max()))
        )
    grad = jax.grad(lambda x: sum(jnp.sum(r**2) for r in P.chart_rates(x, *rates)))(xi)
    assert np.isfinite(grad).all()


def test_chart_rates_broadcast():
    # ξ of a batch with one set of rates: each member as on its own.
    rng = np.random.default_rng(14)
    xi = jnp.asarray(rng.normal(size=(2, 6)))
    rates = [jnp.asarray(rng.normal(size=6)) for _ in range(3)]
    for f, d in ((P.chart_rates, 6), (P.so3_chart_rates, 3)):
        out = f(xi[:, :d], *(r[:d] for r in rates))
        for i in range(2):
            one = f(xi[i, :d], *(r[:d] for r in rates))
            for a, b in zip(out, one, strict=True):
                assert a.shape == (2, d)
                np.testing.assert_allclose(a[i], b, rtol=1e-14, atol=1e-14)


@jax.jit
def _relative_log_derivatives(g0, g1, probe):
    # Value, gradient and Hessian at 0 of probe · log, exact and quadratic:
    # SO(3) (the rotation blocks, probe[:3]) and SE(3).
    R0, R1 = g0[:3, :3], g1[:3, :3]

    def exact3(x):
        moved = jnp.swapaxes(R0 @ L.so3_exp(x[:3]), -1, -2) @ (R1 @ L.so3_exp(x[3:]))
        return probe[:3] @ L.so3_log(moved)

    def model3(x):
        return probe[:3] @ P.so3_relative_log_quadratic(R0, R1, x[:3], x[3:])

    def exact6(x):
        return probe @ L.log(L.inverse(g0 @ L.exp(x[:6])) @ (g1 @ L.exp(x[6:])))

    def model6(x):
        return probe @ P.relative_log_quadratic(g0, g1, x[:6], x[6:])

    out = []
    for exact, model, n in ((exact3, model3, 6), (exact6, model6, 12)):
        x0 = jnp.zeros(n, probe.dtype)
        for f in (lambda f: f, jax.grad, _hessian):
            out.append((f(exact)(x0), f(model)(x0)))
    return out


@pytest.mark.parametrize("theta", [0.0, 1e-7, 0.9, 2.5, np.pi - 1e-3])
def test_relative_log_quadratic_has_the_logarithms_derivatives(theta, dtype):
    # Value, gradient and Hessian in (δ₀, δ₁) at 0 against autodiff through
    # the logarithm of the moved poses, SO(3) and SE(3), from Δ = 0 to near π.
    rng = np.random.default_rng(15)
    axis = rng.normal(size=3)
    rel = np.concatenate([theta * axis / np.linalg.norm(axis), rng.normal(size=3)])
    g0 = L.exp(jnp.asarray(rng.normal(size=6), dtype))
    g1 = g0 @ L.exp(jnp.asarray(rel, dtype))
    probe = jnp.asarray(rng.normal(size=6), dtype)
    t = tol(dtype, 1e-10, 1e-4)
    for want, got in _relative_log_derivatives(g0, g1, probe):
        assert got.dtype == dtype and np.isfinite(got).all()
        np.testing.assert_allclose(
            got, want, rtol=t, atol=t * (1 + float(jnp.abs(want).max()))
        )


def test_chart_rates_take_one_to_three_rates():
    with pytest.raises(ValueError, match="one to three rates"):
        P.so3_chart_rates(jnp.zeros(3))
    with pytest.raises(ValueError, match="one to three rates"):
        P.chart_rates(jnp.zeros(6), *([jnp.zeros(6)] * 4))


@pytest.mark.parametrize("theta", [1e-3, 0.5, 2.0, np.pi - 1e-3])
def test_twist_and_rate_is_the_body_velocity(theta):
    # V = g⁻¹ġ and V̇ of g(t) = exp(ξ(t)) by finite differences of the group curve.
    xi0, d1 = _pair(theta, seed=5)
    _, d2 = _pair(theta, seed=6)
    xi_t = lambda t: xi0 + t * d1 + 0.5 * t * t * d2  # noqa: E731
    V, Vd = P.twist_and_rate(xi0, d1, d2)

    def body(t, h=1e-5):
        g = L.exp(xi_t(t))
        return L.vee(L.inverse(g) @ (L.exp(xi_t(t + h)) - L.exp(xi_t(t - h))) / (2 * h))

    np.testing.assert_allclose(V, body(0.0), atol=1e-8)
    np.testing.assert_allclose(Vd, (body(1e-4) - body(-1e-4)) / 2e-4, atol=1e-5)


def _coupled_metric():
    rng = np.random.default_rng(2)
    Q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    return sj.LeftInvariant(jnp.asarray(Q @ np.diag(np.arange(1, 7.0)) @ Q.T))


def _element(step, dtype):
    """Two nodes ``(g, V)`` whose relative pose is of the kind ``step``."""
    rng = np.random.default_rng(8)
    g0 = L.exp(jnp.asarray(rng.normal(size=6)))
    rel = rng.normal(size=6)
    if step in ("near identity", "rest"):
        rel = 1e-6 * rel
    elif step == "near pi":
        rel[:3] *= (np.pi - 1e-3) / np.linalg.norm(rel[:3])
    g = jnp.stack([g0, g0 @ L.exp(jnp.asarray(rel))]).astype(dtype)
    V = jnp.asarray(rng.normal(size=(2, 6)), dtype)
    if step == "rest":  # ξ small at every quadrature point: the Taylor branches
        V = 1e-6 * V
    return g, V


@pytest.mark.parametrize(
    ("metric", "dtype", "steps"),
    [
        ("pb", jnp.float64, ("random", "near identity", "rest", "near pi")),
        ("coupled", jnp.float64, ("random", "near pi")),
        ("pb", jnp.float32, ("random", "near pi")),
    ],
)
def test_structured_jacobian_is_exact(metric, dtype, steps):
    # Gauss–Newton uses HermiteScheme.residual_jacobian (closed-form point
    # Jacobians, _pointjac.py); its value and Jacobian must equal forward mode
    # through the exact retracted residual, also where the element's relative
    # rotation takes the Taylor branches (near identity) or is close to π.
    # One program per metric and dtype, vmapped over the kinds of step.
    from se3jax._methods.hermite import HermiteData, HermiteScheme
    from se3jax._methods.minaccel import residual_factor

    metric = sj.ParkBrockett(1.0, 2.0) if metric == "pb" else _coupled_metric()
    U = residual_factor(metric.matrix()).astype(dtype)
    sc = HermiteScheme()
    g, V = (
        jnp.stack(x) for x in zip(*(_element(s, dtype) for s in steps), strict=True)
    )
    d = HermiteData(jnp.asarray(0.7, dtype))

    @jax.jit
    @jax.vmap
    def both(g, V):
        def exact(x):
            return sc.element_residual(sc.retract_local((g, V), x), d, metric, U)

        x0 = jnp.zeros((2, 12), dtype)
        return sc.residual_jacobian((g, V), d, metric, U), (
            exact(x0),
            jax.jacfwd(exact)(x0),
        )

    (Js, rs), (r_ex, J_ex) = both(g, V)
    for i, step in enumerate(steps):
        J, r = Js[i], rs[i]
        Je = J_ex[i].reshape(r.shape[0], 24)
        if dtype == jnp.float64:
            np.testing.assert_allclose(r, r_ex[i], atol=1e-13, err_msg=step)
            np.testing.assert_allclose(J, Je, rtol=1e-10, atol=1e-11, err_msg=step)
        else:
            scale = float(jnp.abs(Je).max())
            np.testing.assert_allclose(
                r, r_ex[i], atol=1e-5 * float(jnp.abs(r).max()), err_msg=step
            )
            np.testing.assert_allclose(J, Je, atol=2e-5 * scale, err_msg=step)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_element_map_curvature_is_exact(dtype):
    # energy_hessian's second derivative of x → y = (Δ', V₀', m₁') in closed
    # form (ymap_curvature) against autodiff through the matrix log, on
    # its own: in the element Hessian it is a fraction of MᵀHyM. Angles 0,
    # below the Taylor thresholds, generic, near π.
    from se3jax._methods.hermite import _element_map, ymap_curvature
    from se3jax.lie.se3 import exp, inverse, log

    rng = np.random.default_rng(4)
    cases = []
    for theta in (0.0, 0.2, 1.7, np.pi - 1e-4):
        axis = rng.normal(size=3)
        rel = np.concatenate([theta * axis / np.linalg.norm(axis), rng.normal(size=3)])
        cases.append(
            (rng.normal(size=6), rel, rng.normal(size=(2, 6)), rng.normal(size=18))
        )
    a0, rel, V, gy = (np.stack(c) for c in zip(*cases, strict=True))

    def ref(a0, rel, V, gy):
        g0 = exp(a0)
        g1 = g0 @ exp(rel)

        def ymap(x):
            x = x.reshape(2, 12)
            dl = log(inverse(g0 @ exp(x[0, :6])) @ (g1 @ exp(x[1, :6])))
            return jnp.concatenate(
                [dl, V[0] + x[0, 6:], P.dexp_inv_apply(dl, V[1] + x[1, 6:])]
            )

        return _hessian(lambda x: gy @ ymap(x))(jnp.zeros(24, a0.dtype))

    def closed(a0, rel, V, gy):
        g0 = exp(a0)
        delta, _, P0, P1, C = _element_map(jnp.stack([g0, g0 @ exp(rel)]), V)
        return ymap_curvature(delta, V[1], gy, P0, P1, C)

    args = [jnp.asarray(x, dtype) for x in (a0, rel, V, gy)]
    H_ref = jax.jit(jax.vmap(ref))(*args)
    H = jax.jit(jax.vmap(closed))(*args)
    assert H.dtype == dtype
    err = jnp.max(jnp.abs(H - H_ref), (1, 2)) / jnp.max(jnp.abs(H_ref), (1, 2))
    np.testing.assert_array_less(err, tol(dtype, 1e-10, 1e-4))


@pytest.mark.parametrize(
    ("metric", "dtype"),
    [
        (sj.ParkBrockett(1.0, 2.0), jnp.float32),
        (sj.Klein(), jnp.float64),
        ("coupled", jnp.float64),
    ],
)
def test_structured_hessian_is_exact(metric, dtype):
    # Newton, the certificate and the implicit gradient use
    # HermiteScheme.energy_hessian; it must equal the autodiff Hessian of the exact
    # retracted element energy, whatever the metric and relative pose:
    # random, near the identity, near π; on valid and on ragged steps.
    from se3jax._methods.hermite import HermiteData, HermiteScheme

    if metric == "coupled":
        metric = _coupled_metric()
    sc = HermiteScheme()
    rng = np.random.default_rng(9)
    rel = rng.normal(size=(5, 6))
    rel[1] *= 1e-7
    rel[2, :3] *= (np.pi - 1e-4) / np.linalg.norm(rel[2, :3])
    # Below both dtypes' Taylor thresholds, translation O(1).
    rel[4, :3] *= 0.2 / np.linalg.norm(rel[4, :3])
    g0 = [L.exp(jnp.asarray(x)) for x in rng.normal(size=(5, 6))]
    g = jnp.stack(
        [
            jnp.stack([a, a @ L.exp(jnp.asarray(r))])
            for a, r in zip(g0, rel, strict=True)
        ]
    )
    g = g.astype(dtype)
    V = jnp.asarray(rng.normal(size=(5, 2, 6)), dtype)
    h = jnp.asarray([0.7, 1.3, 0.4, 0.9, 1.1], dtype)
    # (The near-identity step weighted 1: a zero flag would zero both sides.)
    on = jnp.asarray([1.0, 1.0, 0.5, 0.0, 1.0], dtype)

    def both(g, V, d):
        def exact(x):
            return sc.element_energy(sc.retract_local((g, V), x), d, metric)

        x0 = jnp.zeros((2, 12), dtype)
        ref = exact(x0), jax.grad(exact)(x0).reshape(24), _hessian(exact)(x0)
        return sc.energy_hessian((g, V), d, metric), (*ref[:2], ref[2].reshape(24, 24))

    # (Ragged data only: the valid-step path differs by the final factor.)
    run = jax.jit(
        jax.vmap(lambda g, V, h, o: both(g, V, HermiteData(h, o))),
        compiler_options=sj.compiler_options(),
    )
    (e, gx, H), (e_ref, g_ref, H_ref) = run(g, V, h, on)
    assert H.dtype == dtype
    scale = jnp.max(jnp.abs(H_ref), (1, 2)) + 1
    np.testing.assert_allclose(e, e_ref, rtol=tol(dtype, 1e-12, 1e-5))
    err_g = jnp.max(jnp.abs(gx - g_ref), 1) / scale
    err_h = jnp.max(jnp.abs(H - H_ref), (1, 2)) / scale
    np.testing.assert_array_less(err_g, tol(dtype, 1e-12, 1e-5))
    np.testing.assert_array_less(err_h, tol(dtype, 1e-12, 1e-5))
