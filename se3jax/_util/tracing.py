"""A trace-time flag: the computation being traced is meant for reverse mode.

Some kernels have two equal forms, one that compiles small under forward mode
and one that compiles small once transposed (``se3jax.lie.phi.cross``). Code
that differentiates in reverse mode traces inside :func:`reverse_mode`; the
kernels read :func:`in_reverse_mode` when they are traced. Values are the same
either way, and nothing is recorded in the program: the flag only selects what
is traced.
"""

from __future__ import annotations

import contextlib
import threading

__all__ = ["in_reverse_mode", "reverse_mode"]

_STATE = threading.local()


def in_reverse_mode() -> bool:
    """Whether the code being traced sits inside :func:`reverse_mode`."""
    return getattr(_STATE, "on", False)


@contextlib.contextmanager
def reverse_mode():
    """Trace the enclosed code in the forms that transpose into small programs.

    Usable as a decorator (``@reverse_mode()``). Nestable; thread-local.
    """
    prev = in_reverse_mode()
    _STATE.on = True
    try:
        yield
    finally:
        _STATE.on = prev
