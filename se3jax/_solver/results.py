"""How a call ended: the :class:`RESULTS` enumeration, its code in ``info``, and
the typed :class:`Statistics`.

Every method's :class:`~se3jax.Trajectory` carries ``info["result"]``, the
index of a :class:`RESULTS` member (an int32 array, so that it batches under
``jax.vmap`` and crosses ``jit`` like the other statistics);
``Trajectory.result`` returns the member itself and ``Trajectory.message``
its sentence. One member, in this order of precedence: bad input, then (for
the iterative solvers) not converged, stalled, or not a minimum where a
minimum was asked for.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

__all__ = ["RESULTS", "Statistics", "result_code", "result_item"]


class RESULTS(eqx.Enumeration):
    """How a call ended; each member's value is its message (empty for success)."""

    successful = ""
    max_steps_reached = (
        "The iteration cap was reached before the stopping test passed: raise "
        "max_iters, or look at info['energy_history']."
    )
    stalled = (
        "No trial along the search direction decreased the merit (the line search "
        "failed): the point is as close to a solution as the solver can get."
    )
    bad_input = (
        "An input value failed its check (checks='status'): info['input_fault'] "
        "says which (se3jax.describe_fault)."
    )
    not_a_minimum = (
        "The solver converged to a stationary point that is not a strict minimum: "
        "the exact Hessian has a negative or zero eigenvalue (the paper's Remark 4.1)."
    )


_MEMBERS = (
    RESULTS.successful,
    RESULTS.max_steps_reached,
    RESULTS.stalled,
    RESULTS.bad_input,
    RESULTS.not_a_minimum,
)


def _code(item) -> Int[Array, ""]:
    return jnp.asarray(item._value, jnp.int32)


def result_code(info: dict, minimum: bool = False) -> Int[Array, ""]:
    """The :class:`RESULTS` index for a method's ``info``.

    Args:
        info: the statistics: ``converged`` and ``stalled`` where a solver
            ran, ``input_ok`` where inputs were checked, ``is_minimum`` where
            the Hessian's inertia was computed.
        minimum: the call asked for a minimum (a minimising solver on a
            definite metric), so a certified non-minimum is a fault; a
            Newton solve of the Klein form finds a saddle by design.
    """
    code = _code(RESULTS.successful)
    if "converged" in info:
        unconverged = jnp.where(
            info.get("stalled", False),
            _code(RESULTS.stalled),
            _code(RESULTS.max_steps_reached),
        )
        code = jnp.where(info["converged"], code, unconverged)
        if minimum and "is_minimum" in info:
            code = jnp.where(
                info["converged"] & ~info["is_minimum"],
                _code(RESULTS.not_a_minimum),
                code,
            )
    if "input_ok" in info:
        code = jnp.where(info["input_ok"], code, _code(RESULTS.bad_input))
    return code.astype(jnp.int32)


def _scalar_item(code):
    item = RESULTS.successful
    for member in _MEMBERS[1:]:
        item = RESULTS.where(code == _code(member), member, item)
    return item


def result_item(code: Int[Array, "*b"]) -> RESULTS:
    """The :class:`RESULTS` member(s) for an ``info["result"]`` code (any shape)."""
    if not isinstance(code, jax.core.Tracer) and np.ndim(code) == 0:
        # A concrete code: the member itself, looked up on the host.
        value = int(np.asarray(code))
        for member in _MEMBERS:
            if int(member._value) == value:
                return member
    code = jnp.asarray(code, jnp.int32)
    if code.ndim == 0:
        return _scalar_item(code)
    flat = jax.vmap(_scalar_item)(code.reshape(-1))
    return jax.tree.map(lambda v: v.reshape(code.shape), flat)


class Statistics(eqx.Module):
    """What a method reports about its run, typed (``Trajectory.stats``).

    A view of ``Trajectory.info`` with one attribute per statistic; a method
    that does not report one leaves it None (the closed forms report only the
    input checks, the local-chart exp-map spline its Newton iteration). A
    pytree: it batches under ``jax.vmap`` (every array gains the batch axes)
    and crosses ``jit`` like the trajectory.

    Attributes:
        result: ``()`` int32, the :class:`RESULTS` index (``Trajectory.result``
            is the member).
        iterations: ``()`` int32, accepted iterations (Gauss–Newton, Newton,
            the external solvers, the local chart's Newton steps).
        evaluations: ``()`` int32, linearisations the banded solvers made
            (accepted and rejected trials, the warm start and the polishing
            step).
        converged: ``()`` bool, the stopping test passed.
        stalled: ``()`` bool, the line search found no decrease.
        energy: ``()`` discrete energy at the solution.
        warm_start_energy: ``()`` discrete energy of the exp-map warm start.
        energy_history: ``(L,)`` energy at each accepted iterate, NaN-padded
            (L a power of two above ``max_iters``, at least 64).
        grad_norm: ``()`` Euclidean norm of the final gradient over the free
            variables.
        decrement: ``()`` the last decrement ``gᵀH⁻¹g`` (H the solver's
            matrix), what the stopping test compares; NaN where a solver has
            none.
        residual: ``()`` largest C² residual of the local-chart exp-map spline.
        chart_ok: ``()`` bool, the global exp-map chart represents the keyframes.
        inertia: ``(3,)`` int, positive, negative and zero eigenvalues of the
            exact Hessian over the free variables (the certificate).
        is_minimum: ``()`` bool, that Hessian is positive definite (Remark 4.1).
        input_ok: ``()`` bool, every input value passed its check.
        input_fault: ``()`` int32, the fault code (:func:`se3jax.describe_fault`).
        input_fault_index: ``()`` int32, the first keyframe at fault.
    """

    result: Int[Array, "*b"] | None = None
    iterations: Int[Array, "*b"] | None = None
    evaluations: Int[Array, "*b"] | None = None
    converged: Bool[Array, "*b"] | None = None
    stalled: Bool[Array, "*b"] | None = None
    energy: Float[Array, "*b"] | None = None
    warm_start_energy: Float[Array, "*b"] | None = None
    energy_history: Float[Array, "*b L"] | None = None
    grad_norm: Float[Array, "*b"] | None = None
    decrement: Float[Array, "*b"] | None = None
    residual: Float[Array, "*b"] | None = None
    chart_ok: Bool[Array, "*b"] | None = None
    inertia: Int[Array, "*b 3"] | None = None
    is_minimum: Bool[Array, "*b"] | None = None
    input_ok: Bool[Array, "*b"] | None = None
    input_fault: Int[Array, "*b"] | None = None
    input_fault_index: Int[Array, "*b"] | None = None

    @classmethod
    def from_info(cls, info: dict) -> Statistics:
        """The statistics in a method's ``info`` dict (other keys are ignored)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in info.items() if k in names})
