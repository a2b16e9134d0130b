"""Ragged batches: keyframe sets of different lengths padded into one ``Keyframes``.

``jax.vmap`` needs every member of a batch to have the same shapes. ``stack``
pads each set to the longest one by repeating its last pose at further,
evenly spaced times, and records which keyframes are real in
``Keyframes.valid``. Every solver reads that mask (through :func:`num_valid`):
the end twist (or natural end condition) applies at the last valid keyframe,
the padding contributes nothing to any energy or linear system, and the
returned :class:`~se3jax.Trajectory` carries ``num_pieces`` so that it never
evaluates the padded pieces. A padded member's result equals its own unpadded
solve to rounding.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Int

from se3jax._model.keyframes import Keyframes

__all__ = ["num_valid", "stack", "unstack"]


def num_valid(kf: Keyframes) -> int | Int[Array, ""]:
    """Number of valid keyframes of one set: ``kf.n`` (static) without a mask."""
    if kf.valid is None:
        return kf.n
    return jnp.sum(kf.valid.astype(jnp.int32))


def _twist_field(kfs: Sequence[Keyframes], name: str, dtype, xp=jnp):
    given = [getattr(k, name) is not None for k in kfs]
    if not any(given):
        return None
    if not all(given):
        missing = [i for i, g in enumerate(given) if not g]
        raise ValueError(
            f"stack: {name} is given for some sets but not for sets {missing}; "
            "a batch shares one structure (give every set a twist, or none)"
        )
    return jnp.asarray(
        xp.stack([xp.asarray(getattr(k, name)).astype(dtype) for k in kfs])
    )


def stack(kfs: Sequence[Keyframes], pad_to: int | None = None) -> Keyframes:
    """Pad keyframe sets of different lengths into one batched ``Keyframes``.

    Args:
        kfs: B single keyframe sets (poses ``(n_b, 4, 4)``), any lengths ≥ 2,
            times and twists of their own. Either every set has a
            ``twist_start`` or none has (likewise ``twist_end`` and the twist
            rates): a batch is
            one pytree structure.
        pad_to: common length N (default the longest set); must be at least
            every n_b. A fixed N lets batches of varying content share one
            compilation.

    Returns:
        a ``Keyframes`` with poses ``(B, N, 4, 4)``, times ``(B, N)`` and
        ``valid`` ``(B, N)`` (True on each member's first n_b keyframes). Set b
        is padded with its last pose at times continuing its mean step, so the
        padding is itself valid input.

    Raises:
        ValueError: an empty sequence, a batched member, mixed twist
            structure, or ``pad_to`` shorter than a set.
    """
    kfs = list(kfs)
    if not kfs:
        raise ValueError("stack: kfs is empty; need at least one keyframe set")
    for i, k in enumerate(kfs):
        if not isinstance(k, Keyframes):
            raise ValueError(
                f"stack: kfs[{i}] must be a Keyframes, got {type(k).__name__}"
            )
        if k.poses.ndim != 3:
            raise ValueError(
                f"stack: kfs[{i}] must be one keyframe set (poses (n, 4, 4)), got "
                f"poses {k.poses.shape}"
            )
        if k.valid is not None:
            raise ValueError(f"stack: kfs[{i}] is already padded (has a valid mask)")
    lengths = [k.n for k in kfs]
    N = max(lengths) if pad_to is None else pad_to
    if N < max(lengths):
        raise ValueError(
            f"stack: pad_to = {pad_to} is shorter than set {lengths.index(max(lengths))} "
            f"(n = {max(lengths)})"
        )
    dtype = jnp.result_type(*[k.dtype for k in kfs])
    # Concrete sets are padded in numpy: per-set array operations dispatched one
    # by one cost milliseconds each, thousands of them for a large batch.
    concrete = not any(
        isinstance(x, jax.core.Tracer) for k in kfs for x in jax.tree.leaves(k)
    )
    xp = np if concrete else jnp
    poses, times = [], []
    for k in kfs:
        extra = N - k.n
        P = xp.asarray(k.poses).astype(dtype)
        t = xp.asarray(k.times).astype(dtype)
        step = (t[-1] - t[0]) / (k.n - 1)
        poses.append(xp.concatenate([P, xp.broadcast_to(P[-1], (extra, 4, 4))]))
        times.append(
            xp.concatenate([t, t[-1] + step * xp.arange(1, extra + 1, dtype=dtype)])
        )
    valid = np.arange(N)[None, :] < np.asarray(lengths)[:, None]
    return Keyframes(
        jnp.asarray(xp.stack(poses)),
        jnp.asarray(xp.stack(times)),
        _twist_field(kfs, "twist_start", dtype, xp),
        _twist_field(kfs, "twist_end", dtype, xp),
        valid=jnp.asarray(valid),
        twist_rate_start=_twist_field(kfs, "twist_rate_start", dtype, xp),
        twist_rate_end=_twist_field(kfs, "twist_rate_end", dtype, xp),
    )


def unstack(kf: Keyframes) -> list[Keyframes]:
    """The inverse of :func:`stack`: a batched ``Keyframes`` → its unpadded sets.

    Needs concrete arrays (not under ``jit``): the lengths set the shapes.
    """
    if kf.poses.ndim != 4:
        raise ValueError(
            f"unstack: kf must be a batch (poses (B, N, 4, 4)), got {kf.poses.shape}"
        )
    B, N = kf.times.shape
    out = []
    for b in range(B):
        n = N if kf.valid is None else int(jnp.sum(kf.valid[b]))
        pick = lambda x, b=b: None if x is None else x[b]  # noqa: E731
        out.append(
            Keyframes(
                kf.poses[b, :n],
                kf.times[b, :n],
                pick(kf.twist_start),
                pick(kf.twist_end),
                twist_rate_start=pick(kf.twist_rate_start),
                twist_rate_end=pick(kf.twist_rate_end),
            )
        )
    return out
