"""Piecewise screw motions between consecutive keyframes (paper Figure 1a)."""

from __future__ import annotations

import jax.numpy as jnp

from se3jax._keyframes import Keyframes
from se3jax._ragged import num_valid
from se3jax._se3 import inverse, log
from se3jax._trajectory import Trajectory
from se3jax._validate import guard, with_status

__all__ = ["geodesic_path"]


def geodesic_path(kf: Keyframes, *, checks: str = "raise") -> Trajectory:
    """Join consecutive keyframes by screw motions ``Aᵢ exp(s log(Aᵢ⁻¹Aᵢ₊₁))``.

    These are the geodesics of the bi-invariant Klein form (and of Park–Brockett
    for pure rotations or pure translations). The path is C⁰ at the keyframes
    (the twist jumps there), has constant body twist on each segment, and
    ignores the end twists. Between keyframes exactly π apart the screw is
    ambiguous; ``log`` picks the axis documented in :func:`se3jax.lie.log`.

    Args:
        kf: keyframes (one set).
        checks: ``"raise"`` (default) or ``"status"``: how bad input values
            are reported, as in :func:`se3jax.min_accel`.

    Returns:
        a :class:`Trajectory`, linear in exp-map coordinates on each segment;
        ``info``: ``input_ok``, ``input_fault``, ``input_fault_index``.
    """
    if not isinstance(kf, Keyframes):
        raise ValueError(
            f"geodesic_path: kf must be a Keyframes, got {type(kf).__name__}"
        )
    if kf.poses.ndim != 3:
        raise ValueError(
            f"geodesic_path: kf must be one keyframe set (poses (n, 4, 4)); got poses "
            f"{kf.poses.shape} — use jax.vmap(se3jax.geodesic_path) for a batch"
        )
    kf, _, status = guard("geodesic_path", kf, checks=checks)
    delta = log(inverse(kf.poses[:-1]) @ kf.poses[1:])
    h = jnp.diff(kf.times)[:, None]
    zero = jnp.zeros_like(delta)
    coeffs = jnp.stack([zero, delta / h, zero, zero], axis=-2)
    pieces = None if kf.valid is None else num_valid(kf) - 1
    traj = Trajectory(kf.times, kf.poses[:-1], coeffs, {}, "geodesic", pieces)
    return with_status(traj, status)
