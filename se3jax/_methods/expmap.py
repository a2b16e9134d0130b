"""The exponential-map spline (paper §3), in a global or a local chart.

Global chart (the paper's scheme): ``γ(t) = A₁ exp(Ξ(t))`` with ξ(t) the cubic
spline in ℝ⁶ through ``ξᵢ = log(A₁⁻¹Aᵢ)``, end slopes ``ξ̇ = Φ(ξ)⁻¹ V``. It is
bi-invariant (Ad-equivariance of log and of cubic splines), linear to compute,
and breaks once ``A₁⁻¹Aᵢ`` rotates by π or more: the principal log then jumps to
the other side of the cut locus and the curve would turn the wrong way. That is
detected exactly (a continuous lift to unit quaternions must agree with the
principal logs) and reported as an error, never returned as a curve.

Local chart: on segment i, ``γ(t) = Aᵢ exp(ηᵢ(t − tᵢ))`` with ηᵢ the cubic
Hermite polynomial from 0 to ``Δᵢ = log(Aᵢ⁻¹Aᵢ₊₁)`` whose end slopes are the
nodal body twists (``η̇ᵢ(0) = Vᵢ``, ``η̇ᵢ(hᵢ) = Φ(Δᵢ)⁻¹Vᵢ₊₁``): C¹ by
construction. The nodal twists are fixed by C² continuity of the body twist
rate at interior keyframes, a block-tridiagonal system that is quadratic in V
(through ``DΦ(Δ)[η̇]η̇``), solved by Newton's method with a banded Jacobian.
Only consecutive relative rotations need be below π, so it follows bodies that
spin any number of turns; it is bi-invariant for the same reasons.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from se3jax._linalg.bandjac import block_thomas_solve, tridiagonal_jacobian
from se3jax._linalg.dense import tridiagonal_solve
from se3jax._model.keyframes import Keyframes
from se3jax._model.ragged import num_valid
from se3jax._model.trajectory import Trajectory
from se3jax._model.validate import guard, with_status
from se3jax._util.checks import check_value, is_concrete
from se3jax._util.compile import entry_jit
from se3jax.lie.se3 import dexp, dexp_inv, inverse, log
from se3jax.lie.so3 import skew, sq_norm
from se3jax.lie.taylor import coef_k, sinc

__all__ = ["expmap_spline", "hermite_coeffs"]

_NEWTON_ITERS = 8


def _mv(M: Array, x: Array) -> Array:
    return jnp.einsum("...ij,...j->...i", M, x)


def hermite_coeffs(p0, p1, m0, m1, h):
    """Cubic ``c₀ + c₁s + c₂s² + c₃s³`` on [0, h] with values p0, p1, slopes m0, m1.

    Args:
        p0, p1, m0, m1: ``(..., 6)``.
        h: ``(...)`` interval lengths.

    Returns:
        ``(..., 4, 6)`` coefficients.
    """
    h = h[..., None]
    delta = (p1 - p0) / h
    c2 = (3 * delta - 2 * m0 - m1) / h
    c3 = (m0 + m1 - 2 * delta) / (h * h)
    return jnp.stack([p0, m0, c2, c3], axis=-2)


def spline_slopes(h, d, start, end, nv):
    """Slopes of the C² cubic spline with chord slopes ``d``: one tridiagonal solve.

    Rows ``h_k s_{k-1} + 2(h_{k-1} + h_k) s_k + h_{k-1} s_{k+1} = 3(h_k d_{k-1} + h_{k-1} d_k)``;
    at an end a given slope (clamped) or ``p̈ = 0`` (natural, ``None``).

    Args:
        h: ``(n-1,)`` interval lengths.
        d: ``(n-1, k)`` chord slopes.
        start, end: ``(k,)`` end slopes, or None for a natural end.
        nv: number of valid knots (an int, or a traced int for a ragged
            member): the end condition sits at knot nv−1, slopes past it are 0.

    Returns:
        ``(n, k)`` slopes.
    """
    n, dt = h.shape[0] + 1, h.dtype
    i = jnp.arange(n)
    hp = jnp.concatenate([h[:1], h])  # h_{k-1} (row 0: unused)
    hn = jnp.concatenate([h, h[-1:]])  # h_k (last row: unused)
    dp = jnp.concatenate([d[:1], d])
    dn = jnp.concatenate([d, d[-1:]])
    rows = [hn, 2 * (hp + hn), hp, 3 * (hn[:, None] * dp + hp[:, None] * dn)]
    one, zero = jnp.ones((), dt), jnp.zeros((), dt)
    last_chord = d[jnp.maximum(nv - 2, 0)]
    for at, given, natural in (
        (0, start, (zero, 2 * one, one, 3 * d[0])),
        (nv - 1, end, (one, 2 * one, zero, 3 * last_chord)),
    ):
        row = natural if given is None else (zero, one, zero, given)
        sel = i == at
        rows = [
            jnp.where(sel if r.ndim == 1 else sel[:, None], v, r)
            for r, v in zip(rows, row, strict=True)
        ]
    pad = i > nv - 1
    lower, diag, upper, rhs = (
        jnp.where(pad if r.ndim == 1 else pad[:, None], v, r)
        for r, v in zip(rows, (zero, one, zero, zero), strict=True)
    )
    # LAPACK's solver: the minimum-acceleration programs that call this load
    # LAPACK anyway, and it compiles smaller than a scan.
    return jax.lax.linalg.tridiagonal_solve(
        lower.at[0].set(zero), diag, upper.at[-1].set(zero), rhs
    )


def hermite_acc(p0, p1, m0, m1, h):
    """Second derivatives of the Hermite cubic at s = 0 and s = h."""
    h_ = h[..., None]
    d = p1 - p0
    a0 = (6 * d - h_ * (4 * m0 + 2 * m1)) / (h_ * h_)
    a1 = (-6 * d + h_ * (2 * m0 + 4 * m1)) / (h_ * h_)
    return a0, a1


def _quat(w: Array) -> Array:
    """Unit quaternion of a rotation vector (any angle), ``(w, x, y, z)``."""
    t2 = sq_norm(w)
    half = 0.5 * jnp.sqrt(jnp.where(t2 > 0, t2, 1.0))
    qw = jnp.where(t2 > 0, jnp.cos(half), 1.0)
    return jnp.concatenate([qw[..., None], 0.5 * sinc(t2 / 4)[..., None] * w], axis=-1)


def _qmul(a: Array, b: Array) -> Array:
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - jnp.sum(av * bv, -1, keepdims=True)
    return jnp.concatenate([w, aw * bv + bw * av + jnp.cross(av, bv)], axis=-1)


def _spline_slopes(xi, h, m_start, m_end, nv=None):
    """C² cubic spline slopes at the knots (scalar tridiagonal, 6 right-hand sides).

    ``m_start``/``m_end`` None means a natural end (zero second derivative).
    ``nv``: number of valid knots of a ragged member (the end condition sits at
    knot nv−1; the slopes past it are 0), or None for all.
    """
    delta = (xi[1:] - xi[:-1]) / h[:, None]
    one, zero = jnp.ones((1,), xi.dtype), jnp.zeros((1,), xi.dtype)
    # Interior rows: h_i m_{i-1} + 2(h_{i-1}+h_i) m_i + h_{i-1} m_{i+1}
    #                = 3 (h_i δ_{i-1} + h_{i-1} δ_i).
    dl_in, du_in = h[1:], h[:-1]
    d_in = 2 * (h[:-1] + h[1:])
    r_in = 3 * (h[1:, None] * delta[:-1] + h[:-1, None] * delta[1:])
    if m_start is None:  # 2 m_0 + m_1 = 3 δ_0
        d0, du0, r0 = 2 * one, one, 3 * delta[:1]
    else:
        d0, du0, r0 = one, zero, m_start[None]
    if m_end is None:  # m_{n-2} + 2 m_{n-1} = 3 δ_{n-2}
        dn, dln, rn = 2 * one, one, 3 * delta[-1:]
    else:
        dn, dln, rn = one, zero, m_end[None]
    # (For n = 2 the interior parts are empty.)
    dl = jnp.concatenate([zero, dl_in, dln])
    d = jnp.concatenate([d0, d_in, dn])
    du = jnp.concatenate([du0, du_in, zero])
    r = jnp.concatenate([r0, r_in, rn])
    if nv is not None:
        # Row nv−1 is the end condition on segment nv−2; later rows are m = 0.
        i = jnp.arange(xi.shape[0])
        at_end, past = i == nv - 1, i > nv - 1
        k = jnp.clip(nv - 2, 0, h.shape[0] - 1)
        if m_end is None:
            end_dl, end_d, end_r = 1.0, 2.0, 3 * delta[k]
        else:
            end_dl, end_d, end_r = 0.0, 1.0, m_end
        dl = jnp.where(at_end, end_dl, jnp.where(past, 0.0, dl)).astype(xi.dtype)
        d = jnp.where(at_end, end_d, jnp.where(past, 1.0, d)).astype(xi.dtype)
        du = jnp.where(at_end | past, 0.0, du).astype(xi.dtype)
        r = jnp.where(at_end[:, None], end_r, jnp.where(past[:, None], 0.0, r))
    return tridiagonal_solve(dl, d, du, r)


_GLOBAL_CHART_ERROR = (
    "expmap_spline(chart='global'): the keyframes rotate by π or more away from "
    "the first keyframe, where the global exp-map chart cannot represent the "
    "motion (the principal logarithm jumps); use chart='local'"
)


@entry_jit
def _global(kf: Keyframes) -> Trajectory:
    n = kf.n
    # ξᵢ = log(A₁⁻¹Aᵢ) and the chords Δᵢ = log(Aᵢ⁻¹Aᵢ₊₁), in one evaluation.
    rel = jnp.concatenate(
        [inverse(kf.poses[0]) @ kf.poses, inverse(kf.poses[:-1]) @ kf.poses[1:]]
    )
    logs = log(rel)
    xi = logs[:n]  # (n, 6)
    # The principal logs are usable only if they agree with the continuous lift
    # of the keyframe sequence to unit quaternions: q(ξᵢ) ⊗ q(Δᵢ) = +q(ξᵢ₊₁).
    q = _quat(logs[:, :3])
    lift = jnp.sum(_qmul(q[: n - 1], q[n:]) * q[1:n], -1)
    h = jnp.diff(kf.times)
    nv = None if kf.valid is None else num_valid(kf)
    m0 = kf.twist_start  # Φ(ξ₁ = 0) = I
    # (Padding repeats the last valid pose, so xi[-1] is that keyframe's log.)
    m1 = None if kf.twist_end is None else _mv(dexp_inv(xi[-1]), kf.twist_end)
    m = _spline_slopes(xi, h, m0, m1, nv)
    coeffs = hermite_coeffs(xi[:-1], xi[1:], m[:-1], m[1:], h)
    bases = jnp.broadcast_to(kf.poses[0], (h.shape[0], 4, 4))
    pieces = None if nv is None else nv - 1
    info = {"chart_ok": jnp.all(lift > 0)}
    return Trajectory(kf.times, bases, coeffs, info, "expmap-global", pieces)


def _local_residual(V, delta, h, Phi, Phi_inv, dPhi, v_start, v_end, nv=None):
    """C² conditions on the nodal body twists V ``(n, 6)``, scaled by h² (twist units·h).

    ``dPhi``: ``(n−1, 6, 6, 6)``, ``∂Φ_ij/∂Δ_k`` at each segment's Δ, so that
    ``DΦ(Δ)[u]u`` is a quadratic in V (no derivative of Φ in the Newton loop).
    ``nv``: valid nodes of a ragged member (end condition at node nv−1, V = 0
    past it), or None for all.
    """
    m0 = V[:-1]
    m1 = _mv(Phi_inv, V[1:])  # η̇(h) of each segment
    zero = jnp.zeros_like(delta)
    a0, a1 = hermite_acc(zero, delta, m0, m1, h)
    # Body twist rate at the end of segment i: Φ(Δ) η̈(h) + DΦ(Δ)[η̇(h)] η̇(h);
    # at the start of segment i: η̈(0) (DΦ(0)[V]V = −½ ad_V V = 0).
    end_rate = _mv(Phi, a1) + jnp.einsum("eijk,ek,ej->ei", dPhi, m1, m1)
    hm = 0.5 * (h[:-1] + h[1:])[:, None]
    interior = (end_rate[:-1] - a0[1:]) * hm * hm
    first = V[:1] - v_start[None] if v_start is not None else a0[:1] * h[:1, None] ** 2
    if nv is None:
        last = (
            V[-1:] - v_end[None] if v_end is not None else a1[-1:] * h[-1:, None] ** 2
        )
        return jnp.concatenate([first, interior, last])
    # Ragged: the end condition of every possible last node, then select.
    ends = V[1:] - v_end[None] if v_end is not None else a1 * h[:, None] ** 2
    rows = jnp.concatenate([first, interior, ends[-1:]])
    i = jnp.arange(V.shape[0])[:, None]
    rows = jnp.where(i == nv - 1, jnp.concatenate([first, ends]), rows)
    return jnp.where(i > nv - 1, V, rows)


def _inverse_from_blocks(Phi: Array, xi: Array) -> Array:
    """``Φ(ξ)⁻¹`` from ``Φ = [[J, 0], [Q, J]]``: ``[[J⁻¹, 0], [−J⁻¹QJ⁻¹, J⁻¹]]``.

    Equals ``dexp_inv(ξ)``; reusing Φ's coupling block Q spares a second
    evaluation of its coefficient family.
    """
    W = skew(xi[..., :3])
    k = coef_k(sq_norm(xi[..., :3]))[..., None, None]
    Ji = jnp.eye(3, dtype=xi.dtype) + 0.5 * W + k * (W @ W)
    lower = -Ji @ Phi[..., 3:, :3] @ Ji
    zero = jnp.zeros_like(Ji)
    return jnp.concatenate(
        [jnp.concatenate([Ji, zero], -1), jnp.concatenate([lower, Ji], -1)], -2
    )


@functools.partial(entry_jit, static_argnums=1)
def local_chart_spline(kf: Keyframes, newton_iters: int) -> Trajectory:
    poses = kf.poses
    delta = log(inverse(poses[:-1]) @ poses[1:])  # (n-1, 6)
    h = jnp.diff(kf.times)
    # Φ and ∂Φ_ij/∂Δ_k (n−1, 6, 6, 6) from one forward-mode trace.
    Phi, dPhi = jax.vmap(
        lambda d: jax.vmap(lambda u: jax.jvp(dexp, (d,), (u,)), out_axes=(None, -1))(
            jnp.eye(6, dtype=d.dtype)
        )
    )(delta)
    Phi_inv = _inverse_from_blocks(Phi, delta)

    nv = None if kf.valid is None else num_valid(kf)

    def residual(V):
        return _local_residual(
            V, delta, h, Phi, Phi_inv, dPhi, kf.twist_start, kf.twist_end, nv
        )

    def newton(i, carry):
        V, step, _res = carry
        r, lo, di, up = tridiagonal_jacobian(residual, V)
        dV = block_thomas_solve(lo, di, up, r)
        # The last pass only evaluates the residual at the result.
        last = i == newton_iters
        V = jnp.where(last, V, V - dV)
        step = jnp.where(last, step, jnp.max(jnp.abs(dV)))
        return V, step, jnp.max(jnp.abs(r))

    # From V = 0 the first Newton step solves the linear part exactly
    # (the quadratic term's derivative vanishes there).
    V0 = jnp.zeros((kf.n, 6), poses.dtype)
    inf = jnp.asarray(jnp.inf, poses.dtype)
    V, last_step, res = jax.lax.fori_loop(0, newton_iters + 1, newton, (V0, inf, inf))
    scale = 1 + jnp.max(jnp.abs(V))
    tol = 100 * jnp.finfo(poses.dtype).eps ** 0.75
    info = {
        "iterations": jnp.asarray(newton_iters, jnp.int32),
        "residual": res,
        "converged": jnp.isfinite(res) & (last_step <= tol * scale),
    }
    coeffs = hermite_coeffs(
        jnp.zeros_like(delta), delta, V[:-1], _mv(Phi_inv, V[1:]), h
    )
    pieces = None if nv is None else nv - 1
    return Trajectory(kf.times, poses[:-1], coeffs, info, "expmap-local", pieces)


def expmap_spline(
    kf: Keyframes, chart: str = "global", *, checks: str = "raise"
) -> Trajectory:
    """The exp-map cubic spline of Žefran & Kumar §3: C², bi-invariant.

    Args:
        kf: keyframes (one set; ``jax.vmap`` for batches). Missing end twists
            mean natural ends (zero second derivative of the coordinates).
        chart: ``"global"`` — the paper's single chart at the first keyframe
            (closed form; errors if a keyframe is π or more away from the first);
            ``"local"`` — each segment in the chart of its first keyframe, joined
            C² (Newton on a banded system; any number of turns).
        checks: ``"raise"`` (default) or ``"status"``: how bad input values
            are reported, as in :func:`se3jax.min_accel`; with ``"status"`` a
            global chart that cannot represent the keyframes is a fault too
            (``input_ok`` False, the curve is returned but turns the wrong way).

    Returns:
        a :class:`Trajectory` through every keyframe at its time, with the
        prescribed end twists. ``info``: ``chart_ok`` (global), or
        ``iterations``, ``residual``, ``converged`` (local); and
        ``input_ok``, ``input_fault``, ``input_fault_index``.

    Raises:
        ValueError: unknown chart; bad keyframe values (see
            :class:`se3jax.Keyframes`); a global chart that cannot represent
            the keyframes (at run time under jit: ``EquinoxRuntimeError``).
    """
    if not isinstance(kf, Keyframes):
        raise ValueError(
            f"expmap_spline: kf must be a Keyframes, got {type(kf).__name__}"
        )
    if kf.poses.ndim != 3:
        raise ValueError(
            "expmap_spline: kf must be one keyframe set (poses (n, 4, 4)); got poses "
            f"{kf.poses.shape} — use jax.vmap(se3jax.expmap_spline) for a batch"
        )
    if chart not in ("global", "local"):
        raise ValueError(
            f"expmap_spline: chart must be 'global' or 'local', got {chart!r}"
        )
    kf, _, status = guard("expmap_spline", kf, checks=checks)
    if chart == "local":
        return _local_entry(kf, _NEWTON_ITERS, status)
    if checks == "status":
        return _global_entry(kf, status, True)
    traj = _global_entry(kf, status, False)
    ok = traj.info["chart_ok"]
    bad = np.logical_not(np.asarray(ok)) if is_concrete(ok) else ~ok  # host if it can
    return check_value(traj, bad, _GLOBAL_CHART_ERROR)


# The entry programs: the spline and the merge of the input status, one program
# for an eager call.
@functools.partial(entry_jit, static_argnums=1)
def _local_entry(kf: Keyframes, newton_iters: int, status: dict) -> Trajectory:
    return with_status(local_chart_spline(kf, newton_iters), status)


@functools.partial(entry_jit, static_argnums=2)
def _global_entry(kf: Keyframes, status: dict, chart_fault: bool) -> Trajectory:
    # chart_fault: a chart that cannot represent the keyframes is an input fault.
    traj = _global(kf)
    return with_status(traj, status, ~traj.info["chart_ok"] if chart_fault else None)
