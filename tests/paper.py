"""The paper's planar example (§5) under Park–Brockett: its exact optimum and cached solves.

The rotation angle and the world position of the exact optimum are clamped
cubic splines of the keyframes (rotation and translation decouple).
"""

import functools

import jax.numpy as jnp
import numpy as np
from helpers import paper_keyframes
from scipy.interpolate import CubicSpline

import se3jax as sj

L = sj.lie
TS = np.linspace(0.0, 1.0, 1001)


def _paper_exact_curves():
    kf = paper_keyframes()
    P = np.asarray(kf.poses)
    theta = CubicSpline([0, 0.5, 1], [0, -1, np.pi / 3], bc_type=((1, -1.0), (1, 2.0)))
    s0 = P[0, :3, :3] @ np.asarray(kf.twist_start)[3:]
    s1 = P[2, :3, :3] @ np.asarray(kf.twist_end)[3:]
    pos = CubicSpline([0, 0.5, 1], P[:, :3, 3], bc_type=((1, s0), (1, s1)))
    return theta, pos


@functools.cache
def paper_exact():
    """The exact Park–Brockett optimum of the paper's example, at ``TS``."""
    theta, pos = _paper_exact_curves()
    return theta(TS), pos(TS)


def paper_exact_nodes(m):
    """Exact poses and body twists at the nodes of m steps per segment."""
    theta, pos = _paper_exact_curves()
    t = np.linspace(0.0, 1.0, 2 * m + 1)
    c, s, z, o = np.cos(theta(t)), np.sin(theta(t)), 0 * t, 1 + 0 * t
    R = np.stack(
        [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2
    )
    g = np.zeros((t.size, 4, 4))
    g[:, :3, :3], g[:, :3, 3], g[:, 3, 3] = R, pos(t), 1.0
    w = np.stack([z, z, theta(t, 1)], -1)
    v = np.einsum("nji,nj->ni", R, pos(t, 1))
    return g, np.concatenate([w, v], -1), t


def planar_error(traj):
    T = np.asarray(traj.pose(jnp.asarray(TS, traj.knots.dtype)), np.float64)
    th = np.unwrap(np.arctan2(T[:, 1, 0], T[:, 0, 0]))
    theta, pos = paper_exact()
    return max(np.abs(th - theta).max(), np.abs(T[:, :3, 3] - pos).max())


@functools.cache
def paper_solve(
    scheme, m, dtype=np.float64, metric="pb", solver=None, certify=False, decouple=False
):
    """The paper's example solved; by default as a coupled SE(3) problem.

    (Under Park–Brockett the split solve, ``decouple=True``, is exact on this
    example; the coupled one shows the SE(3) elements' discretisation.)
    """
    met = {"pb": sj.ParkBrockett(), "klein": sj.Klein()}[metric]
    return sj.min_accel(
        paper_keyframes(dtype),
        met,
        scheme=scheme,
        samples_per_segment=m,
        solver=solver,
        certify=certify,
        decouple=decouple if metric == "pb" and scheme == "hermite" else False,
    )
