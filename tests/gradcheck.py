"""Shared by the gradient tests: a problem, a sampled loss, finite differences.

The finite differences use a 5-point stencil with a step of 1e-3: the
converged solve is a function of its inputs only up to the stopping tolerance
(≈ 1e-8 jumps where the iteration count changes), so tiny steps amplify that
noise and large ones need the higher-order stencil.
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from helpers import random_keyframes

import se3jax as sj

XI = np.array([0.3, -0.2, 0.5, 1.0, -0.4, 0.2])  # a pose tangent direction


def fd5(f, eps=1e-3):
    return (8 * (f(eps) - f(-eps)) - (f(2 * eps) - f(-2 * eps))) / (12 * eps)


def assert_matches_fd(label, checks, rtol=1e-5):
    """Each ``(name, implicit, fd)`` agrees to ``rtol`` of itself or of 1% of the largest."""
    scale = max(abs(float(fd)) for _, _, fd in checks)
    for name, ad, fd in checks:
        print(f"{label} {name:16s} implicit {float(ad): .10e}  fd {float(fd): .10e}")
        assert abs(float(ad) - float(fd)) <= rtol * max(abs(float(fd)), 1e-2 * scale), (
            name,
            float(ad),
            float(fd),
        )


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
