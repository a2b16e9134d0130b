"""Shared problem generators for the interpolation tests."""

import functools

import jax
import numpy as np

import se3jax as sj


@functools.cache
def _exp():
    # One compiled exp: the generators call it thousands of times per batch,
    # where op-by-op dispatch costs milliseconds a call.
    return jax.jit(sj.lie.exp)


def np_exp(xi):
    """``sj.lie.exp`` of one twist as a float64 numpy matrix (one compiled program)."""
    return np.asarray(_exp()(np.asarray(xi, np.float64)))


def paper_keyframes(dtype=np.float64):
    """The paper's planar example (§5): body twists (ω, v) = (0, 0, ω_z, v_x, v_y, 0)."""
    from se3jax.cli._demo import paper_keyframes as demo_keyframes

    return demo_keyframes(dtype)


def random_keyframes(
    seed,
    n=4,
    max_rel_angle=1.5,
    spread=2.0,
    twists=True,
    dtype=np.float64,
    cumulative=True,
):
    """A random spatial keyframe set; consecutive relative rotations below max_rel_angle.

    With ``cumulative=False`` every pose is the first one times a random motion
    rotating less than max_rel_angle/2, so all stay within the global chart.
    """
    rng = np.random.default_rng(seed)
    poses = []
    T = T0 = np_exp(np.concatenate([rng.normal(size=3), rng.normal(size=3) * spread]))
    for _ in range(n):
        poses.append(T)
        ax = rng.normal(size=3)
        ax /= np.linalg.norm(ax)
        ang = rng.uniform(0.2, 1.0) * max_rel_angle
        step = np.concatenate([ang * ax, rng.normal(size=3) * spread])
        if cumulative:
            T = T @ np_exp(step)
        else:
            T = T0 @ np_exp(step * 0.5)
    times = np.cumsum(np.concatenate([[0.0], rng.uniform(0.3, 1.0, size=n - 1)]))
    ts = tw = None
    if twists:
        ts, tw = rng.normal(size=6), rng.normal(size=6)
    cast = lambda a: None if a is None else np.asarray(a, dtype)  # noqa: E731
    return sj.Keyframes(
        np.stack(poses).astype(dtype), times.astype(dtype), cast(ts), cast(tw)
    )


def piece_limits(traj, k, side):
    """(pose, twist, twist_rate) of piece k exactly at its left (side=0) or right end."""
    from se3jax.lie.phi import twist_and_rate

    c = np.asarray(traj.coeffs[k])  # (D, 6), any degree
    s = 0.0 if side == 0 else float(traj.knots[k + 1] - traj.knots[k])
    j = np.arange(c.shape[0])[:, None]
    xi = np.sum(c * s**j, 0)
    dxi = np.sum((j * c * s ** np.maximum(j - 1, 0))[1:], 0)
    ddxi = np.sum((j * (j - 1) * c * s ** np.maximum(j - 2, 0))[2:], 0)
    V, Vd = twist_and_rate(xi, dxi, ddxi)
    return np.asarray(traj.bases[k] @ sj.lie.exp(xi)), np.asarray(V), np.asarray(Vd)


def spinning_keyframes(n=20, turns=5, dtype=np.float64):
    """A body spinning ``turns`` full turns about a tilted axis while translating."""
    axis = np.array([0.3, -0.5, 1.0])
    axis /= np.linalg.norm(axis)
    times = np.linspace(0.0, 4.0, n)
    poses = []
    for t in times:
        ang = 2 * np.pi * turns * t / times[-1]
        T = np.array(sj.lie.exp(np.concatenate([ang * axis, [0.0, 0.0, 0.0]])))
        T[:3, 3] = [np.cos(t), 0.5 * t, np.sin(2 * t)]
        poses.append(T)
    return sj.Keyframes(np.stack(poses).astype(dtype), times.astype(dtype))


def hermite_interpolant(poses, twists, node_times):
    """The Lie-group cubic Hermite curve through given node poses and body twists.

    This is the element of ``scheme="hermite"``'s discrete space that matches a
    known curve at the nodes: its error against that curve is the
    interpolation error of the space, a lower bound in practice for the
    Galerkin solution's error.
    """
    import jax.numpy as jnp

    from se3jax._methods.hermite import HermiteScheme

    state = (jnp.asarray(poses), jnp.asarray(twists))
    return HermiteScheme.trajectory(state, jnp.asarray(node_times), {}, None)
