"""How a call ended: the :class:`RESULTS` enumeration and its code in ``info``.

Every method's :class:`~se3jax.Trajectory` carries ``info["result"]``, the
index of a :class:`RESULTS` member (an int32 array, so that it batches under
``jax.vmap`` and crosses ``jit`` like the other statistics);
``Trajectory.result`` returns the member itself and ``Trajectory.message``
its sentence. One member, in this order of precedence: bad input, then (for
the iterative solvers) not converged, stalled, or not a minimum where a
minimum was asked for.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Int

__all__ = ["RESULTS", "result_code", "result_item"]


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
    code = jnp.asarray(code, jnp.int32)
    if code.ndim == 0:
        return _scalar_item(code)
    flat = jax.vmap(_scalar_item)(code.reshape(-1))
    return jax.tree.map(lambda v: v.reshape(code.shape), flat)
