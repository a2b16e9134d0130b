"""Derivatives of a discrete optimum by the implicit function theorem.

The solvers return a state ``x*`` whose free variables make the discrete energy
stationary. Write the state near ``x*`` as

    x(z, θ) = retract(anchor(x*, θ), z),

where θ is everything the problem depends on (keyframes, times, end twists,
metric), ``anchor`` overwrites the fixed variables (keyframe poses, prescribed
end twists) with their values from θ, and z holds the per-node retraction
coordinates (zero on fixed variables; ``retract`` is the scheme's chart,
``retract_local``). Stationarity ``∇_z e(0, θ) = 0`` with
``e(z, θ) = J(x(z, θ); θ)`` gives

    ż = −H⁻¹ (∂_θ ∇_z e) θ̇,      ẋ = ∂_θ x · θ̇ + ∂_z x · ż,

H the exact banded Hessian ``∇²_zz e`` at the optimum (the matrix Newton's
method uses). This is a ``jax.custom_jvp``: forward mode is the rule above and
reverse mode is its transpose, with the banded solve wrapped in
``jax.lax.custom_linear_solve`` (H is symmetric, so the adjoint is the same
solve). The solver's iterations are never differentiated: the gradient costs
one Hessian evaluation and one banded solve, and its memory does not grow
with the iteration count.

The rule is exact only at a stationary point: differentiate converged solves
(``traj.info["converged"]``).

Where the scheme and metric allow (:func:`structured`), ``∂_θ ∇_z e · θ̇`` needs
no autodiff: a keyframe pose or end twist is a fixed variable, so its column
of the exact (unmasked) element Hessian is the derivative along it; the step
lengths and the metric's parameters enter through closed-form mixed terms of
the element Hessian (``energy_hessian(mixed=True)``), formed only when the
times or the metric carry a tangent (the rule sees JAX's symbolic zeros, so a
gradient in the poses alone compiles no mixed terms). Otherwise the gradient
is differentiated by forward mode.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jaxtyping import Array

from se3jax._linalg.operator import BandedOperator
from se3jax._solver.descent import Problem, assemble_vector, newton_linearize, windows
from se3jax._util.compile import one_trace

__all__ = ["ElementTerms", "element_terms", "implicit_solution", "structured"]


class ElementTerms(NamedTuple):
    """Per-element exact Hessian, gradient and the gradient's mixed derivatives."""

    H: Array  # (E, w·b, w·b)
    g: Array  # (E, w·b)
    Gh: Array  # (E, w·b): ∂g/∂h (step length)
    Gw: Array  # (E, w·b, P): ∂g/∂θ (the metric's parameters, leaf order)


def structured(scheme, metric) -> bool:
    """Whether the scheme gives the rule's derivatives in closed form for this metric."""
    return hasattr(scheme, "fixed_tangent") and scheme.has_mixed_terms(metric)


def element_terms(p: Problem, state, mixed: bool = True) -> ElementTerms:
    """:class:`ElementTerms` at ``state`` (the scheme's ``energy_hessian``).

    ``mixed`` (static): also the mixed terms; without them ``Gh`` and ``Gw``
    are None (a derivative along the poses and end twists alone).
    """
    out = jax.vmap(
        lambda loc, d: p.scheme.energy_hessian(loc, d, p.metric, mixed=mixed)
    )(windows(p, state), p.h)
    _, g, H, *rest = out
    return ElementTerms(H, g, *(rest if mixed else (None, None)))


def _is_zero(t) -> bool:
    return isinstance(t, SymbolicZero)


def _instantiate(tree):
    # Symbolic zero tangents as arrays, for the code that reads every tangent.
    def leaf(t):
        if not _is_zero(t):
            return t
        aval = t.aval
        if aval.dtype == jax.dtypes.float0:
            return np.zeros(aval.shape, jax.dtypes.float0)
        return jnp.zeros(aval.shape, aval.dtype)

    return jax.tree.map(leaf, tree, is_leaf=_is_zero)


def _zero_tangent(x):
    x = jnp.asarray(x)
    if jnp.issubdtype(x.dtype, jnp.inexact):
        return jnp.zeros_like(x)
    return np.zeros(x.shape, jax.dtypes.float0)


def implicit_solution(
    run: Callable,
    problem: Callable[..., Problem],
    anchor: Callable,
    scheme,
    num_nodes: int,
    fixed_tangent: Callable | None = None,
) -> Callable:
    """Wrap a solver so that its solution differentiates implicitly.

    Args:
        run: ``run(kf, metric, controls) -> (state, info, hessian)``, the
            iterative solve (never differentiated); ``hessian`` is what the
            solve formed of the exact Hessian at ``state`` anyway (the
            certificate): :class:`ElementTerms` or the masked
            :class:`~se3jax._linalg.operator.BandedOperator`, else None; it is then
            reused instead of formed a second time.
        problem: ``problem(kf, metric) -> Problem`` with the energy's
            dependence on θ (step lengths from the times, the metric, the free
            mask); ``U`` unused.
        anchor: ``anchor(state, kf) -> state`` with the fixed variables
            replaced by their values from ``kf``.
        scheme: the discretisation (``retract_local``, ``nvar``, ``width``).
        num_nodes: number of nodes (static).
        fixed_tangent: ``fixed_tangent(state, kf, dkf) -> (N, nvar)``, the
            fixed variables' tangent in node increments; with it (and a
            scheme and metric with closed-form mixed terms, :func:`structured`)
            the rule needs no second-order autodiff, else it differentiates
            the gradient by forward mode.

    Returns:
        ``solve(kf, metric, controls) -> (state, info)`` with the same primal
        values as ``run`` and the implicit derivative of ``state`` (``info``
        and ``controls``, the tolerance and iteration cap, carry no
        derivative).
    """

    # One trace of the solve per program: under differentiation JAX traces
    # the primal function and then the rule, and both call ``run``; as a jit
    # the second call reuses the first one's jaxpr (se3jax._util.compile.one_trace).
    run = jax.jit(one_trace(run))

    @jax.custom_jvp
    def solve(kf, metric, controls):
        return run(kf, metric, controls)[:2]

    def solve_jvp(primals, tangents):
        kf, metric, controls = primals
        dkf, dmetric, _ = tangents
        # Symbolic zeros tell which inputs move: where neither the times nor
        # the metric do, the gradient's mixed terms are not formed at all.
        moving_h = not _is_zero(dkf.times)
        dmetric_leaves = [
            t for t in jax.tree.leaves(dmetric, is_leaf=_is_zero) if not _is_zero(t)
        ]
        dkf, dmetric = _instantiate((dkf, dmetric))
        state, info, hessian = run(kf, metric, controls)
        state = jax.lax.stop_gradient(state)

        def grad_z(kf, metric):
            p = problem(kf, metric)
            return newton_linearize(p, anchor(state, kf), num_nodes, False).gradient

        if fixed_tangent is not None and structured(scheme, metric):
            # The gradient's derivatives in closed form: along the fixed
            # variables (keyframe poses, end twists) they are the exact
            # Hessian's columns there, in the step lengths and the metric the
            # scheme's mixed terms. No second-order autodiff in the rule.
            p = problem(kf, metric)
            mixed = moving_h or bool(dmetric_leaves)
            if isinstance(hessian, ElementTerms):
                terms = jax.lax.stop_gradient(hessian)
            else:
                terms = element_terms(p, state, mixed)
            operator = BandedOperator.from_elements(terms.H, scheme.width, p.mask)
            zeta = scheme.windows_vector(fixed_tangent(state, kf, dkf))
            g_loc = jnp.einsum("eij,ej->ei", terms.H, zeta)
            if moving_h:
                dh = jax.jvp(lambda k: problem(k, metric).h.h, (kf,), (dkf,))[1]
                g_loc = g_loc + terms.Gh * dh[:, None]
            if dmetric_leaves:  # the metric's parameters, flattened in leaf order
                leaves = [jnp.asarray(t).reshape(-1) for t in jax.tree.leaves(dmetric)]
                g_loc = g_loc + terms.Gw @ jnp.concatenate(leaves)
            g_dot = assemble_vector(p, g_loc, num_nodes)
        else:
            _, g_dot = jax.jvp(grad_z, (kf, metric), (dkf, dmetric))
            if hessian is None:
                p = problem(kf, metric)
                operator = newton_linearize(p, state, num_nodes).operator
            else:
                operator = jax.lax.stop_gradient(hessian)

        z_dot = -jax.lax.custom_linear_solve(
            operator.mv, g_dot, lambda _, b: operator.solve(b)[0], symmetric=True
        )

        def place(kf, z):
            # The chart: only the first order at z = 0 enters the tangent.
            return scheme.retract_local(anchor(state, kf), z)

        z0 = jnp.zeros_like(z_dot)
        _, state_dot = jax.jvp(place, (kf, z0), (dkf, z_dot))
        return (state, info), (state_dot, jax.tree.map(_zero_tangent, info))

    solve.defjvp(solve_jvp, symbolic_zeros=True)
    return solve
