"""XLA compiler options for se3jax's programs (what they are, and why).

The Gauss–Newton linearisation is a long chain of small element-wise
operations (cross products, Taylor coefficients, their forward-mode
derivatives), which XLA fuses into large loop kernels. On CPU, XLA's newer
MLIR fusion emitters compile such kernels much more slowly than the classic
elemental emitter, and the code they produce runs only a little faster, so
the classic emitter wins for a program called a few hundred times or fewer
(BENCHMARKS.md, "Compile time: where it goes"). se3jax compiles its own entry
points (eager calls) with the classic emitter and XLA's compile-time preset,
and a small eager problem (:func:`eager_tier`) also without LLVM's
optimisations: a single problem's code runs for milliseconds, so the compile
is what its caller waits for.

The options apply only to a computation se3jax compiles itself (an eager call
of :func:`se3jax.min_accel`). A user who jits a function around se3jax (for
example ``jax.jit(jax.vmap(sj.min_accel))``) compiles their own computation and
can pass the same options::

    jax.jit(jax.vmap(sj.min_accel), compiler_options=sj.compiler_options())

or set them for the whole process before JAX starts,
``XLA_FLAGS="--xla_cpu_use_fusion_emitters=false
--xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_COMPILE"``.
"""

from __future__ import annotations

import functools
from typing import Any

import jax

__all__ = [
    "QUICK_SIZE",
    "at_top_level",
    "compiler_options",
    "eager_tier",
    "one_trace",
    "tier_options",
]

# The classic emitter, and XLA's CPU preset for compile time: it skips
# optimisations that cost compile time and buy these programs no run time
# (BENCHMARKS.md, "Compile time: XLA's compile-time preset").
_OPTIONS = {
    "xla_cpu_use_fusion_emitters": False,
    "xla_cpu_opt_preset": "CPU_OPT_PRESET_FAST_COMPILE",
}
# LLVM without optimisation: less compile time for slower code
# (BENCHMARKS.md, "Compile time: where it goes").
_UNOPTIMISED = {"xla_backend_optimization_level": 0}

#: Eager calls of at most this size compile unoptimised on CPU
#: (:func:`eager_tier`). The size is what the entry point passes: the array
#: elements of the arguments for the exp-map spline and the geodesics (about
#: 240 keyframes), keyframe-pose elements times steps per interval for the
#: minimum-acceleration and minimum-jerk solves (64 keyframes at min_accel's
#: default m = 4, 128 at min_jerk's m = 2).
QUICK_SIZE = 4096


@functools.cache
def _supported() -> tuple[str, ...]:
    # A jaxlib that does not know an option (older or newer than the one
    # se3jax was written against) rejects it at compile time; each is probed
    # on its own and only those accepted are used.
    def accepted(options) -> bool:
        try:
            jax.jit(lambda: 0.0, compiler_options=options).lower().compile()
        except Exception:  # any rejection means "not supported"
            return False
        return True

    wanted = {**_OPTIONS, **_UNOPTIMISED}
    if accepted(wanted):  # the usual case: one probe
        return tuple(wanted)
    return tuple(name for name, v in wanted.items() if accepted({name: v}))


def compiler_options(optimize: bool = True) -> dict[str, Any]:
    """XLA options for compiling se3jax computations faster, as a fresh dict.

    Pass them to ``jax.jit(..., compiler_options=sj.compiler_options())`` when
    jitting a function that calls se3jax; they only touch CPU code generation
    (elsewhere they are ignored): XLA's classic CPU emitter and its
    compile-time preset. Only the options the installed jaxlib accepts.

    Args:
        optimize: False adds LLVM's optimisation level 0, for a program run a
            few times: it compiles faster and runs slower (se3jax's own eager
            calls of small problems on CPU use it). Unlike the others, this
            option also reaches the LLVM of a GPU backend.

    Returns:
        ``{option name: value}``, possibly empty.
    """
    wanted = _OPTIONS if optimize else {**_OPTIONS, **_UNOPTIMISED}
    return {name: wanted[name] for name in _supported() if name in wanted}


def eager_tier(size: int) -> str | None:
    """How an se3jax entry point compiles a call: None, ``"quick"`` or ``"full"``.

    None inside a user's trace (a plain nested jit: the user's program owns
    the options). An eager call is one problem: ``"quick"``
    (``compiler_options(optimize=False)``) when it is small and runs on CPU,
    so that the first answer comes sooner, ``"full"`` when its run time
    outweighs the compile, or on another backend (whose kernels the CPU
    options do not touch, but the optimisation level would).

    Args:
        size: the call's size (:data:`QUICK_SIZE`), a Python int.
    """
    if not at_top_level():
        return None
    small = size <= QUICK_SIZE and jax.default_backend() == "cpu"
    return "quick" if small else "full"


def tier_options(tier: str | None) -> dict[str, Any] | None:
    """The ``compiler_options`` of a tier of :func:`eager_tier`."""
    return None if tier is None else compiler_options(optimize=tier == "full")


def _elements(tree) -> int:
    return sum(int(getattr(x, "size", 0)) for x in jax.tree.leaves(tree))


def at_top_level() -> bool:
    """True outside every JAX transformation (where ``jax.jit`` may take options).

    JAX refuses ``compiler_options`` on a jit nested in another trace (jit,
    vmap, grad). It has no public test for "not tracing"; this uses
    ``jax._src.core.trace_state_clean`` and answers False (no options, nothing
    lost but compile time) if that ever moves.
    """
    try:
        from jax._src import core

        return bool(core.trace_state_clean())
    except Exception:  # a moved private API: be conservative
        return False


def one_trace(fn):
    """``fn`` traced with JAX's abstract mesh set, so that nested jits are traced once.

    JAX replays a jaxpr (to differentiate, batch or partially evaluate it)
    with the abstract mesh of its equations set, the empty mesh included, and
    a jit's trace cache tells that setting from the unset one: a nested jit
    traced at the top level (the primal of a ``custom_jvp``, a Lie-group
    kernel) would be traced again when the replay calls it. Tracing the body
    with the setting made explicit gives both the same cache key. The mesh is
    the caller's: nothing is sharded differently, and the compiled program is
    the same; only the trace is shorter (should JAX key its caches otherwise,
    this does nothing).
    """

    @functools.wraps(fn)
    def traced(*args, **kwargs):
        with jax.sharding.use_abstract_mesh(jax.sharding.get_abstract_mesh()):
            return fn(*args, **kwargs)

    return traced


def entry_jit(fn, **jit_kwargs):
    """``jax.jit(fn)`` that compiles with se3jax's options when called eagerly.

    An eager call (outside every transformation) compiles one program with
    the options of its :func:`eager_tier` (by the elements of its array
    arguments) instead of dispatching operation by operation; inside a user's
    trace it is a plain nested jit (JAX takes options only at the top level).
    The variants are built on first use: probing the options starts a
    backend, importing must not.
    """
    variants = {}

    @functools.wraps(fn)
    def call(*args, **kwargs):
        tier = eager_tier(_elements((args, kwargs)))
        if tier not in variants:
            variants[tier] = jax.jit(
                one_trace(fn), compiler_options=tier_options(tier), **jit_kwargs
            )
        return variants[tier](*args, **kwargs)

    return call
