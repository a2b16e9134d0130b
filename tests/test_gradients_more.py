"""Gradients through min_accel under a coupled metric and the Klein form, and through the
closed-form methods (expmap_spline, geodesic_path), against finite differences
(tests/gradcheck.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gradcheck import (
    assert_matches_fd,
    fd5,
    loss_fns,
    perturbations,
    problem,
    sampled_loss,
)

import se3jax as sj

pytestmark = pytest.mark.slow


def test_min_accel_gradient_wrt_coupled_metric():
    kf, ts = problem()
    W0 = sj.LeftInvariant.spatial_inertia(
        2.0, jnp.diag(jnp.array([0.3, 0.5, 0.4])), jnp.array([0.2, -0.1, 0.15])
    ).matrix()
    dW = jnp.asarray(np.random.default_rng(0).normal(size=(6, 6)))
    dW = 0.5 * (dW + dW.T)

    def loss(W):
        tr = sj.min_accel(kf, sj.LeftInvariant(W), certify=False)
        return sampled_loss(tr, ts), tr.info["converged"]

    value_and_grad = jax.jit(jax.value_and_grad(loss, has_aux=True))
    (_, conv), g = value_and_grad(W0)
    assert bool(conv)
    ad = float(jnp.sum(g.matrix() * dW) if hasattr(g, "matrix") else jnp.sum(g * dW))
    fd = float(fd5(lambda e: value_and_grad(W0 + e * dW)[0][0]))
    print(f"dW: implicit {ad:.10e} fd {fd:.10e}")
    assert abs(ad - fd) <= 1e-5 * abs(fd)


def test_klein_gradients_match_finite_differences():
    # The decoupled solve (rotation cubic, one banded solve) differentiated by
    # the implicit rule of the SE(3) stationarity conditions: keyframe times,
    # end twists and poses, the Klein energy included in the loss.
    kf, _ = problem()
    L, G = loss_fns("hermite", "klein")
    gk, _ = G(kf, sj.Klein())
    checks = [
        (name, pick(gk), fd5(lambda e, p=perturbed: L(p(e), sj.Klein())))
        for name, pick, perturbed in perturbations(kf)
    ]
    assert_matches_fd("klein", checks)


@pytest.mark.parametrize("method", ["expmap-global", "expmap-local", "geodesic"])
def test_closed_form_methods_gradients(method):
    kf, ts = problem()
    fn = {
        "expmap-global": lambda k: sj.expmap_spline(k, chart="global"),
        "expmap-local": lambda k: sj.expmap_spline(k, chart="local"),
        "geodesic": sj.geodesic_path,
    }[method]

    def loss(kf):
        return jnp.sum(jnp.sin(fn(kf).pose(ts)[:, :3, :]) ** 2)

    L = jax.jit(loss)
    gk = jax.jit(jax.grad(loss))(kf)
    for name, pick, perturbed in perturbations(kf):
        if method == "geodesic" and "twist" in name:
            continue  # geodesics ignore the end twists
        ad, fd = float(pick(gk)), float(fd5(lambda e, p=perturbed: L(p(e))))
        assert abs(ad - fd) <= 1e-6 * max(abs(fd), 1.0), (name, ad, fd)
