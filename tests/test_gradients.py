"""Gradients through min_accel (implicit differentiation), expmap_spline, geodesic_path.

Every reverse-mode gradient is checked against central finite differences of
the same jitted loss. The finite differences use a 5-point stencil with a
step of 1e-3: the converged solve is a function of its inputs only up to the
stopping tolerance (≈ 1e-8 jumps where the iteration count changes), so tiny
steps amplify that noise and large ones need the higher-order stencil.
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_keyframes

import se3jax as sj

pytestmark = pytest.mark.slow

XI = np.array([0.3, -0.2, 0.5, 1.0, -0.4, 0.2])  # a pose tangent direction


def fd5(f, eps=1e-3):
    return (8 * (f(eps) - f(-eps)) - (f(2 * eps) - f(-2 * eps))) / (12 * eps)


@functools.cache
def problem(dtype=np.float64):
    kf = random_keyframes(11, n=4, dtype=dtype)
    ts = jnp.linspace(kf.times[0], kf.times[-1], 37)
    return kf, ts


def sampled_loss(traj, ts):
    P = traj.pose(ts)
    return jnp.sum(jnp.sin(P[:, :3, :]) ** 2) + 1e-3 * traj.info["energy"]


@functools.cache
def loss_fns(scheme, metric_kind, dtype=np.float64):
    _, ts = problem(dtype)

    def loss(kf, metric):
        tr = sj.min_accel(kf, metric, scheme=scheme, certify=False)
        return sampled_loss(tr, ts)

    # One compiled program gives both the loss (for the finite differences) and
    # its gradient: the suite is compile-bound, and a separate jit(loss) would
    # compile the solve a second time.
    value_and_grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
    return (lambda kf, metric: value_and_grad(kf, metric)[0]), (
        lambda kf, metric: value_and_grad(kf, metric)[1]
    )


def perturbations(kf):
    """(name, gradient → directional derivative, ε → perturbed kf)."""

    def set_(field, idx):
        return lambda e: eqx.tree_at(
            lambda k: getattr(k, field), kf, getattr(kf, field).at[idx].add(e)
        )

    def pose_tangent(i):
        def perturbed(e):
            P = kf.poses.at[i].set(kf.poses[i] @ sj.lie.exp(e * jnp.asarray(XI)))
            return eqx.tree_at(lambda k: k.poses, kf, P)

        direction = kf.poses[i] @ sj.lie.hat(jnp.asarray(XI))
        return (lambda g: jnp.sum(g.poses[i] * direction)), perturbed

    out = []
    for i in (0, 1, 3):
        out.append((f"times[{i}]", lambda g, i=i: g.times[i], set_("times", i)))
    for j in (1, 4):
        out.append(
            (
                f"twist_start[{j}]",
                lambda g, j=j: g.twist_start[j],
                set_("twist_start", j),
            )
        )
        out.append(
            (f"twist_end[{j}]", lambda g, j=j: g.twist_end[j], set_("twist_end", j))
        )
    for i in (1, 2):
        out.append((f"pose[{i}] tangent", *pose_tangent(i)))
    return out


@pytest.mark.parametrize("scheme", ["hermite", "fd"])
def test_min_accel_gradients_match_finite_differences(scheme):
    kf, _ = problem()
    metric = sj.ParkBrockett(1.3, 0.7)
    L, G = loss_fns(scheme, "pb")
    gk, gm = G(kf, metric)
    checks = [
        ("alpha", gm.alpha, fd5(lambda e: L(kf, sj.ParkBrockett(1.3 + e, 0.7)))),
        ("beta", gm.beta, fd5(lambda e: L(kf, sj.ParkBrockett(1.3, 0.7 + e)))),
    ]
    for name, pick, perturbed in perturbations(kf):
        checks.append((name, pick(gk), fd5(lambda e, p=perturbed: L(p(e), metric))))
    scale = max(abs(float(fd)) for _, _, fd in checks)
    for name, ad, fd in checks:
        print(f"{scheme} {name:16s} implicit {float(ad): .10e}  fd {float(fd): .10e}")
        assert abs(float(ad) - float(fd)) <= 1e-5 * max(abs(float(fd)), 1e-2 * scale), (
            name,
            float(ad),
            float(fd),
        )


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


def test_forward_mode_through_a_certified_solve_matches_reverse_mode(monkeypatch):
    # Forward mode through certify=True, against reverse mode through
    # certify=False (which the finite-difference tests check): one compilation
    # covers both rules. certify=True forms the exact Hessian and the mixed
    # terms at the solution for the inertia, and the implicit rule must reuse
    # them: it forms neither those terms nor an autodiff gradient of its own.
    import se3jax._implicit as imp

    calls = []
    terms, lin = imp.element_terms, imp.newton_linearize

    def counting_terms(p, state):
        calls.append("element_terms")
        return terms(p, state)

    def counting_lin(p, state, num_nodes, with_hessian=True):
        calls.append("newton_linearize")
        return lin(p, state, num_nodes, with_hessian)

    monkeypatch.setattr(imp, "element_terms", counting_terms)
    monkeypatch.setattr(imp, "newton_linearize", counting_lin)
    kf, ts = problem()
    metric = sj.ParkBrockett(1.3, 0.7)
    _, G = loss_fns("hermite", "pb")
    gk, gm = G(kf, metric)
    calls.clear()  # loss_fns' certify=False trace forms its terms in the rule
    direction = kf.poses[2] @ sj.lie.hat(jnp.asarray(XI))
    dkf = jax.tree.map(jnp.zeros_like, kf)
    dkf = eqx.tree_at(lambda k: k.poses, dkf, dkf.poses.at[2].set(direction))
    dkf = eqx.tree_at(lambda k: k.times, dkf, dkf.times.at[1].set(0.7))
    dmet = sj.ParkBrockett(jnp.asarray(0.2), jnp.asarray(-0.5))

    def loss(kf, metric):  # certify=True: a trace of its own
        return sampled_loss(sj.min_accel(kf, metric, certify=True), ts)

    _, jvp = jax.jit(lambda a, b: jax.jvp(loss, (a, b), (dkf, dmet)))(kf, metric)
    assert not calls, calls  # the certificate's terms, reused
    rev = (
        jnp.sum(gk.poses * dkf.poses)
        + jnp.sum(gk.times * dkf.times)
        + 0.2 * gm.alpha
        - 0.5 * gm.beta
    )
    np.testing.assert_allclose(float(jvp), float(rev), rtol=1e-9)


def test_float32_gradients_are_finite():
    kf, _ = problem(np.float32)
    _, G = loss_fns("hermite", "pb", np.float32)
    gk, gm = G(kf, sj.ParkBrockett(jnp.float32(1.3), jnp.float32(0.7)))
    leaves = jax.tree.leaves((gk, gm))
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in leaves)
    assert all(x.dtype == jnp.float32 for x in leaves)
    # and they agree with float64 to float32 accuracy
    _, G64 = loss_fns("hermite", "pb")
    gk64, _ = G64(problem()[0], sj.ParkBrockett(1.3, 0.7))
    np.testing.assert_allclose(gk.times, gk64.times, rtol=2e-2, atol=2e-2)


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
