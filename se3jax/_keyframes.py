"""Keyframes: the poses, times and optional end twists to interpolate."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from se3jax._interop import as_matrix

__all__ = ["Keyframes"]


def _floating(x, name: str) -> Array:
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        raise ValueError(
            f"Keyframes: {name} must be a floating array (float32 or float64), "
            f"got dtype {x.dtype}"
        )
    return x


class Keyframes(eqx.Module):
    """A keyframe set: n poses at n strictly increasing times, optional end twists.

    A pytree: a ``Keyframes`` whose arrays carry a leading batch axis goes
    straight into ``jax.vmap(se3jax.expmap_spline)`` (and every other solver).

    Args:
        poses: ``(n, 4, 4)`` homogeneous matrices (or a ``jaxlie.SE3`` with batch
            axes ``(n,)``), n ≥ 2. Pose i maps body coordinates to world.
        times: ``(n,)`` strictly increasing times.
        twist_start: ``(6,)`` body twist ``(ω, v)`` at ``times[0]``, or None for a
            natural end (zero second derivative of the interpolating coordinates).
        twist_end: ``(6,)`` body twist at ``times[-1]``, or None (natural end).
        valid: ``(n,)`` bool mask, True on a leading run of keyframes, or None
            (all valid). Set by :func:`se3jax.stack` for ragged batches: the
            keyframes past the valid ones are padding, the end twist applies at
            the last valid keyframe, and solvers and trajectories ignore the
            rest.

    Shapes are checked here, at trace time; all arrays share one float dtype
    (the result type of poses and times).
    """

    poses: Float[Array, "*batch n 4 4"]
    times: Float[Array, "*batch n"]
    twist_start: Float[Array, "*batch 6"] | None = None
    twist_end: Float[Array, "*batch 6"] | None = None
    valid: Bool[Array, "*batch n"] | None = None

    def __init__(self, poses, times, twist_start=None, twist_end=None, valid=None):
        poses = _floating(as_matrix(poses), "poses")
        times = _floating(times, "times")
        dtype = jnp.result_type(poses.dtype, times.dtype)
        if poses.ndim < 3 or poses.shape[-2:] != (4, 4):
            raise ValueError(
                f"Keyframes: poses must have shape (n, 4, 4), got {poses.shape}"
            )
        n = poses.shape[-3]
        if times.shape[-1:] != (n,) or times.shape[:-1] != poses.shape[:-3]:
            raise ValueError(
                f"Keyframes: times must have shape {(*poses.shape[:-3], n)} to match "
                f"poses {poses.shape}, got {times.shape}"
            )
        if n < 2:
            raise ValueError(f"Keyframes: need at least 2 keyframes, got n = {n}")
        self.poses = poses.astype(dtype)
        self.times = times.astype(dtype)
        batch = poses.shape[:-3]
        for name, tw in (("twist_start", twist_start), ("twist_end", twist_end)):
            if tw is not None:
                tw = _floating(tw, name)
                if tw.shape != (*batch, 6):
                    raise ValueError(
                        f"Keyframes: {name} must have shape {(*batch, 6)} (a body twist "
                        f"(ω, v)), got {tw.shape}"
                    )
                tw = tw.astype(dtype)
            setattr(self, name, tw)
        if valid is not None:
            valid = jnp.asarray(valid)
            if valid.dtype != jnp.bool_ or valid.shape != times.shape:
                raise ValueError(
                    f"Keyframes: valid must be a bool array of shape {times.shape}, "
                    f"got {valid.dtype} {valid.shape}"
                )
        self.valid = valid

    @property
    def n(self) -> int:
        """Number of keyframes (static)."""
        return self.poses.shape[-3]

    @property
    def dtype(self):
        """The float dtype of every array."""
        return self.poses.dtype
