"""Minimum-acceleration motions (paper §4): ``min ∫⟨∇_V V, ∇_V V⟩_W dt``.

Posed directly as a discretised energy minimisation on the group: every
keyframe interval is split into ``samples_per_segment`` equal steps, keyframe
poses are held fixed, prescribed end twists imposed, and the free node poses
move by the retraction ``g ← g exp(δ)``. The exp-map spline (local chart) is
the warm start. See ``hermite`` / ``fd`` for the two discretisations and
``se3jax._solver`` for the solvers.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from se3jax._linalg.operator import BandedOperator
from se3jax._methods.dual import klein_run
from se3jax._methods.expmap import local_chart_spline
from se3jax._methods.fd import FDScheme
from se3jax._methods.hermite import HermiteScheme
from se3jax._methods.quintic import QuinticScheme
from se3jax._methods.septic import SepticScheme
from se3jax._model.keyframes import Keyframes
from se3jax._model.metrics import Klein, LeftInvariant, Metric, ParkBrockett
from se3jax._model.trajectory import Trajectory
from se3jax._model.validate import guard, with_status
from se3jax._solver.descent import (
    GaussNewton,
    Newton,
    Problem,
    energy,
    hessian_inertia,
    iterative_solve,
    newton_linearize,
)
from se3jax._solver.implicit import element_terms, implicit_solution, structured
from se3jax._solver.results import RESULTS
from se3jax._util.checks import as_array, is_concrete
from se3jax._util.chunks import in_chunks
from se3jax._util.compile import eager_tier, one_trace, tier_options

__all__ = ["SOLVERS", "min_accel"]

SOLVERS = ("gauss-newton", "newton", "lbfgs", "jaxopt-lm")
MINIMISERS = ("gauss-newton", "lbfgs", "jaxopt-lm")
_SCHEMES = {"hermite": HermiteScheme, "quintic": QuinticScheme, "fd": FDScheme}
# Every discretisation the solve runs, by name: min_accel's and min_jerk's.
_ALL_SCHEMES = {**_SCHEMES, "septic": SepticScheme}
_BANDED = {"gauss-newton": GaussNewton, "newton": Newton}
_DEFAULT_ITERS = {"gauss-newton": 50, "newton": 50, "lbfgs": 2000, "jaxopt-lm": 200}


def default_tol(dtype) -> float:
    """Default relative tolerance: the stopping test is decrement ≤ tol² · energy scale."""
    return 1e-9 if jnp.finfo(dtype).bits >= 64 else 1e-3


def node_times(times, m: int):
    """``(N+1,)`` node times: each keyframe interval split into m equal steps."""
    frac = jnp.arange(m, dtype=times.dtype) / m
    inner = (times[:-1, None] + frac * jnp.diff(times)[:, None]).reshape(-1)
    return jnp.concatenate([inner, times[-1:]])


def residual_factor(W):
    """U with ``W = U Uᵀ`` such that the residual ``Uᵀ A`` is as linear as possible.

    Cholesky in ``(v, ω)`` order: the translational residual row becomes
    ``L_vvᵀ (A_v + W_vv⁻¹ W_vω A_ω)``, for a spatial inertia ``√m (A_v − ĉ A_ω)``,
    the acceleration of the centre of mass, which is nearly linear in the node
    positions. Plain Cholesky in ``(ω, v)`` order mixes A_v into the rotational
    row instead, and Gauss–Newton then converges only linearly on a coupled
    inertia. For Park–Brockett both are ``diag(√α, √β)``.
    """
    perm = jnp.array([3, 4, 5, 0, 1, 2])
    Lr = jnp.linalg.cholesky(W[perm][:, perm])
    return Lr[perm][:, perm]


def _abs_metric(metric: Metric) -> Metric:
    # |W| (same eigenvectors, absolute eigenvalues): an SPD scale for
    # convergence tests, also for the indefinite Klein form.
    if isinstance(metric, ParkBrockett):
        return ParkBrockett(jnp.abs(metric.alpha), jnp.abs(metric.beta))
    lam, Q = jnp.linalg.eigh(metric.matrix())
    return LeftInvariant((Q * jnp.abs(lam)) @ Q.T)


def _chart_energy(warm: Trajectory, W, order: int = 2) -> Float[Array, ""]:
    """``∫ ⟨ξ̈, W ξ̈⟩ dt`` (``order`` 2) or ``∫ ⟨ξ⃛, W ξ⃛⟩ dt`` (3) over an exp-map spline's pieces.

    ξ is each piece's chart, a cubic: exact. At each piece's start ``ξ̈`` is
    the body twist rate (``V̇ = Φ(ξ)ξ̈ + DΦ(ξ)[ξ̇]ξ̇`` at ξ = 0), for Klein the
    covariant acceleration, and between keyframes it is of the same size (ξ⃛
    likewise for the jerk): a positive scale of the energy for the stopping
    test, without an energy evaluation.
    """
    c, h = warm.coeffs, jnp.diff(warm.knots)

    def q(x, y):
        return jnp.einsum("ki,ij,kj->k", x, W, y)

    if order == 3:
        per_piece = h * q(6 * c[:, 3], 6 * c[:, 3])
    else:
        a0 = 2 * c[:, 2]
        a1 = a0 + 6 * c[:, 3] * h[:, None]
        per_piece = h * (q(a0, a0) + q(a0, a1) + q(a1, a1)) / 3
    if warm.num_pieces is not None:
        per_piece = jnp.where(jnp.arange(h.shape[0]) < warm.num_pieces, per_piece, 0)
    return jnp.sum(per_piece)


def _rounding_energy(kf, metric: Metric, t_nodes, order: int = 2):
    """Energy of a rounding-level covariant acceleration (or jerk): a floor for the stopping test.

    A body at rest away from the origin (identical poses, zero twists) has an
    energy that is pure rounding, and so is its decrement: the relative test
    alone would never pass, and the exact answer would come back with
    converged=False.
    Acceleration scales ``10 eps (1/h² + |ω|/h)`` and ``10 eps (|p|/h² + |v|/h)``
    (h the shortest step, |p| the largest keyframe position, |ω|, |v| the end
    twists): unit-consistent, and far below any motion that is not rounding;
    for the jerk (``order`` 3) once more divided by h.
    """
    eps = jnp.finfo(kf.dtype).eps
    h = jnp.min(jnp.diff(t_nodes))
    P = jnp.max(jnp.abs(kf.poses[..., :3, 3]))
    tw = [jnp.abs(x) for x in (kf.twist_start, kf.twist_end) if x is not None]
    w = jnp.max(jnp.stack([x[:3] for x in tw])) if tw else 0.0
    v = jnp.max(jnp.stack([x[3:] for x in tw])) if tw else 0.0
    one = jnp.ones(3, kf.dtype)
    a = 10 * eps * jnp.concatenate([(1 / h + w) / h * one, (P / h + v) / h * one])
    a = a / h ** (order - 2)
    return (kf.times[-1] - kf.times[0]) * _abs_metric(metric).inner(a, a)


def check_metric(metric: Metric, solver: str, decoupled: bool, fn="min_accel") -> None:
    """Refuse a minimising solver for an indefinite metric (unless decoupled)."""
    indefinite = isinstance(metric, Klein) or metric.definite is False
    if solver in MINIMISERS and indefinite and not decoupled:
        hint = (
            ", or for the Klein form the decoupled solve (decouple=None or True, "
            "scheme='hermite')"
            if fn == "min_accel"
            else ""
        )
        raise ValueError(
            f"{fn}: solver={solver!r} minimises the energy, but the {type(metric).__name__} "
            "form is indefinite: its critical curves are saddles, not minima. Use "
            f"solver='newton', which finds stationary points (∇J = 0){hint}."
        )


def history_length(max_iters: int) -> int:
    """Length of ``info["energy_history"]``: a power of two ≥ ``max_iters + 1``, at least 64.

    Static (it is a shape), but shared by every cap up to it, so that changing
    ``max_iters`` within a bucket compiles nothing.
    """
    return max(64, 1 << int(max_iters).bit_length())


def solve_and_certify(
    solver, p, state0, num_nodes, controls, threshold, history_len, certify, exact
):
    """Run ``solver`` on ``p`` from ``state0``; with ``certify``, the Hessian's inertia.

    Args:
        exact: ``exact(state) -> (hessian, operator)``, the exact Hessian at
            ``state`` as what the implicit derivative reuses (element terms or
            the operator) and as the masked banded operator.

    Returns:
        ``(state, info, hessian)``: ``hessian`` is None unless the certificate
        formed it (Newton's own matrix, at ``state``, gives the inertia; the
        implicit derivative forms its terms itself).
    """
    max_iters = controls[1]  # tol enters through threshold
    operator = None
    if solver in _BANDED:
        state, info, last = iterative_solve(
            _BANDED[solver](), p, state0, num_nodes, max_iters, threshold, history_len
        )
        if solver == "newton":
            operator = last.operator
    else:
        from se3jax._solver.external import solve_external

        state, info = solve_external(
            p, state0, num_nodes, max_iters, solver, history_len, threshold
        )
        info["warm_start_energy"] = energy(p, state0)
        info["energy"] = energy(p, state)
    hessian = None
    if certify and operator is None:
        hessian, operator = exact(state)
    if operator is not None:
        n_pos, n_neg, n_zero = hessian_inertia(p, operator)
        info["inertia"] = jnp.stack([n_pos, n_neg, n_zero])
        info["is_minimum"] = (n_neg == 0) & (n_zero == 0)
    return state, info, hessian


def _solve_impl(
    kf,
    metric,
    controls,
    *,
    scheme_name,
    m,
    solver,
    history_len,
    certify,
    batch_chunk=None,
    dual=False,
    status=None,
    minimum=True,
):
    # ``status``: the input checks' status, merged into the result inside this
    # program (an eager call then compiles and dispatches nothing else).
    scheme = _ALL_SCHEMES[scheme_name]()
    # numpy (static): the implicit-derivative rule must not close over tracers.
    key_idx = np.arange(kf.n) * m
    nn = scheme.num_nodes(node_times(kf.times, m))

    def problem(kf, metric, U=None):
        t_nodes = node_times(kf.times, m)
        mask = scheme.free_mask(kf, nn, key_idx)
        return Problem(scheme, metric, scheme.element_lengths(t_nodes, kf), mask, U)

    def run(kf, metric, controls):
        tol = controls[0]
        dtype = kf.dtype
        t_nodes = node_times(kf.times, m)
        warm = local_chart_spline(kf, 8)
        state0 = scheme.initial_state(kf, warm, t_nodes, key_idx)
        W = metric.matrix().astype(dtype)
        U = residual_factor(W) if solver in MINIMISERS else None
        p = problem(kf, metric, U)
        # The stopping test: decrement ≤ (tol² + 32 eps) · S, S the warm
        # start's energy, or where W may be indefinite its chart energy
        # under |W| (positive for Klein too). The decrement predicts the
        # energy still to be gained; within an ulp or so of the energy it is
        # the order of a sum, hence the 32 eps floor (the polishing step at
        # convergence restores full accuracy).
        fi = jnp.finfo(dtype)
        floor = _rounding_energy(kf, metric, t_nodes, scheme.order)
        if metric.definite is True or (
            solver in MINIMISERS and not isinstance(metric, Klein)
        ):
            S = None  # |W| = W: the loop's first evaluation is S
        else:
            S = _chart_energy(
                warm, _abs_metric(metric).matrix().astype(dtype), scheme.order
            )

        def threshold(E0):
            scale = E0 if S is None else S
            return (tol * tol + 32 * fi.eps) * (scale + fi.tiny) + floor

        def exact(state):
            if structured(scheme, metric):  # with the terms the gradient reuses
                terms = element_terms(problem(kf, metric), state)
                return terms, BandedOperator.from_elements(
                    terms.H, scheme.width, p.mask
                )
            operator = newton_linearize(p, state, nn).operator
            return operator, operator

        return solve_and_certify(
            solver, p, state0, nn, controls, threshold, history_len, certify, exact
        )

    if dual:  # the Klein form, from the rotation's cubic (se3jax._methods.dual)

        def run(kf, metric, controls):
            return klein_run(
                kf,
                controls,
                m=m,
                solver=solver,
                history_len=history_len,
                scheme_name=scheme_name,
            )

    if batch_chunk is not None:
        run = in_chunks(run, batch_chunk)
    # Derivatives of the optimum by the implicit function theorem (se3jax/_solver/implicit.py),
    # not through the iterations.
    anchor = lambda state, kf: scheme.anchor(state, kf, key_idx)  # noqa: E731
    tangent = None
    if hasattr(scheme, "fixed_tangent"):
        tangent = lambda s, kf, dkf: scheme.fixed_tangent(s, kf, dkf, key_idx)  # noqa: E731
    solve = implicit_solution(run, problem, anchor, scheme, nn, tangent)
    state, info = solve(kf, metric, controls)
    info = dict(info)
    info["energy"] = solution_energy(problem, kf, metric, state, info["energy"])
    traj = scheme.trajectory(state, node_times(kf.times, m), info, kf)
    if dual:
        traj = Trajectory(
            traj.knots,
            traj.bases,
            traj.coeffs,
            traj.info,
            traj.method.split("-")[0] + "-split",
            traj.num_pieces,
        )
    return traj if status is None else with_status(traj, status, minimum=minimum)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def solution_energy(problem, kf, metric, state, value):
    """The energy at ``state``, ``value`` (the solver's own evaluation of it).

    Its derivative is that of ``energy(problem(kf, metric), state)``, so the
    energy kernel is traced only where the energy is differentiated.
    """
    del problem, kf, metric, state
    return value


@solution_energy.defjvp
def _solution_energy_jvp(problem, primals, tangents):
    kf, metric, state, value = primals
    dkf, dmetric, dstate, _ = tangents
    _, de = jax.jvp(
        lambda k, m, s: energy(problem(k, m), s),
        (kf, metric, state),
        (dkf, dmetric, dstate),
    )
    return value, de


def call_size(kf, m: int) -> int:
    # A call's size for its compile tier: keyframe poses' elements times the
    # steps per interval (16 per solver node, batch included).
    return int(kf.poses.size) * m


@functools.cache
def jitted_solve(tier: str | None = None):
    # One jit per compile tier (se3jax._util.compile.eager_tier): with
    # se3jax's options for an eager call, without inside a user's trace (JAX
    # takes options only at the top level). Built on first use: probing the
    # options starts a backend, importing must not.
    return jax.jit(
        one_trace(_solve_impl),
        static_argnames=(
            "scheme_name",
            "m",
            "solver",
            "history_len",
            "certify",
            "batch_chunk",
            "dual",
            "minimum",
        ),
        compiler_options=tier_options(tier),
    )


def check_problem(fn: str, kf, metric, scheme: str, schemes: tuple) -> Metric:
    """Trace-time checks of the problem's structure; the metric (default Park–Brockett).

    Raises:
        ValueError: kf not one ``Keyframes`` set, an unknown scheme, or a
            metric that is not a se3jax metric.
    """
    if not isinstance(kf, Keyframes):
        raise ValueError(f"{fn}: kf must be a Keyframes, got {type(kf).__name__}")
    if kf.poses.ndim != 3:
        raise ValueError(
            f"{fn}: kf must be one keyframe set (poses (n, 4, 4)); got poses "
            f"{kf.poses.shape} — use jax.vmap(se3jax.{fn}) for a batch"
        )
    if metric is None:
        metric = ParkBrockett()
    if scheme not in schemes:
        raise ValueError(f"{fn}: scheme must be one of {schemes}, got {scheme!r}")
    if not isinstance(metric, Metric):
        raise ValueError(
            f"{fn}: metric must be a se3jax metric (ParkBrockett, Klein, "
            f"LeftInvariant), got {type(metric).__name__}"
        )
    return metric


def _count(x) -> bool:
    return not isinstance(x, bool) and isinstance(x, int | np.integer) and x >= 1


def check_controls(fn, scheme_cls, kf, solver, samples, max_iters, batch_chunk, tol):
    """``(m, max_iters, batch_chunk, tol)`` checked, defaults filled, tol as an array.

    Raises:
        ValueError: samples_per_segment, max_iters or batch_chunk not an
            integer ≥ 1, tol not a finite number ≥ 0.
    """
    m = scheme_cls.default_samples if samples is None else samples
    if not _count(m):
        raise ValueError(
            f"{fn}: samples_per_segment must be an integer ≥ 1, got {samples!r}"
        )
    if max_iters is None:
        max_iters = _DEFAULT_ITERS[solver]
    if not _count(max_iters):
        raise ValueError(f"{fn}: max_iters must be an integer ≥ 1, got {max_iters!r}")
    if batch_chunk is not None and not _count(batch_chunk):
        raise ValueError(
            f"{fn}: batch_chunk must be an integer ≥ 1 or None, got {batch_chunk!r}"
        )
    tol = default_tol(kf.dtype) if tol is None else tol
    if is_concrete(tol) and not (np.ndim(tol) == 0 and np.isfinite(tol) and tol >= 0):
        raise ValueError(f"{fn}: tol must be a finite number ≥ 0, got {tol!r}")
    batch_chunk = None if batch_chunk is None else int(batch_chunk)
    return int(m), int(max_iters), batch_chunk, as_array(tol, kf.dtype)


def min_accel(
    kf: Keyframes,
    metric: Metric | None = None,
    *,
    scheme: str = "hermite",
    samples_per_segment: int | None = None,
    solver: str | None = None,
    max_iters: int | None = None,
    tol: float | None = None,
    certify: bool = False,
    checks: str = "raise",
    batch_chunk: int | None = None,
    decouple: bool | None = None,
    throw: bool = False,
) -> Trajectory:
    """Minimum-acceleration motion through keyframes (Žefran & Kumar §4).

    Minimises ``∫ ⟨A, A⟩_W dt``, ``A = V̇ − W⁻¹ ad_Vᵀ W V`` the covariant
    acceleration of the left-invariant metric W, over curves through every
    keyframe at its time with the prescribed end twists (a missing end twist is
    free: a natural end). For the indefinite Klein form it finds the stationary
    curve (a saddle): decoupled (the default), as the rotation's Riemannian
    cubic and one banded linear solve (``se3jax._methods.dual``), or coupled
    with Newton's method.

    Args:
        kf: one keyframe set (``jax.vmap`` for batches).
        metric: ``ParkBrockett(α, β)`` (default), ``Klein()``,
            ``LeftInvariant(W)`` or ``LeftInvariant.product(J, β)``.
        scheme: ``"hermite"`` (Lie-group cubic Hermite elements, C¹, fourth
            order, default), ``"quintic"`` (Lie-group quintic Hermite
            elements with a twist rate per node, C², sixth order; product
            metrics split as for hermite, the Klein form coupled, by Newton)
            or ``"fd"`` (finite differences, second order).
        samples_per_segment: steps per keyframe interval (static; default 4 for
            hermite, 2 for quintic, 16 for fd).
        solver: ``"gauss-newton"`` (default), ``"newton"`` (exact banded
            Hessian; default for an indefinite metric, and for the decoupled
            Klein form the rotation's solver, whose Hessian at the solution
            the translation's solve reuses),
            ``"lbfgs"`` (optax) or ``"jaxopt-lm"`` (jaxopt Levenberg–Marquardt,
            dense Jacobian).
        max_iters: iteration cap, a value rather than a shape: caps from 1 to
            63 share one compiled program, 64 to 127 the next, and so on (the
            length of ``energy_history``).
        tol: relative tolerance; the banded solvers stop when the Gauss–Newton
            decrement ``gᵀH̃⁻¹g`` (``H̃`` the secant-corrected ``JᵀJ``; the
            energy still to be gained), or for
            Newton ``|g||H⁻¹g|``, is below ``tol² + 32 eps`` times the warm start's
            energy (for Newton on a metric that may be indefinite, the energy
            of its exp-map coordinates ``∫⟨ξ̈, |W|ξ̈⟩``) (default tol 1e-9 in
            float64, 1e-3 in float32).
        certify: compute the inertia of the exact Hessian at the solution
            (``info["inertia"]``, ``info["is_minimum"]``; static; default
            False). Newton and the decoupled Klein solve report them always;
            for the other solvers they cost one exact-Hessian evaluation, a
            program larger than the default solve.
        checks: how bad input *values* are reported (static; see
            docs/validation.md): ``"raise"`` (default) raises ``ValueError`` for
            concrete input and stages ``equinox.branched_error_if`` for traced
            input (under ``vmap``: fails if any member is bad); ``"status"``
            never raises for values: ``info["input_ok"]``, ``info["input_fault"]``
            (bit mask, :func:`se3jax.describe_fault`) and
            ``info["input_fault_index"]`` say which members were bad, and those
            are solved as a placeholder problem (finite, ``converged`` False).
        batch_chunk: under ``jax.vmap``, solve a batch of more members than
            this in chunks of at most this many, one chunk after another, so
            that each chunk iterates until its own slowest member converges
            rather than the whole batch until the slowest of all (static;
            default ``None``: one piece). Worth it on CPU for batches of many
            hundreds (256 is a good value; see docs/batching.md); it
            adds about 1.8 s of tracing. Only the innermost vmapped axis is
            chunked. Results do not depend on it beyond rounding.
        decouple: solve a product metric (``ParkBrockett``,
            ``LeftInvariant.product(J, β)``) or the Klein form split (static).
            Under a product metric the position is the clamped cubic spline
            of the keyframe positions, exact, and the rotation a Riemannian
            cubic on SO(3) under J with the chosen scheme's elements (3 + 3
            variables per node instead of 6 + 6). Under the Klein form the
            rotation is the Riemannian cubic of the bi-invariant metric (the
            Park–Brockett rotation) and the translation one banded linear
            solve with its Hessian: the same discrete stationary curve as the
            coupled Newton solve (SE(3) is SO(3) over the dual numbers, and
            the Klein energy the dual part of the rotation's energy).
            Default ``None``: split wherever the metric and the scheme allow
            it (product metrics: hermite and quintic; Klein: hermite); ``False`` solves the coupled SE(3)
            problem (discretised in the position too). The returned
            trajectory's ``method`` is ``"min_accel-split"`` when split; its
            ``info`` then describes the rotation's solve (``iterations``,
            ``grad_norm``, ``decrement``), with ``energy`` the whole
            motion's. For a product metric, ``inertia`` is over the
            rotation's free variables (the position is the unique minimiser
            of a strictly convex quadratic) and ``warm_start_energy`` and
            ``energy_history`` include the position's exact share; for Klein,
            ``inertia`` is the Klein Hessian's over all free variables (n
            positive and n negative eigenvalues for n free rotation
            variables) and ``warm_start_energy`` and ``energy_history`` are
            the rotation's ``∫|ω̇|²``.
        throw: raise at run time (``equinox.error_if``, also under ``jit`` and
            ``vmap``) with the result's message unless the solve succeeded
            (static; default False: read ``traj.result`` instead).

    Returns:
        a :class:`Trajectory` through every keyframe and every solved node.
        ``traj.result`` (a :class:`RESULTS` member, code in ``info["result"]``)
        says how it ended: ``successful``, ``max_steps_reached``, ``stalled``,
        ``bad_input`` (``checks="status"``) or ``not_a_minimum`` (a definite
        metric whose certified Hessian is not positive definite; a Klein
        saddle is the answer asked for, not a fault). Its
        ``info``: ``iterations``, ``converged`` (the stopping test really passed),
        ``energy`` (discrete), ``grad_norm``, ``stalled``, ``energy_history``
        (the energy at each accepted Gauss–Newton / Newton iterate, NaN-padded to
        the next power of two above ``max_iters``, at least 64),
        ``warm_start_energy``, ``evaluations`` (Gauss–Newton and
        Newton: the linearisations the loop made, accepted and rejected trials,
        the warm start and the polishing step), ``inertia`` (of the
        exact Hessian over the free variables: positive, negative, zero) and
        ``is_minimum`` (Remark 4.1: that Hessian is positive definite; with
        ``certify``).

    Raises:
        ValueError: unknown scheme, solver or checks, bad samples_per_segment,
            max_iters, tol or batch_chunk, a minimising solver asked for an indefinite
            metric, or (``checks="raise"``, concrete input) bad keyframes or
            metric values, naming the argument, index and fault.
    """
    metric = check_problem("min_accel", kf, metric, scheme, tuple(_SCHEMES))
    for name in ("twist_rate_start", "twist_rate_end"):
        if getattr(kf, name) is not None:
            raise ValueError(
                f"min_accel: kf.{name} is given, but a minimum-acceleration motion "
                "has no prescribed twist rates (its end conditions are the twists); "
                "twist rates are boundary data of se3jax.min_jerk"
            )
    # (Structure only: eval_shape runs no device computation.)
    splits = jax.eval_shape(metric.product_parts) is not None and scheme != "fd"
    dual = isinstance(metric, Klein) and scheme == "hermite"
    if decouple is None:
        decouple = splits or dual
    elif decouple and not (splits or dual):
        raise ValueError(
            "min_accel: decouple=True needs a product metric (ParkBrockett or "
            "LeftInvariant.product(J, beta)) with scheme='hermite' or 'quintic', "
            f"or the Klein form with scheme='hermite'; got {type(metric).__name__} "
            f"with scheme={scheme!r}"
        )
    dual = dual and bool(decouple)
    indefinite = isinstance(metric, Klein) or metric.definite is False
    if solver is None:
        solver = "newton" if indefinite else "gauss-newton"
    if solver not in SOLVERS:
        raise ValueError(f"min_accel: solver must be one of {SOLVERS}, got {solver!r}")
    check_metric(metric, solver, dual)
    m, max_iters, batch_chunk, tol = check_controls(
        "min_accel",
        _SCHEMES[scheme],
        kf,
        solver,
        samples_per_segment,
        max_iters,
        batch_chunk,
        tol,
    )
    kf, metric, status = guard(
        "min_accel",
        kf,
        metric,
        checks=checks,
        # (Decoupled, the Klein form's solver minimises the rotation's energy.)
        need_spd=solver in MINIMISERS and not dual,
        solver=solver,
    )
    tier = eager_tier(call_size(kf, m))
    if decouple and not dual:
        from se3jax._methods.split import jitted_split

        solve, kw = jitted_split(tier), {"scheme_name": scheme}
    else:
        solve = jitted_solve(tier)
        kw = {"scheme_name": scheme, "dual": dual}
    traj = solve(
        kf,
        metric,
        (tol, as_array(max_iters, jnp.int32)),
        m=m,
        solver=solver,
        history_len=history_length(max_iters),
        certify=bool(certify),
        batch_chunk=batch_chunk,
        status=status,
        minimum=not (isinstance(metric, Klein) or metric.definite is False),
        **kw,
    )
    if throw:
        result = traj.result
        traj = result.error_if(traj, result != RESULTS.successful)
    return traj
