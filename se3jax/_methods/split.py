"""Minimum-acceleration motions under a product metric, solved split.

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
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from se3jax._linalg.operator import BandedOperator
from se3jax._methods.expmap import hermite_acc, hermite_coeffs, spline_slopes
from se3jax._methods.so3hermite import RotationMetric, SO3HermiteScheme
from se3jax._methods.so3quintic import SO3QuinticScheme
from se3jax._model.ragged import num_valid
from se3jax._model.trajectory import Trajectory
from se3jax._model.validate import with_status
from se3jax._solver.descent import Newton, Problem, iterative_solve
from se3jax._solver.implicit import element_terms, implicit_solution
from se3jax._util.chunks import in_chunks
from se3jax._util.compile import compiler_options

__all__ = ["jitted_split", "position_spline", "rotation_problem", "rotation_run"]

# The rotation's elements for each of min_accel's schemes that split.
ROTATION_SCHEMES = {"hermite": SO3HermiteScheme, "quintic": SO3QuinticScheme}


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


def _subdivide(c, h, m: int):
    """Coefficients of each interval's cubic re-centred on its m sub-steps: ``(E·m, 4, 3)``."""
    s = h[:, None] * (jnp.arange(m, dtype=h.dtype) / m)  # (n-1, m) sub-step starts
    s = s[..., None]
    c0, c1, c2, c3 = (c[:, None, k] for k in range(4))
    out = jnp.stack(
        [
            c0 + s * (c1 + s * (c2 + s * c3)),
            c1 + s * (2 * c2 + 3 * s * c3),
            c2 + 3 * s * c3,
            jnp.broadcast_to(c3, s.shape[:-1] + c3.shape[-1:]),
        ],
        -2,
    )  # (n-1, m, 4, 3)
    return out.reshape(-1, 4, 3)


def _rounding_energy(kf, metric: RotationMetric, t_nodes):
    # The rotation's analogue of _minaccel._rounding_energy: the energy of a
    # rounding-level acceleration 10 eps (1/h + |ω|)/h, a floor for the test.
    eps = jnp.finfo(kf.dtype).eps
    h = jnp.min(jnp.diff(t_nodes))
    tw = [jnp.abs(x[:3]) for x in (kf.twist_start, kf.twist_end) if x is not None]
    w = jnp.max(jnp.stack(tw)) if tw else 0.0
    a = 10 * eps * (1 / h + w) / h * jnp.ones(3, kf.dtype)
    J = metric.J.astype(kf.dtype)
    scale = jnp.abs(jnp.linalg.eigvalsh(0.5 * (J + J.T)))
    return (kf.times[-1] - kf.times[0]) * jnp.sum(scale * a * a)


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
    floor = _rounding_energy(kf, rmetric, t_nodes)

    def threshold(E0):
        return (tol * tol + 32 * fi.eps) * (E0 + fi.tiny) + floor

    def exact(state):
        terms = element_terms(
            rotation_problem(kf, rmetric, m, None, scheme_name), state
        )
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

    cpos, epos = position_spline(kf)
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
    traj = Trajectory(
        t_nodes, bases, coeffs, info, "min_accel-split", pieces, positions
    )
    return traj if status is None else with_status(traj, status, minimum=minimum)


@functools.cache
def jitted_split(top_level: bool = False):
    """The decoupled solve, jitted (see ``minaccel.jitted_solve`` for the two jits)."""
    return jax.jit(
        _solve_split_impl,
        static_argnames=(
            "m",
            "solver",
            "history_len",
            "certify",
            "batch_chunk",
            "minimum",
            "scheme_name",
        ),
        compiler_options=compiler_options() if top_level else None,
    )
