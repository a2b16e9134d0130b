"""Keyframes: the poses, times and optional end twists to interpolate."""

from __future__ import annotations

from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float

from se3jax._util.checks import is_concrete
from se3jax.lie.interop import as_matrix

if TYPE_CHECKING:
    import jaxlie

__all__ = ["Keyframes"]


def nearest_rotation(
    R: Float[Array, "*b 3 3"], iters: int = 12
) -> Float[Array, "*b 3 3"]:
    """The rotation nearest to ``R`` in Frobenius norm (the polar factor), det R > 0.

    Scaled Newton iteration ``X ← ½(γX + (γX)⁻ᵀ)``, ``γ = (|X⁻¹|_F / |X|_F)^½``
    (Higham): quadratic convergence, a fixed number of steps, and finite
    derivatives where the SVD's are not (its derivative divides by differences
    of singular values, all equal at an orthonormal R).
    """

    def step(X, _):
        Xi = jnp.linalg.inv(X)
        g = jnp.sqrt(jnp.sqrt(jnp.sum(Xi * Xi, (-2, -1)) / jnp.sum(X * X, (-2, -1))))[
            ..., None, None
        ]
        return 0.5 * (g * X + jnp.swapaxes(Xi, -1, -2) / g), None

    return jax.lax.scan(step, R, None, length=iters)[0]


def _project(poses: Array) -> Array:
    R = nearest_rotation(poses[..., :3, :3])
    top = jnp.concatenate([R, poses[..., :3, 3:]], -1)
    bottom = jnp.broadcast_to(
        jnp.asarray([0, 0, 0, 1], poses.dtype), top[..., :1, :].shape
    )
    return jnp.concatenate([top, bottom], -2)


def _floating(x, name: str) -> Array:
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        raise ValueError(
            f"Keyframes: {name} must be a floating array (float32 or float64), "
            f"got dtype {x.dtype}"
        )
    return x


class Keyframes(eqx.Module):
    """A keyframe set: n poses at n strictly increasing times, optional end twists and rates.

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
        twist_rate_start: ``(6,)`` body twist rate V̇ at ``times[0]``, or None
            (keyword only). Boundary data of :func:`se3jax.min_jerk` (with
            both end twists and rates zero, a rest-to-rest motion); where it
            is not given the natural condition holds. Functions whose
            motions have no prescribed rates (``min_accel``,
            ``expmap_spline``) refuse keyframes that carry them.
        twist_rate_end: ``(6,)`` body twist rate at ``times[-1]`` (at the last
            valid keyframe of a ragged member), or None.
        project: replace every rotation block by the nearest rotation (its
            polar factor; the block's determinant must be positive, and the
            bottom row must still be ``[0, 0, 0, 1]`` within tolerance: it is
            then set exactly), for poses that are rotations
            only up to rounding or storage precision (grad-safe; also traced).
        checks: ``"raise"`` (default): concrete values are validated now and a
            fault raises ``ValueError`` naming the argument, the index and the
            fault (see :mod:`se3jax._model.validate`: finite entries, orthonormal
            rotation blocks with determinant +1 within √eps of the dtype,
            bottom rows ``[0, 0, 0, 1]``, strictly increasing times).
            ``"status"``: skip that here and let the function the keyframes go
            to report per member (``checks="status"`` there). Traced values
            are never checked here: every public function checks its input.

    Shapes, dtypes and n ≥ 2 are checked here always, at trace time; all
    arrays share one float dtype (the result type of poses and times; integer
    arrays are refused, not cast).
    """

    poses: Float[Array, "*batch n 4 4"]
    times: Float[Array, "*batch n"]
    twist_start: Float[Array, "*batch 6"] | None = None
    twist_end: Float[Array, "*batch 6"] | None = None
    valid: Bool[Array, "*batch n"] | None = None
    twist_rate_start: Float[Array, "*batch 6"] | None = None
    twist_rate_end: Float[Array, "*batch 6"] | None = None

    def __init__(
        self,
        poses: ArrayLike | jaxlie.SE3,
        times: ArrayLike,
        twist_start: ArrayLike | None = None,
        twist_end: ArrayLike | None = None,
        valid: ArrayLike | None = None,
        *,
        twist_rate_start: ArrayLike | None = None,
        twist_rate_end: ArrayLike | None = None,
        project: bool = False,
        checks: str = "raise",
    ):
        if checks not in ("raise", "status"):
            raise ValueError(
                f"Keyframes: checks must be 'raise' or 'status', got {checks!r}"
            )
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
        poses = poses.astype(dtype)
        if project:
            if checks == "raise" and is_concrete(poses):
                _check_projectable(poses)
            poses = _project(poses)
        self.poses = poses
        self.times = times.astype(dtype)
        batch = poses.shape[:-3]
        for name, tw in (
            ("twist_start", twist_start),
            ("twist_end", twist_end),
            ("twist_rate_start", twist_rate_start),
            ("twist_rate_end", twist_rate_end),
        ):
            if tw is not None:
                tw = _floating(tw, name)
                if tw.shape != (*batch, 6):
                    what = "twist rate" if "rate" in name else "twist"
                    raise ValueError(
                        f"Keyframes: {name} must have shape {(*batch, 6)} (a body "
                        f"{what} (ω, v)), got {tw.shape}"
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
        if checks == "raise" and all(is_concrete(x) for x in jax.tree.leaves(self)):
            from se3jax._model.validate import keyframe_messages

            msgs = keyframe_messages(self)
            if msgs:
                raise ValueError("Keyframes: " + "; ".join(msgs))

    @classmethod
    def from_matrices(cls, poses, times, twist_start=None, twist_end=None, **kw):
        """Keyframes from poses that are rotations only up to rounding: ``project=True``."""
        return cls(poses, times, twist_start, twist_end, project=True, **kw)

    @property
    def n(self) -> int:
        """Number of keyframes (static)."""
        return self.poses.shape[-3]

    @property
    def dtype(self):
        """The float dtype of every array."""
        return self.poses.dtype


def _check_projectable(poses: Array) -> None:
    # Projection cannot repair a non-finite block or a reflection (det ≤ 0).
    P = np.asarray(poses)
    with np.errstate(all="ignore"):
        det = np.linalg.det(np.where(np.isfinite(P), P, 0)[..., :3, :3])
    bad = ~np.isfinite(P).all((-2, -1)) | ~(det > 0)
    e4 = np.array([0, 0, 0, 1], P.dtype)
    tol = float(np.sqrt(np.finfo(P.dtype).eps))
    row = ~(np.max(np.abs(P[..., 3, :] - e4), -1) <= tol) & ~bad
    if row.any():
        idx = ", ".join(str(int(i)) for i in np.argwhere(row)[0])
        raise ValueError(
            f"Keyframes(project=True): poses[{idx}]: bottom row is not [0, 0, 0, 1] "
            f"(got {P[tuple(np.argwhere(row)[0])][3].tolist()}); project=True "
            "fixes rotation blocks only"
        )
    if bad.any():
        idx = ", ".join(str(int(i)) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"Keyframes(project=True): poses[{idx}]: the rotation block cannot be "
            f"projected to a rotation (determinant {det[tuple(np.argwhere(bad)[0])]:.3g}, "
            "not finite or ≤ 0: a reflection or a singular block)"
        )
