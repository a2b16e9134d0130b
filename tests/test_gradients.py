"""Gradients through min_accel (implicit differentiation): Park–Brockett, hermite, quintic and fd,
float32, forward mode through a certified solve.

Every reverse-mode gradient is checked against central finite differences of
the same jitted loss. The finite differences use a 5-point stencil with a
step of 1e-3: the converged solve is a function of its inputs only up to the
stopping tolerance (≈ 1e-8 jumps where the iteration count changes), so tiny
steps amplify that noise and large ones need the higher-order stencil.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gradcheck import (
    XI,
    assert_matches_fd,
    fd5,
    loss_fns,
    perturbations,
    problem,
    sampled_loss,
)

import se3jax as sj

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("scheme", ["hermite", "quintic", "fd"])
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
    assert_matches_fd(scheme, checks)


def test_forward_mode_through_a_certified_solve_matches_reverse_mode(monkeypatch):
    # Forward mode through certify=True, against reverse mode through
    # certify=False (which the finite-difference tests check): one compilation
    # covers both rules. certify=True forms the exact Hessian and the mixed
    # terms at the solution for the inertia, and the implicit rule must reuse
    # them: it forms neither those terms nor an autodiff gradient of its own.
    import se3jax._solver.implicit as imp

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
