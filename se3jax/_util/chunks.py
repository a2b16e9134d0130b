"""Large batches of an iterative solve, in chunks.

A vmapped ``lax.while_loop`` runs every member until the slowest one stops, so
a batch costs its slowest member's iteration count times its size. In a large
batch that tail grows (n = 4, default m: the slowest of 256 problems needs 7
Gauss–Newton iterations, of 1024 problems 9, the mean is 4.5). Splitting a
batch into chunks, solved one after another, lets each chunk stop at its own
slowest member, while each chunk is still large enough to vectorise.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

__all__ = ["in_chunks"]


def _split(axis_size: int, chunk: int) -> tuple[int, int]:
    """``(k, c)``: the fewest chunks k, of c ≤ chunk members, with the least padding ``k c − axis_size`` for that k."""
    k = -(-axis_size // chunk)
    return k, -(-axis_size // k)


def in_chunks(fun: Callable, chunk: int) -> Callable:
    """``fun`` whose ``vmap`` over more than ``chunk`` members runs in chunks.

    Under ``jax.vmap`` with batch size B > chunk, the members are split into
    ``k = ⌈B / chunk⌉`` chunks of ``c = ⌈B / k⌉`` (the batch padded with copies
    of its first member up to ``k c``, padding discarded), and a ``lax.map``
    runs ``vmap(fun)`` over one chunk after another. Chunk j holds members
    ``j, j + k, j + 2k, …`` (a strided split: without padding, and with c
    divisible by the device count, a batch axis sharded in contiguous blocks
    stays sharded along the vmapped axis; untested on a mesh). Smaller
    batches, and calls without ``vmap``, run ``fun`` as it is. Results are the
    same as ``vmap(fun)``'s up to the order of floating-point reductions. Under
    nested ``vmap`` only the innermost axis reaches the rule; outer axes batch
    the chunked program as a whole.

    ``fun`` must not be differentiated through (it is the iterative solve that
    ``se3jax._solver.implicit.implicit_solution`` never differentiates), and must not close
    over batched tracers (JAX's ``custom_vmap`` requires it).

    Args:
        fun: a function of arrays (pytrees) for one member.
        chunk: the largest batch run in one piece (static).

    Returns:
        the wrapped function, same signature.
    """
    if chunk < 1:
        raise ValueError(f"in_chunks: chunk must be ≥ 1, got {chunk}")
    wrapped = custom_vmap(fun)

    @wrapped.def_vmap
    def _rule(axis_size, in_batched, *args):
        leaves, tree = jax.tree.flatten(args)
        batched = jax.tree.leaves(in_batched)
        axes = [0 if b else None for b in batched]

        def flat_fun(*leaves):
            return fun(*jax.tree.unflatten(tree, leaves))

        if axis_size <= chunk:
            out = jax.vmap(flat_fun, in_axes=axes, axis_size=axis_size)(*leaves)
            return out, jax.tree.map(lambda _: True, out)
        k, c = _split(axis_size, chunk)
        pad = k * c - axis_size

        def split(x):
            if pad:
                x = jnp.concatenate([x, jnp.broadcast_to(x[:1], (pad, *x.shape[1:]))])
            # (c, k): chunk j is column j; lax.map wants it leading.
            return jnp.moveaxis(x.reshape(c, k, *x.shape[1:]), 1, 0)

        idx = [i for i, b in enumerate(batched) if b]

        def one_chunk(parts):
            full = list(leaves)
            for i, x in zip(idx, parts, strict=True):
                full[i] = x
            return jax.vmap(flat_fun, in_axes=axes, axis_size=c)(*full)

        out = jax.lax.map(one_chunk, [split(leaves[i]) for i in idx])
        out = jax.tree.map(
            lambda y: jnp.moveaxis(y, 0, 1).reshape(k * c, *y.shape[2:])[:axis_size],
            out,
        )
        return out, jax.tree.map(lambda _: True, out)

    return wrapped
