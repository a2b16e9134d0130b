"""Minimum-jerk motions: ``min ∫⟨J, J⟩_W dt``, ``J = ∇_V A`` the covariant jerk.

The higher-order analogue of the paper's minimum-acceleration motions
(Camarinha, Silva Leite and Crouch's Riemannian splines of higher order):
posed, like them, as a discretised energy minimisation on the group, with
Lie-group septic Hermite elements (:mod:`se3jax._methods.septic`, C³: pose,
twist, twist rate and its rate per node), the keyframe poses fixed, the
prescribed end twists and twist rates imposed and natural conditions where
they are not given. The same solve as :func:`se3jax.min_accel`
(``se3jax._methods.minaccel``): warm start from the exp-map spline,
Gauss–Newton or Newton, implicit derivatives, status.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from se3jax._methods.minaccel import (
    MINIMISERS,
    SOLVERS,
    call_size,
    check_controls,
    check_metric,
    check_problem,
    history_length,
    jitted_solve,
)
from se3jax._methods.septic import SepticScheme
from se3jax._methods.split import jitted_split
from se3jax._model.keyframes import Keyframes
from se3jax._model.metrics import Klein, Metric
from se3jax._model.trajectory import Trajectory
from se3jax._model.validate import guard
from se3jax._solver.results import RESULTS
from se3jax._util.checks import as_array
from se3jax._util.compile import eager_tier

__all__ = ["min_jerk"]

_SCHEMES = {"septic": SepticScheme}


def min_jerk(
    kf: Keyframes,
    metric: Metric | None = None,
    *,
    scheme: str = "septic",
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
    """Minimum-jerk motion through keyframes.

    Minimises ``∫ ⟨J, J⟩_W dt`` with ``J = ∇_V A = Ȧ + ∇̃(V, A)`` the
    covariant jerk of the left-invariant metric W (``A = ∇_V V`` the covariant
    acceleration, :meth:`se3jax.Metric.covariant_jerk`), over curves through
    every keyframe at its time with the prescribed end twists and twist rates
    (``Keyframes(..., twist_start=, twist_end=, twist_rate_start=,
    twist_rate_end=)``; whatever is not given is free: the natural condition).
    Under Park–Brockett the translational part of J is ``Rᵀp⃛``, so the
    position is the Euclidean minimum-jerk spline of the keyframe positions
    (C⁴ quintic pieces; ``p⃛ = 0`` at an end without a twist rate). For the
    indefinite Klein form it finds the stationary curve (a saddle) with
    Newton's method.

    Args:
        kf: one keyframe set (``jax.vmap`` for batches; ragged batches from
            :func:`se3jax.stack`).
        metric: ``ParkBrockett(α, β)`` (default), ``Klein()``,
            ``LeftInvariant(W)`` or ``LeftInvariant.product(J, β)``.
        scheme: ``"septic"`` (Lie-group degree-7 Hermite elements, C³, 24
            variables per node; the only one).
        samples_per_segment: steps per keyframe interval (static; default 2).
        solver: ``"gauss-newton"`` (default; under the decoupled Klein
            form, for its rotation), ``"newton"`` (exact banded Hessian;
            default for an indefinite metric solved coupled), ``"lbfgs"`` or
            ``"jaxopt-lm"``, as for :func:`se3jax.min_accel`.
        decouple: solve a product metric (``ParkBrockett``,
            ``LeftInvariant.product(J, β)``) split (static): the position is
            the Euclidean minimum-jerk spline of the keyframe positions, exact
            (one dense linear solve), and the rotation a minimum-jerk curve on
            SO(3) under J with septic elements (12 variables per node instead
            of 24); ``method`` is then ``"min_jerk-split"`` and ``info``
            describes the rotation's solve, with ``energy`` the whole
            motion's (as for :func:`se3jax.min_accel`). It needs a twist rate
            only at an end whose twist is given (the position's end
            acceleration ``R(v̇ + ω × v)`` is then known). Default ``None``:
            split wherever it can; ``False`` solves the coupled SE(3)
            problem. Under the Klein form (bi-invariant) the split is the
            rotation's minimum-jerk curve under the bi-invariant metric (the
            Park–Brockett rotation) and one banded linear solve with its
            Hessian for the translation (:mod:`se3jax._methods.dual`): the
            same discrete stationary curve as the coupled Newton solve.
        max_iters, tol, certify, checks, batch_chunk, throw: as for
            :func:`se3jax.min_accel` (the tolerance's energy scale for Newton on
            a metric that may be indefinite is the exp-map spline's
            ``∫⟨ξ⃛, |W|ξ⃛⟩``).

    Returns:
        a :class:`Trajectory` (``method`` ``"min_jerk"``, pieces of degree 7
        in the exp-map coordinates) through every keyframe and solved node;
        ``traj.result`` and ``traj.info`` as for :func:`se3jax.min_accel`,
        ``energy`` the discrete jerk energy
        (:meth:`se3jax.Trajectory.jerk_energy` evaluates it on any
        trajectory).

    Raises:
        ValueError: ``decouple=True`` where the problem does not split, two
            keyframes with no end twist (every quadratic through them has
            zero jerk: no unique minimiser), or as :func:`se3jax.min_accel`
            (unknown scheme or solver,
            bad samples_per_segment, max_iters, tol or batch_chunk, a
            minimising solver for an indefinite metric, bad keyframe or metric
            values with ``checks="raise"``), naming the argument. Under a
            transformation the value faults, a ragged member with two valid
            keyframes and no end twist among them, are staged errors
            (``checks="raise"``) or the member's status (``"status"``).
    """
    metric = check_problem("min_jerk", kf, metric, scheme, tuple(_SCHEMES))
    if kf.n == 2 and kf.twist_start is None and kf.twist_end is None:
        raise ValueError(
            "min_jerk: two keyframes with no end twist have no unique minimum-jerk "
            "motion (every quadratic through them has zero jerk); give "
            "twist_start or twist_end, or a third keyframe"
        )
    # A twist rate where the twist is free couples the position's end
    # acceleration R(v̇ + ω × v) to the unknown twist.
    rates_ok = (kf.twist_rate_start is None or kf.twist_start is not None) and (
        kf.twist_rate_end is None or kf.twist_end is not None
    )
    splits = jax.eval_shape(metric.product_parts) is not None and rates_ok
    dual = isinstance(metric, Klein)
    if decouple is None:
        decouple = splits or dual
    elif decouple and not (splits or dual):
        raise ValueError(
            "min_jerk: decouple=True needs a product metric (ParkBrockett or "
            "LeftInvariant.product(J, beta)) with a twist rate only at an end whose "
            f"twist is given, or the Klein form; got {type(metric).__name__}"
        )
    dual = dual and bool(decouple)
    indefinite = isinstance(metric, Klein) or metric.definite is False
    if solver is None:
        # Decoupled, the Klein form's rotation is Park–Brockett's minimisation:
        # Gauss–Newton and one exact septic Hessian (for the translation)
        # compile and run faster than Newton's loop over those Hessians.
        solver = "newton" if indefinite and not dual else "gauss-newton"
    if solver not in SOLVERS:
        raise ValueError(f"min_jerk: solver must be one of {SOLVERS}, got {solver!r}")
    check_metric(metric, solver, dual, "min_jerk")
    m, max_iters, batch_chunk, tol = check_controls(
        "min_jerk",
        _SCHEMES[scheme],
        kf,
        solver,
        samples_per_segment,
        max_iters,
        batch_chunk,
        tol,
    )
    kf, metric, status = guard(
        "min_jerk",
        kf,
        metric,
        checks=checks,
        need_spd=solver in MINIMISERS and not dual,
        solver=solver,
        jerk=True,
    )
    tier = eager_tier(call_size(kf, m))
    if decouple and not dual:
        solve, kw = jitted_split(tier), {}
    else:
        solve, kw = jitted_solve(tier), {"dual": dual}
    traj = solve(
        kf,
        metric,
        (tol, as_array(max_iters, jnp.int32)),
        scheme_name=scheme,
        m=m,
        solver=solver,
        history_len=history_length(max_iters),
        certify=bool(certify),
        batch_chunk=batch_chunk,
        status=status,
        minimum=not indefinite,
        **kw,
    )
    if throw:
        result = traj.result
        traj = result.error_if(traj, result != RESULTS.successful)
    return traj
