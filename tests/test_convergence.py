"""Convergence of the default solver: iterations that do not grow with the mesh.

A coupled spatial inertia (centre of mass off the body origin), where JᵀJ
misses much of the curvature, and Park–Brockett on a fine mesh; and the step
(retraction) that keeps twists consistent with their poses, which long steps
on fine meshes need.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_keyframes

import se3jax as sj

L = sj.lie


def _sixteen_sets():
    sets = [random_keyframes(s, n=5) for s in range(16)]
    return jax.tree.map(lambda *a: jnp.stack(a), *sets)


@pytest.mark.slow
@pytest.mark.parametrize(
    "metric, m, cap",
    [("inertia", 4, 12), ("inertia", 32, 12), ("park-brockett", 512, 8)],
)
def test_default_solver_iterations_do_not_grow_with_the_mesh(metric, m, cap):
    # A coupled spatial inertia (centre of mass off the body origin), where
    # JᵀJ misses much of the curvature, and Park–Brockett on a fine mesh:
    # the secant-corrected Gauss–Newton converges in a few steps on every set.
    W = {
        "inertia": sj.LeftInvariant.spatial_inertia(
            2.0, np.diag([0.5, 1.0, 1.5]), [0.3, -0.2, 0.4]
        ),
        "park-brockett": sj.ParkBrockett(),
    }[metric]

    def info(kf):
        return sj.min_accel(kf, W, samples_per_segment=m, certify=False).info

    out = jax.tree.map(np.asarray, jax.jit(jax.vmap(info))(_sixteen_sets()))
    assert out["converged"].all()
    assert out["iterations"].max() <= cap, out["iterations"]
    # Every accepted step lowers the energy.
    h = out["energy_history"]
    steps = np.diff(h, axis=1)
    assert np.all(steps[np.isfinite(steps)] < 0)


@pytest.mark.parametrize("group", ["se3", "so3"])
def test_the_step_moves_twists_with_their_poses(group):
    # retract: to first order the chart g exp(δ), V + dV the derivatives are
    # taken in; exactly, for dV = δ̇ − ad_δ V, the body twist of g(t) exp(δ(t)).
    from se3jax._methods.hermite import HermiteScheme
    from se3jax._methods.so3hermite import SO3HermiteScheme
    from se3jax.lie.so3 import so3_exp, unskew

    rng = np.random.default_rng(3)
    k = 6 if group == "se3" else 3
    a, b, c, d0, d1, d2 = (rng.normal(size=(2, k)) for _ in range(6))
    d0 = 1.5 * d0  # a long step: rotations of about 2 rad
    if group == "se3":
        scheme, E = HermiteScheme(), L.exp

        def twist(T, dT):
            return L.vee(L.inverse(T) @ dT)

        def ad(x, V):
            return jnp.einsum("nij,nj->ni", L.ad(x), V)
    else:
        scheme, E = SO3HermiteScheme(), so3_exp

        def twist(T, dT):
            return unskew(jnp.swapaxes(T, -1, -2) @ dT)

        def ad(x, V):
            return jnp.cross(x, V)

    def g(t):
        return E(a + t * b + t * t * c)

    def delta(t):
        return d0 + t * d1 + t * t * d2

    t0 = 0.7
    g0, dg0 = jax.jvp(g, (t0,), (1.0,))
    V0 = twist(g0, dg0)
    dl, ddl = jax.jvp(delta, (t0,), (1.0,))
    moved, dmoved = jax.jvp(lambda t: g(t) @ E(delta(t)), (t0,), (1.0,))
    x = jnp.concatenate([dl, ddl - ad(dl, V0)], -1)
    g1, V1 = scheme.retract((g0, V0), x)
    np.testing.assert_allclose(g1, moved, atol=1e-12)
    np.testing.assert_allclose(V1, twist(moved, dmoved), atol=1e-11)
    # Its derivative at x = 0 is the chart's: the linearisations are unchanged.
    dx = jnp.asarray(rng.normal(size=x.shape))
    zero = jnp.zeros_like(x)
    step = jax.jvp(lambda y: scheme.retract((g0, V0), y), (zero,), (dx,))[1]
    chart = jax.jvp(lambda y: scheme.retract_local((g0, V0), y), (zero,), (dx,))[1]
    for u, v in zip(step, chart, strict=True):
        np.testing.assert_allclose(u, v, atol=1e-12)
