"""Piecewise geodesics between consecutive keyframes (paper Figure 1a).

Two metrics have closed-form geodesics:

* Park–Brockett ``diag(αI, βI)`` (the paper's metric (8), the default): a
  product metric, so a geodesic is a product curve — the rotation
  ``Rᵢ exp(s log(RᵢᵀRᵢ₊₁))`` at a constant rate and the position on the straight
  line ``pᵢ → pᵢ₊₁`` at constant speed, whatever α, β > 0
  (``α|ω|² + β|R ᵀṗ|² = α|ω|² + β|ṗ|²``).
* the Klein form (bi-invariant): the screw motion ``Aᵢ exp(s log(Aᵢ⁻¹Aᵢ₊₁))``.

A product curve is not a cubic in exponential coordinates, so the
Park–Brockett path is represented (as a :class:`~se3jax.Trajectory`) by S
sub-pieces per keyframe interval, each the local-chart cubic Hermite element
that matches the exact curve's pose and body twist at both ends (as in
``scheme="hermite"``): exact at the sub-piece ends, C¹ within a segment,
fourth-order accurate in between. The rotation is exact to rounding (its
Hermite cubic is linear); only the translation carries the interpolation
error, ≈ 2e-4 |Δp| θ⁴/S⁵ for a segment that rotates by θ and translates by
|Δp|: at the default S = 16 about 1e-9 |Δp| for θ = π/2
(``tests/test_geodesic.py`` checks it).
"""

from __future__ import annotations

import functools
import warnings

import jax.numpy as jnp

from se3jax._methods.expmap import hermite_coeffs
from se3jax._model.keyframes import Keyframes
from se3jax._model.metrics import Klein, LeftInvariant, Metric, ParkBrockett
from se3jax._model.ragged import num_valid
from se3jax._model.trajectory import Trajectory
from se3jax._model.validate import guard, with_status
from se3jax._util.compile import entry_jit
from se3jax.lie.se3 import compose, dexp_inv, inverse, log
from se3jax.lie.so3 import so3_exp, so3_log

__all__ = ["geodesic_path"]

#: Default number of Hermite sub-pieces per keyframe interval (Park–Brockett).
PIECES_PER_SEGMENT = 16


def _mv(M, x):
    return jnp.einsum("...ij,...j->...i", M, x)


def geodesic_path(
    kf: Keyframes,
    metric: Metric | None = None,
    *,
    samples_per_segment: int = PIECES_PER_SEGMENT,
    checks: str = "raise",
    pieces_per_segment: int | None = None,
) -> Trajectory:
    """Join consecutive keyframes by geodesics of ``metric`` (paper Figure 1a).

    ``metric=None`` (default) or any :class:`ParkBrockett`: the geodesics of the
    paper's metric (8), ``diag(αI, βI)`` — on segment i the rotation
    ``Rᵢ exp(s log(RᵢᵀRᵢ₊₁))`` and the position ``pᵢ + s (pᵢ₊₁ − pᵢ)``,
    ``s = (t − tᵢ)/hᵢ`` (the same curve for every α, β > 0). It is stored as
    ``samples_per_segment`` cubic Hermite sub-pieces per segment, exact at
    their ends and fourth-order accurate between them (rotation exact to
    rounding, position error ≈ 2e-4 |Δp| θ⁴/S⁵ for a segment turning by θ:
    ≤ 1.2e-9 |Δp| at S = 16 and θ ≤ π/2).

    :class:`Klein` (``sj.Klein()``): the bi-invariant form's geodesics, the screw
    motions ``Aᵢ exp(s log(Aᵢ⁻¹Aᵢ₊₁))`` — constant body twist, one exact piece
    per segment (these coincide with the Park–Brockett geodesics only for pure
    rotations and pure translations). :class:`LeftInvariant` metrics are
    refused: their geodesics have no closed form (use
    :func:`se3jax.min_accel`'s machinery or integrate the geodesic equation).

    Either path is C⁰ at the keyframes (the twist jumps there), has zero
    covariant acceleration under its metric on each segment, and ignores the
    end twists. Between keyframes exactly π apart the rotation is ambiguous;
    the log picks the axis documented in :func:`se3jax.lie.log`.

    Args:
        kf: keyframes (one set).
        metric: ``None`` or a ``ParkBrockett`` (Park–Brockett geodesics), or
            ``Klein()`` (screw motions).
        samples_per_segment: S, Hermite sub-pieces per keyframe interval for
            the Park–Brockett path (static int ≥ 1; unused for Klein), the
            name ``min_accel`` uses for its steps per interval.
        checks: ``"raise"`` (default) or ``"status"``: how bad input values
            are reported, as in :func:`se3jax.min_accel`.
        pieces_per_segment: the former name of ``samples_per_segment``
            (deprecated: it warns, and will be removed).

    Returns:
        a :class:`Trajectory` (``method`` ``"geodesic"`` for Park–Brockett with
        ``(n−1)·S`` pieces, ``"geodesic-screw"`` for Klein with n−1 pieces);
        ``info``: ``input_ok``, ``input_fault``, ``input_fault_index``.

    Raises:
        ValueError: ``kf`` not one keyframe set; ``metric`` not None,
            ParkBrockett or Klein; ``samples_per_segment`` not an int ≥ 1; bad
            input values (``checks="raise"``).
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
    if isinstance(metric, LeftInvariant):
        raise ValueError(
            "geodesic_path: metric must be None, a ParkBrockett or Klein(); the "
            "geodesics of a general LeftInvariant metric have no closed form"
        )
    if not (metric is None or isinstance(metric, ParkBrockett | Klein)):
        raise ValueError(
            "geodesic_path: metric must be None, a ParkBrockett or Klein(), got "
            f"{type(metric).__name__}"
        )
    if pieces_per_segment is not None:
        warnings.warn(
            "geodesic_path: pieces_per_segment is deprecated, pass "
            "samples_per_segment (the same subdivision, min_accel's name)",
            DeprecationWarning,
            stacklevel=2,
        )
        samples_per_segment = pieces_per_segment
    S = samples_per_segment
    if isinstance(S, bool) or not isinstance(S, int) or S < 1:
        raise ValueError(
            f"geodesic_path: samples_per_segment must be an int >= 1, got {S!r}"
        )
    kf, _, status = guard("geodesic_path", kf, checks=checks)
    return _entry(kf, isinstance(metric, Klein), S, status)


@functools.partial(entry_jit, static_argnums=(1, 2))
def _entry(kf: Keyframes, klein: bool, S: int, status: dict) -> Trajectory:
    # The path and the merge of the input status: one program for an eager call.
    traj = _screws(kf) if klein else _park_brockett(kf, S)
    return with_status(traj, status)


@entry_jit
def _screws(kf: Keyframes) -> Trajectory:
    delta = log(inverse(kf.poses[:-1]) @ kf.poses[1:])
    h = jnp.diff(kf.times)[:, None]
    zero = jnp.zeros_like(delta)
    coeffs = jnp.stack([zero, delta / h, zero, zero], axis=-2)
    pieces = None if kf.valid is None else num_valid(kf) - 1
    return Trajectory(kf.times, kf.poses[:-1], coeffs, {}, "geodesic-screw", pieces)


@functools.partial(entry_jit, static_argnums=1)
def _park_brockett(kf: Keyframes, S: int) -> Trajectory:
    P, t = kf.poses, kf.times
    R, p = P[..., :3, :3], P[..., :3, 3]
    h = jnp.diff(t)  # (n-1,)
    w = so3_log(jnp.swapaxes(R[:-1], -1, -2) @ R[1:])  # (n-1, 3) rotation per segment
    d = p[1:] - p[:-1]  # (n-1, 3) displacement per segment
    f = jnp.arange(S, dtype=t.dtype) / S  # (S,) sub-piece starts, as fractions
    # Nodes j = 0..S-1 of every segment on the exact curve; node S is the next keyframe.
    Rn = R[:-1, None] @ so3_exp(f[:, None] * w[:, None])  # (n-1, S, 3, 3)
    pn = p[:-1, None] + f[:, None] * d[:, None]
    g = jnp.concatenate([compose(Rn, pn).reshape(-1, 4, 4), P[-1:]])  # (K+1, 4, 4)
    # Body twists (ω, Rᵀṗ) at the nodes: constant ω = w/h, ṗ = d/h per segment.
    wr, dr = jnp.repeat(w / h[:, None], S, 0), jnp.repeat(d / h[:, None], S, 0)
    Rall = g[:, :3, :3]
    V0 = jnp.concatenate([wr, _mv(jnp.swapaxes(Rall[:-1], -1, -2), dr)], -1)
    V1 = jnp.concatenate([wr, _mv(jnp.swapaxes(Rall[1:], -1, -2), dr)], -1)
    delta = log(inverse(g[:-1]) @ g[1:])
    hs = jnp.repeat(h / S, S)
    coeffs = hermite_coeffs(
        jnp.zeros_like(delta), delta, V0, _mv(dexp_inv(delta), V1), hs
    )
    knots = jnp.concatenate([(t[:-1, None] + f * h[:, None]).reshape(-1), t[-1:]])
    pieces = None if kf.valid is None else (num_valid(kf) - 1) * S
    return Trajectory(knots, g[:-1], coeffs, {}, "geodesic", pieces)
