"""Product metrics solved split: exact clamped-spline position, SO(3) rotation.

References computed another way: scipy's CubicSpline for the position, the
coupled SE(3) solve (``decouple=False``) for the rotation, forward mode
through the element residual for the SO(3) Jacobian.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_keyframes
from paper import paper_solve, planar_error
from scipy.interpolate import CubicSpline

import se3jax as sj
from se3jax._methods.hermite import HermiteData
from se3jax._methods.so3hermite import RotationMetric, SO3HermiteScheme
from se3jax._methods.so3septic import SO3SepticScheme

N = 5


@pytest.fixture(scope="module")
def kf():
    return random_keyframes(0, n=N)


@pytest.fixture(scope="module")
def split(kf):
    return sj.min_accel(kf)


def _dense(kf, k=40):
    return jnp.linspace(kf.times[0], kf.times[-1], k)


@pytest.mark.parametrize("ends", ["clamped", "natural", "mixed"])
def test_position_is_the_clamped_spline(kf, split, ends):
    if ends == "clamped":
        tr, k = split, kf
    else:
        k = sj.Keyframes(
            kf.poses, kf.times, kf.twist_start if ends == "mixed" else None, None
        )
        tr = sj.min_accel(k)
    t = np.asarray(_dense(k))
    p = np.asarray(k.poses[:, :3, 3])
    R = np.asarray(k.poses[:, :3, :3])
    bc0 = (2, np.zeros(3)) if k.twist_start is None else (1, R[0] @ k.twist_start[3:])
    bc1 = (2, np.zeros(3)) if k.twist_end is None else (1, R[-1] @ k.twist_end[3:])
    ref = CubicSpline(np.asarray(k.times), p, bc_type=(bc0, bc1))
    assert tr.method == "min_accel-split"
    assert bool(tr.info["converged"])
    np.testing.assert_allclose(tr.pose(t)[:, :3, 3], ref(t), rtol=0, atol=1e-12)
    # The body velocity is Rᵀṗ, its rate Rᵀp̈ − ω × v.
    V, Vd = tr.twist_and_rate(t)
    Rt = np.asarray(tr.pose(t)[:, :3, :3])
    v = np.einsum("kji,kj->ki", Rt, ref(t, 1))
    np.testing.assert_allclose(V[:, 3:], v, atol=1e-11)
    vd = np.einsum("kji,kj->ki", Rt, ref(t, 2)) - np.cross(V[:, :3], v)
    np.testing.assert_allclose(Vd[:, 3:], vd, atol=1e-9)


def test_rotation_agrees_with_the_coupled_solve(kf, split):
    # Both discretise the same optimum (the coupled solve in the position too):
    # their difference is discretisation error, shrinking at fourth order.
    t = _dense(kf)
    diffs = []
    for m in (4, 8):
        full = sj.min_accel(kf, decouple=False, samples_per_segment=m)
        assert full.method == "min_accel-hermite" and bool(full.info["converged"])
        a = split if m == 4 else sj.min_accel(kf, samples_per_segment=m)
        diffs.append(float(jnp.max(jnp.abs(a.pose(t) - full.pose(t)))))
        # The exact position lowers the energy below the coupled discretisation's.
        assert float(a.info["energy"]) <= float(full.info["energy"]) * (1 + 1e-9)
    assert diffs[1] < diffs[0] / 8 and diffs[1] < 5e-4, diffs
    e_traj = split.energy(sj.ParkBrockett())
    np.testing.assert_allclose(split.info["energy"], e_traj, rtol=1e-6)


def test_product_metric_rotation_converges(kf):
    # LeftInvariant.product(J, β): an anisotropic J, the rotation a
    # Riemannian cubic under J. Against the coupled solve of the same W,
    # the difference shrinks at fourth order with the mesh.
    J = jnp.diag(jnp.array([1.0, 2.0, 3.0]))
    W = sj.LeftInvariant.product(J, 2.0)
    np.testing.assert_allclose(W.matrix()[3:, 3:], 2.0 * np.eye(3))
    t = _dense(kf)
    errs = []
    for m in (4, 8):
        a = sj.min_accel(kf, W, samples_per_segment=m)
        b = sj.min_accel(kf, sj.LeftInvariant(W.matrix()), samples_per_segment=m)
        assert bool(a.info["converged"]) and bool(b.info["converged"])
        errs.append(float(jnp.max(jnp.abs(a.pose(t) - b.pose(t)))))
    assert errs[1] < errs[0] / 8, errs


def test_decouple_refused_without_a_product_metric(kf):
    coupled = sj.LeftInvariant(np.diag([1.0, 2.0, 3.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="decouple=True needs a product metric"):
        sj.min_accel(kf, coupled, decouple=True)
    with pytest.raises(ValueError, match="decouple=True"):
        sj.min_accel(kf, scheme="fd", decouple=True)
    with pytest.raises(ValueError, match="J must have shape"):
        sj.LeftInvariant.product(jnp.eye(4))


@pytest.mark.parametrize("isotropic", [False, True], ids=["anisotropic", "isotropic"])
def test_so3_element_derivatives_are_autodiff(isotropic):
    # The structured Jacobian and exact Hessian (with its mixed terms) against
    # forward mode / jax.hessian through the element after the retraction, on
    # a generic element and on one with (nearly) equal rotations (Δ ≈ 0).
    # Anisotropic J: every term of A = ω̇ + J⁻¹(ω × Jω); isotropic (a J
    # declared so; statically A = ω̇, and ∂g/∂J in closed form).
    dtype = jnp.float64
    key = jax.random.split(jax.random.PRNGKey(4), 4)
    angle = jnp.array([0.7, 1e-9], dtype)[:, None, None]
    R = sj.lie.so3_exp(angle * jax.random.normal(key[0], (2, 3), dtype))
    om = jnp.broadcast_to(jax.random.normal(key[1], (2, 3), dtype), (2, 2, 3))
    J0 = jnp.diag(jnp.array([1.0, 2, 3], dtype))
    h0 = jnp.asarray(0.3, dtype)
    sc = SO3HermiteScheme()

    @jax.jit
    @functools.partial(jax.vmap, in_axes=(0, 0, None, None))
    def both(R, om, J, h):
        metric = RotationMetric(J, isotropic=isotropic)
        U = jnp.linalg.cholesky(J)
        d = HermiteData(h)

        def at(x, h=h, J=J):
            local = sc.retract_local((R, om), x.reshape(2, 6))
            return local, HermiteData(h), RotationMetric(J, isotropic=isotropic)

        def res(x):
            return sc.element_residual(*at(x)[:2], metric, U)

        def en(x, h=h, J=J):
            return sc.element_energy(*at(x, h, J))

        x0 = jnp.zeros(12, dtype)
        grad_hJ = jax.grad(en)
        mixed_h = jax.jvp(lambda t: grad_hJ(x0, t), (h,), (jnp.ones_like(h),))[1]
        mixed_J = jax.jacfwd(lambda t: grad_hJ(x0, h, t))(J).reshape(12, 9)
        ref = (res(x0), jax.jacfwd(res)(x0), en(x0), grad_hJ(x0), jax.hessian(en)(x0))
        ours = sc.residual_jacobian((R, om), d, metric, U)[::-1]
        e, g, H, Gh, Gw = sc.energy_hessian((R, om), d, metric, mixed=True)
        return (*ours, e, g, H, Gh, Gw), (*ref, mixed_h, mixed_J)

    ours, ref = both(R, om, J0, h0)
    for name, a, b in zip(
        ("r", "J", "e", "g", "H", "Gh", "Gw"), ours, ref, strict=True
    ):
        scale = max(1.0, float(jnp.max(jnp.abs(b))))
        np.testing.assert_allclose(a, b, atol=1e-9 * scale, err_msg=name)
    # |r|² is the element energy.
    np.testing.assert_allclose(jnp.sum(ours[0] ** 2, -1), ours[2], rtol=1e-9)


def test_so3_septic_element_derivatives_are_autodiff():
    # The septic element's Jacobian and Hessian take the chart's logarithm to
    # second order (so3_relative_log_quadratic); against forward mode through
    # the element after the retraction, with the exact logarithm, on a
    # generic element, one with (nearly) equal rotations and one near π.
    dtype = jnp.float64
    key = jax.random.split(jax.random.PRNGKey(5), 5)
    angle = jnp.array([0.7, 1e-9, 3.0], dtype)[:, None, None]
    axis = jax.random.normal(key[0], (2, 3), dtype)
    R = sj.lie.so3_exp(angle * axis / jnp.linalg.norm(axis, axis=-1, keepdims=True))
    rates = [
        jnp.broadcast_to(jax.random.normal(k, (2, 3), dtype), (3, 2, 3))
        for k in key[1:4]
    ]
    J0 = 2.0 * jnp.eye(3, dtype=dtype)
    h0 = jnp.asarray(0.3, dtype)
    sc = SO3SepticScheme()
    hess = lambda f: jax.jacfwd(jax.jacfwd(f))  # noqa: E731

    @functools.partial(jax.jit, compiler_options=sj.compiler_options(optimize=False))
    @functools.partial(jax.vmap, in_axes=(0, 0, 0, 0, None, None))
    def both(R, w, a, b, J, h):
        metric = RotationMetric(J, isotropic=True)
        U = jnp.linalg.cholesky(J)

        def at(x):
            return sc.retract_local((R, w, a, b), x.reshape(2, 12)), HermiteData(h)

        def res(x):
            return sc.element_residual(*at(x), metric, U)

        def en(x):
            return sc.element_energy(*at(x), metric)

        x0 = jnp.zeros(24, dtype)
        ref = (res(x0), jax.jacfwd(res)(x0), en(x0), jax.grad(en)(x0), hess(en)(x0))
        local, d = (R, w, a, b), HermiteData(h)
        ours = sc.residual_jacobian(local, d, metric, U)[::-1]
        return (*ours, *sc.energy_hessian(local, d, metric)), ref

    ours, ref = both(R, *rates, J0, h0)
    for name, a, b in zip(("r", "J", "e", "g", "H"), ours, ref, strict=True):
        scale = max(1.0, float(jnp.max(jnp.abs(b))))
        np.testing.assert_allclose(a, b, atol=1e-9 * scale, err_msg=name)
    np.testing.assert_allclose(jnp.sum(ours[0] ** 2, -1), ours[2], rtol=1e-9)


def test_split_energy_in_beta(kf, split):
    # The curve does not depend on (α, β); the energy is α E_rot + β E_pos.
    tr2 = sj.min_accel(kf, sj.ParkBrockett(1.0, 3.0))
    t = _dense(kf)
    np.testing.assert_allclose(tr2.pose(t), split.pose(t), atol=1e-9)
    e_pos = (tr2.info["energy"] - split.info["energy"]) / 2.0
    from se3jax._methods.split import position_spline

    _, e_ref = position_spline(kf)
    np.testing.assert_allclose(e_pos, e_ref, rtol=1e-10)


@pytest.mark.parametrize("m", [2, 4])
def test_paper_example_is_exact(m):
    # Rotation about a fixed axis: the Riemannian cubic is the angle's clamped
    # cubic, which the Hermite element holds exactly; the position is exact.
    tr = paper_solve("hermite", m, decouple=True)
    assert tr.method == "min_accel-split" and bool(tr.info["converged"])
    assert planar_error(tr) < 1e-12


def test_gradient_in_the_rotational_inertia(kf):
    # The rotation depends on J (an anisotropic product metric): the implicit
    # derivative along a symmetric direction of J against central differences.
    J = jnp.array([[1.0, 0.2, 0.0], [0.2, 2.0, 0.1], [0.0, 0.1, 3.0]])
    dJ = jnp.array([[0.0, 1.0, 0.0], [1.0, 0.5, 0.0], [0.0, 0.0, -1.0]])
    t = _dense(kf, 9)

    @jax.jit
    def loss(J):
        tr = sj.min_accel(kf, sj.LeftInvariant.product(J, 2.0))
        return jnp.sum(jnp.sin(tr.pose(t)[:, :3, :3])), tr.info["converged"]

    (_, ok), (d, _) = jax.jvp(loss, (J,), (dJ,))
    assert bool(ok)
    eps = 1e-5
    fd = (loss(J + eps * dJ)[0] - loss(J - eps * dJ)[0]) / (2 * eps)
    np.testing.assert_allclose(d, fd, rtol=1e-6, atol=1e-8)
    assert abs(float(d)) > 1e-3  # the curve really moves with J
