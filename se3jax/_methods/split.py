"""Minimum-acceleration and minimum-jerk motions under a product metric, solved split.

Under ``W = blockdiag(J, βI)`` (``ParkBrockett``: J = αI) the covariant
acceleration is ``(ω̇ + J⁻¹(ω × Jω), Rᵀp̈)`` and the energy

    ∫ ⟨A, A⟩_W dt = ∫ |ω̇ + J⁻¹(ω × Jω)|²_J dt + β ∫ |p̈|² dt

is a sum of a functional of the rotation alone and one of the world
position alone, with separate boundary data (keyframe rotations and end
angular velocities; keyframe positions and end world velocities ``R v``).
So the optimum is

- the position: the cubic spline of the keyframe positions, clamped to the
  end velocities ``R₀v₀``, ``R_n v_n`` (natural, ``p̈ = 0``, at a free end):
  one tridiagonal solve, no discretisation error;
- the rotation: a Riemannian cubic on SO(3) under J (independent of β, and
  for J = αI of α), discretised by :mod:`se3jax._methods.so3hermite` and solved by
  the same solvers, stopping test and implicit derivative as the SE(3)
  problem.

Likewise for the jerk (``J = (∇_ω A_ω, Rᵀp⃛)``): the position is the
Euclidean minimum-jerk spline of the keyframe positions (C⁴ quintic pieces,
:func:`position_jerk_spline`) and the rotation a cubic-in-jerk Riemannian
spline on SO(3) (:mod:`se3jax._methods.so3septic`).
"""

from __future__ import annotations

import functools
from math import comb

import jax
import jax.numpy as jnp
import numpy as np

from se3jax._linalg.operator import BandedOperator
from se3jax._methods.expmap import hermite_acc, hermite_coeffs, spline_slopes
from se3jax._methods.hermite import gauss_legendre
from se3jax._methods.quintic import quintic_coeffs
from se3jax._methods.so3hermite import RotationMetric, SO3HermiteScheme
from se3jax._methods.so3quintic import SO3QuinticScheme
from se3jax._methods.so3septic import SO3SepticScheme
from se3jax._model.ragged import num_valid
from se3jax._model.trajectory import Trajectory
from se3jax._model.validate import with_status
from se3jax._solver.descent import (
    Newton,
    Problem,
    iterative_solve,
    newton_linearize,
)
from se3jax._solver.implicit import element_terms, implicit_solution, structured
from se3jax._util.chunks import in_chunks
from se3jax._util.compile import one_trace, tier_options

__all__ = [
    "jitted_split",
    "position_jerk_spline",
    "position_spline",
    "rotation_problem",
    "rotation_run",
]

# The rotation's elements for each scheme that splits (min_accel's hermite and
# quintic, min_jerk's septic).
ROTATION_SCHEMES = {
    "hermite": SO3HermiteScheme,
    "quintic": SO3QuinticScheme,
    "septic": SO3SepticScheme,
}


def position_spline(kf):
    """The clamped cubic spline of the keyframe positions, and ``∫|p̈|² dt``.

    Slopes ``s_k`` from the C² conditions
    ``h_k s_{k-1} + 2(h_{k-1} + h_k) s_k + h_{k-1} s_{k+1} = 3(h_k d_{k-1} + h_{k-1} d_k)``
    (``d_k`` the chord slopes); at an end with a prescribed twist
    ``s = R v``, at a free end the natural condition ``p̈ = 0``. A ragged
    member's end condition sits at its last valid keyframe; padded slopes
    are zero.

    Args:
        kf: one keyframe set (poses ``(n, 4, 4)``).

    Returns:
        ``(c, E)``: ``(n-1, 4, 3)`` coefficients of each interval's cubic in
        ``s = t − t_k``, and the (unweighted) energy ``∫ |p̈|² dt``.
    """
    p = kf.poses[:, :3, 3]
    h = jnp.diff(kf.times)
    nv = kf.n if kf.valid is None else num_valid(kf)
    v0 = None if kf.twist_start is None else kf.poses[0, :3, :3] @ kf.twist_start[3:]
    v1 = None if kf.twist_end is None else kf.poses[nv - 1, :3, :3] @ kf.twist_end[3:]
    s = spline_slopes(h, jnp.diff(p, axis=0) / h[:, None], v0, v1, nv)
    c = hermite_coeffs(p[:-1], p[1:], s[:-1], s[1:], h)
    a0, a1 = hermite_acc(p[:-1], p[1:], s[:-1], s[1:], h)
    dens = jnp.sum(a0 * a0 + a0 * a1 + a1 * a1, -1) * h / 3
    e = jnp.sum(jnp.where(jnp.arange(kf.n - 1) < nv - 1, dens, 0))
    return c, e


def position_jerk_spline(kf):
    """The Euclidean minimum-jerk spline of the keyframe positions, and ``∫|p⃛|² dt``.

    The minimiser of ``∫|p⃛|²`` through the keyframe positions is piecewise
    quintic and C⁴; it is the minimiser over C² piecewise quintics with a
    slope and an acceleration per keyframe, whose energy (``p⃛`` of degree 2
    per interval, three-point Gauss–Legendre: exact) is a linear least
    squares problem in them, solved densely. At an end with a prescribed
    twist ``ṗ = R v``, with a prescribed twist rate too ``p̈ = R(v̇ + ω × v)``;
    a free end has the natural condition (``p⁗ = 0``, ``p⃛ = 0``). A ragged
    member's end data sit at its last valid keyframe; padded data are zero.

    Args:
        kf: one keyframe set (poses ``(n, 4, 4)``); a twist rate only where
            the twist at that end is given.

    Returns:
        ``(c, E)``: ``(n-1, 6, 3)`` coefficients of each interval's quintic in
        ``s = t − t_k``, and the (unweighted) energy ``∫ |p⃛|² dt``.
    """
    p = kf.poses[:, :3, 3]
    n, dt = kf.n, kf.dtype
    h = jnp.diff(kf.times)
    nv = kf.n if kf.valid is None else num_valid(kf)
    on = jnp.arange(n - 1) < nv - 1
    free = jnp.broadcast_to((jnp.arange(n) < nv)[:, None, None], (n, 2, 3))
    u0 = jnp.zeros((n, 2, 3), dt)
    ends = (
        (0, kf.twist_start, kf.twist_rate_start),
        (nv - 1, kf.twist_end, kf.twist_rate_end),
    )
    for k, tw, rate in ends:
        if tw is None:
            continue
        R = kf.poses[k, :3, :3]
        u0 = u0.at[k, 0].set(R @ tw[3:])
        free = free.at[k, 0].set(False)
        if rate is not None:
            u0 = u0.at[k, 1].set(R @ (rate[3:] + jnp.cross(tw[:3], tw[3:])))
            free = free.at[k, 1].set(False)
    x, w = gauss_legendre(3)
    s = h[:, None] * jnp.asarray(x, dt)  # (n-1, q)
    sw = jnp.sqrt(h[:, None] * jnp.asarray(w, dt)) * on[:, None]

    def coeffs(u):
        return quintic_coeffs(
            p[:-1], u[:-1, 0], u[:-1, 1], p[1:], u[1:, 0], u[1:, 1], h
        )

    def residual(u):  # √(w h) p⃛ at the points: affine in u
        c = coeffs(u)
        jerk = 6 * c[:, None, 3] + s[..., None] * (
            24 * c[:, None, 4] + 60 * s[..., None] * c[:, None, 5]
        )
        return (sw[..., None] * jerk).reshape(-1)

    r0 = residual(u0)
    L = jax.jacfwd(lambda z: residual(u0 + z.reshape(n, 2, 3)))(
        jnp.zeros(6 * n, dt)
    )  # (3q(n-1), 6n), constant
    f = free.reshape(-1)
    # The fixed entries' rows and columns replaced by the identity's (z = 0 there).
    H = jnp.where(f[:, None] & f[None, :], L.T @ L, 0) + jnp.diag(jnp.where(f, 0, 1))
    z = jnp.linalg.solve(H, jnp.where(f, -(L.T @ r0), 0))
    u = u0 + z.reshape(n, 2, 3)
    r = residual(u)
    return coeffs(u), jnp.sum(r * r)


def _subdivide(c, h, m: int):
    """Coefficients of each interval's polynomial re-centred on its m sub-steps: ``(E·m, D, 3)``.

    ``c``: ``(n-1, D, 3)``; Taylor shifts to the sub-step starts.
    """
    s = h[:, None] * (jnp.arange(m, dtype=h.dtype) / m)  # (n-1, m) sub-step starts
    s = s[..., None]
    D = c.shape[1]
    out = []
    for j in range(D):  # c'_j = Σ_{k ≥ j} C(k, j) c_k s^{k−j}, by Horner
        acc = jnp.zeros_like(c[:, None, 0] * s)
        for k in range(D - 1, j - 1, -1):
            acc = acc * s + comb(k, j) * c[:, None, k]
        out.append(acc)
    return jnp.stack(out, -2).reshape(-1, D, 3)


def _rounding_energy(kf, metric: RotationMetric, t_nodes, order: int = 2):
    # The rotation's analogue of _minaccel._rounding_energy: the energy of a
    # rounding-level acceleration 10 eps (1/h + |ω|)/h (a jerk: once more
    # over h), a floor for the test.
    eps = jnp.finfo(kf.dtype).eps
    h = jnp.min(jnp.diff(t_nodes))
    tw = [jnp.abs(x[:3]) for x in (kf.twist_start, kf.twist_end) if x is not None]
    w = jnp.max(jnp.stack(tw)) if tw else 0.0
    a = 10 * eps * (1 / h + w) / h ** (order - 1)
    # The same a on every axis: a² Σᵢ |λᵢ(J)|, which is tr J for an SPD J.
    # Without an eigendecomposition: max(|tr J|, |J|_F) is tr J then, and
    # within √3 of Σᵢ |λᵢ| for the indefinite J that Newton accepts.
    J = metric.J.astype(kf.dtype)
    scale = jnp.maximum(jnp.abs(jnp.trace(J)), jnp.sqrt(jnp.sum(J * J)))
    return (kf.times[-1] - kf.times[0]) * scale * a * a


def rotation_problem(
    kf, rmetric: RotationMetric, m: int, U=None, scheme_name: str = "hermite"
) -> Problem:
    """The rotation's discretised problem on ``m`` steps per keyframe interval."""
    from se3jax._methods.minaccel import node_times

    scheme = ROTATION_SCHEMES[scheme_name]()
    t_nodes = node_times(kf.times, m)
    nn = scheme.num_nodes(t_nodes)
    mask = scheme.free_mask(kf, nn, np.arange(kf.n) * m)
    return Problem(scheme, rmetric, scheme.element_lengths(t_nodes, kf), mask, U)


def rotation_run(
    kf,
    rmetric: RotationMetric,
    controls,
    *,
    m,
    solver,
    history_len,
    certify,
    keep_linearisation=False,
    scheme_name="hermite",
):
    """Solve the rotation's problem from its warm start (never differentiated).

    Returns:
        ``((R, ω), info, hessian)`` as ``minaccel.solve_and_certify``: node
        rotations ``(N, 3, 3)`` and body angular velocities ``(N, 3)``. With
        ``keep_linearisation`` (static; Newton only, no certificate) the third
        is Newton's :class:`~se3jax._solver.descent.Linearisation` at the
        solution, element terms included.
    """
    from se3jax._methods.minaccel import MINIMISERS, node_times, solve_and_certify

    scheme = ROTATION_SCHEMES[scheme_name]()
    key_idx = np.arange(kf.n) * m
    tol = controls[0]
    dtype = kf.dtype
    t_nodes = node_times(kf.times, m)
    nn = scheme.num_nodes(t_nodes)
    state0 = scheme.initial_state(kf, m, key_idx)
    U = jnp.linalg.cholesky(rmetric.J.astype(dtype)) if solver in MINIMISERS else None
    p = rotation_problem(kf, rmetric, m, U, scheme_name)
    fi = jnp.finfo(dtype)
    floor = _rounding_energy(kf, rmetric, t_nodes, scheme.order)

    def threshold(E0):
        return (tol * tol + 32 * fi.eps) * (E0 + fi.tiny) + floor

    def exact(state):
        pe = rotation_problem(kf, rmetric, m, None, scheme_name)
        if not structured(scheme, rmetric):
            operator = newton_linearize(pe, state, nn).operator
            return operator, operator
        terms = element_terms(pe, state)
        return terms, BandedOperator.from_elements(terms.H, scheme.width, p.mask)

    if keep_linearisation:
        if solver != "newton" or certify:
            raise ValueError("keep_linearisation: Newton without a certificate only")
        return iterative_solve(
            Newton(keep_elements=True),
            p,
            state0,
            nn,
            controls[1],
            threshold,
            history_len,
        )
    return solve_and_certify(
        solver, p, state0, nn, controls, threshold, history_len, certify, exact
    )


def _solve_split_impl(
    kf,
    metric,
    controls,
    *,
    m,
    solver,
    history_len,
    certify,
    batch_chunk=None,
    status=None,
    minimum=True,
    scheme_name="hermite",
):
    # ``status``: merged into the result inside this program (as _solve_impl).
    from se3jax._methods.minaccel import node_times, solution_energy

    scheme = ROTATION_SCHEMES[scheme_name]()
    key_idx = np.arange(kf.n) * m
    nn = scheme.num_nodes(node_times(kf.times, m))
    J, beta, isotropic = metric.product_parts()
    rmetric = RotationMetric(J, isotropic=isotropic)

    def problem(kf, rmetric):
        return rotation_problem(kf, rmetric, m, None, scheme_name)

    def run(kf, rmetric, controls):
        return rotation_run(
            kf,
            rmetric,
            controls,
            m=m,
            solver=solver,
            history_len=history_len,
            certify=certify,
            scheme_name=scheme_name,
        )

    if batch_chunk is not None:
        run = in_chunks(run, batch_chunk)
    anchor = lambda state, kf: scheme.anchor(state, kf, key_idx)  # noqa: E731
    tangent = lambda s, kf, dkf: scheme.fixed_tangent(s, kf, dkf, key_idx)  # noqa: E731
    solve = implicit_solution(run, problem, anchor, scheme, nn, tangent)
    state, info = solve(kf, rmetric, controls)
    info = dict(info)
    rot_energy = solution_energy(problem, kf, rmetric, state, info["energy"])

    jerk = scheme.order == 3
    cpos, epos = position_jerk_spline(kf) if jerk else position_spline(kf)
    epos = beta.astype(kf.dtype) * epos
    # The translation is exact: its share of the energy is the same at every
    # iterate, so the histories stay comparable with the total.
    info["energy"] = rot_energy + epos
    for key in ("warm_start_energy", "energy_history"):
        if key in info:
            info[key] = info[key] + jax.lax.stop_gradient(epos)

    t_nodes = node_times(kf.times, m)
    h = jnp.diff(t_nodes)
    R = state[0]
    rc = scheme.coefficients(state, h)  # (E, D, 3)
    E = h.shape[0]
    bases = jnp.zeros((E, 4, 4), kf.dtype).at[:, :3, :3].set(R[:-1]).at[:, 3, 3].set(1)
    coeffs = jnp.concatenate([rc, jnp.zeros_like(rc)], -1)
    positions = _subdivide(cpos, jnp.diff(kf.times), m)
    pieces = None if kf.valid is None else (num_valid(kf) - 1) * m
    method = "min_jerk-split" if jerk else "min_accel-split"
    traj = Trajectory(t_nodes, bases, coeffs, info, method, pieces, positions)
    return traj if status is None else with_status(traj, status, minimum=minimum)


@functools.cache
def jitted_split(tier: str | None = None):
    """The decoupled solve, jitted per compile tier (as ``minaccel.jitted_solve``)."""
    return jax.jit(
        one_trace(_solve_split_impl),
        static_argnames=(
            "m",
            "solver",
            "history_len",
            "certify",
            "batch_chunk",
            "minimum",
            "scheme_name",
        ),
        compiler_options=tier_options(tier),
    )
