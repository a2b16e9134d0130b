"""Banded Gauss–Newton and Newton on a discretised trajectory: solver objects and one loop.

A *scheme* (the methods' ``HermiteScheme``, ``FDScheme``, ``SO3HermiteScheme``)
describes the problem as elements, each coupling ``width`` consecutive nodes
with ``nvar`` variables per node. A *linearisation* at a state is the energy, the masked gradient and
a :class:`~se3jax._linalg.operator.BandedOperator` (``JᵀJ`` for Gauss–Newton, the
exact Hessian for Newton) assembled from the scheme's element matrices (its
structured ones where it has them, else ``vmap`` of ``jacfwd`` / ``hessian``);
no dense N x N matrix exists anywhere on this path.

The solvers follow optimistix's shape: an object with ``init`` (the first
state), ``step`` (one pass of the loop) and ``terminate`` (done, and a
:class:`RESULTS` member), driven by :func:`iterative_solve`, one
``lax.while_loop``. :class:`GaussNewton` and :class:`Newton` share the
backtracking line search of :class:`_BacktrackingDescent` and differ in their
linearisation, merit and direction. ``max_iters`` and the threshold are
traced values: changing them compiles nothing.

Fixed variables (keyframe poses, prescribed end twists) are masked: their rows
and columns become identity rows with zero right-hand side.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from se3jax._linalg.operator import BandedOperator
from se3jax._solver.results import RESULTS

__all__ = [
    "RESULTS",
    "GaussNewton",
    "Linearisation",
    "Newton",
    "Problem",
    "assemble",
    "assemble_vector",
    "energy",
    "gn_linearize",
    "hessian_inertia",
    "iterative_solve",
    "newton_linearize",
]


class Problem(NamedTuple):
    """A discretised trajectory problem (all arrays; the scheme is static)."""

    scheme: object
    metric: object
    h: object  # per-element data (leading axis E): step lengths, weights, ...
    mask: Bool[Array, "Nn b"]  # True where a variable is free
    U: Float[Array, "6 6"] | None  # W = U Uᵀ (Gauss–Newton only)


class Linearisation(eqx.Module):
    """Energy, masked gradient ``(N, b)`` and masked banded matrix at one state.

    ``elements``: where the solver keeps them, the unmasked element gradients
    and matrices ``((E, w·b), (E, w·b, w·b))`` they were assembled from.
    """

    energy: Float[Array, ""]
    gradient: Float[Array, "N b"]
    operator: BandedOperator
    elements: tuple[Array, Array] | None = None


def _edata_len(p: Problem) -> int:
    return jax.tree.leaves(p.h)[0].shape[0]


def _dtype(p: Problem):
    return jax.tree.leaves(p.h)[0].dtype


def _zeros_local(p: Problem, E: int, dtype):
    return jnp.zeros((E, p.scheme.width, p.scheme.nvar), dtype)


def windows(p: Problem, state):
    return p.scheme.windows(state)


def energy(p: Problem, state) -> Float[Array, ""]:
    """Total discrete energy (any metric)."""
    local = windows(p, state)
    return jnp.sum(
        jax.vmap(lambda loc, h: p.scheme.element_energy(loc, h, p.metric))(local, p.h)
    )


def assemble_vector(p: Problem, gl: Array, num_nodes: int) -> Array:
    """Element vectors (E, w·b) → node vector (N, b), zero on the fixed variables."""
    w, b = p.scheme.width, p.scheme.nvar
    gl = gl.reshape(gl.shape[0], w, b)
    e = jnp.arange(gl.shape[0])
    g = jnp.zeros((num_nodes, b), gl.dtype)
    for i in range(w):
        g = g.at[e + i].add(gl[:, i])
    return g * p.mask.astype(gl.dtype)


def assemble(
    p: Problem, value, H: Array, gl: Array, num_nodes: int, keep: bool = False
) -> Linearisation:
    """Element matrices (E, w·b, w·b) and vectors (E, w·b) → a :class:`Linearisation`.

    ``keep`` (static): the linearisation also holds the element terms.
    """
    return Linearisation(
        value,
        assemble_vector(p, gl, num_nodes),
        BandedOperator.from_elements(H, p.scheme.width, p.mask),
        (gl.reshape(H.shape[:2]), H) if keep else None,
    )


def gn_linearize(p: Problem, state, num_nodes: int) -> Linearisation:
    """Gauss–Newton linearisation: ``|r|²``, ``Jᵀr`` and ``JᵀJ`` of the residual ``Uᵀ A``."""
    local = windows(p, state)
    E = _edata_len(p)
    if getattr(p.scheme, "residual_jacobian", None) is not None:
        # The scheme's structured Jacobian (same J and r as jacfwd below,
        # several times cheaper).
        J, r = jax.vmap(
            lambda loc, h: p.scheme.residual_jacobian(loc, h, p.metric, p.U)
        )(local, p.h)
    else:

        def res(x, loc, h):
            r = p.scheme.element_residual(
                p.scheme.retract_local(loc, x), h, p.metric, p.U
            )
            return r, r

        z = _zeros_local(p, E, _dtype(p))
        J, r = jax.vmap(jax.jacfwd(res, has_aux=True))(z, local, p.h)
    J = J.reshape(E, r.shape[1], -1)
    H = jnp.einsum("emi,emj->eij", J, J)
    gl = jnp.einsum("emi,em->ei", J, r)
    return assemble(p, jnp.sum(r * r), H, gl, num_nodes)


def newton_linearize(
    p: Problem, state, num_nodes: int, with_hessian: bool = True, keep: bool = False
) -> Linearisation:
    """Exact linearisation: energy, gradient and (``with_hessian``) the exact Hessian.

    Without the Hessian the operator is zero (the caller wants the gradient).
    ``keep`` (static): also the unmasked element terms (:class:`Linearisation`).
    """
    local = windows(p, state)
    E = _edata_len(p)
    if with_hessian and getattr(p.scheme, "energy_hessian", None) is not None:
        # The scheme's structured Hessian (equal to jax.hessian below, a
        # fraction of the cost).
        e_val, gl, H = jax.vmap(
            lambda loc, h: p.scheme.energy_hessian(loc, h, p.metric)
        )(local, p.h)
        return assemble(p, jnp.sum(e_val), H, gl, num_nodes, keep)

    def en(x, loc, h):
        return p.scheme.element_energy(p.scheme.retract_local(loc, x), h, p.metric)

    z = _zeros_local(p, E, _dtype(p))
    e_val, gl = jax.vmap(jax.value_and_grad(en))(z, local, p.h)
    gl = gl.reshape(E, -1)
    if with_hessian:
        H = jax.vmap(jax.hessian(en))(z, local, p.h).reshape(E, gl.shape[1], -1)
    else:
        H = jnp.zeros((E, gl.shape[1], gl.shape[1]), gl.dtype)
    return assemble(p, jnp.sum(e_val), H, gl, num_nodes, keep)


def _secant_direction(psolve, g, S, Y, rho):
    """``−H⁻¹g`` for the L-BFGS inverse with initial matrix ``(JᵀJ)⁻¹`` (two-loop recursion).

    ``S``, ``Y``: ``(memory, N, b)`` steps and gradient changes, newest first;
    ``rho``: ``1 / sᵀy``, 0 for an empty slot (which makes it a no-op).
    """
    q, a = g, []
    for i in range(S.shape[0]):  # newest to oldest
        a.append(rho[i] * jnp.sum(S[i] * q))
        q = q - a[i] * Y[i]
    r = psolve(q)
    for i in reversed(range(S.shape[0])):  # oldest to newest
        r = r + S[i] * (a[i] - rho[i] * jnp.sum(Y[i] * r))
    return -r


_MAX_TRIALS = 31  # line-search trials per step: steps down to 2⁻³⁰ of the full one


class Secants(eqx.Module):
    """Secant pairs kept by Gauss–Newton, newest first (empty for Newton)."""

    S: Array  # (memory, N, b) steps
    Y: Array  # (memory, N, b) gradient changes along them
    rho: Array  # (memory,) 1 / sᵀy, 0 for an empty slot


class SolverState(eqx.Module):
    """The loop's state besides the iterate itself."""

    lin: Linearisation  # at x (the last accepted trial, or the polishing step taken)
    value: Array  # merit at x
    step: Array  # the full step (search direction) from x
    dec: Array  # decrement at x (the stopping test's quantity)
    ok: Array  # the step is finite
    memory: Secants
    alpha: Array  # length of the next trial along `step`
    trials: Array  # trials of the current line search so far
    it: Array  # accepted steps
    first: Array  # nothing evaluated yet: the next trial is x itself
    polish: Array  # the stopping test passed: the next trial is the polishing step
    converged: Array
    stalled: Array
    done: Array
    E_out: Array  # energy at the returned point (differs from lin after polishing)
    thr: Array  # stopping threshold (set from the first evaluation)
    E0: Array  # energy at the warm start
    history: Array  # energy at each accepted point, NaN after
    evaluations: Array  # linearisations so far (passes of the loop)


class _BacktrackingDescent(eqx.Module):
    """A line-search descent on a banded model; each ``step`` evaluates one trial point.

    A step retracts the accepted point x along its search direction by the
    current trial length and linearises there: the linearisation is the only
    element kernel in the loop, traced once, and an accepted trial's
    linearisation is the next iteration's, so a step accepted at full length
    costs one evaluation. The first step evaluates the warm start itself. A
    rejected trial halves the length (Armijo on the merit, and a strict
    decrease, so that a trial too short to change the merit is no step); a
    step corrected by secant pairs is not shortened: if rejected, the pairs
    are dropped and the plain step is tried instead. After ``_MAX_TRIALS``
    trials of the plain step the run counts as stalled. Once the decrement at x passes
    the threshold, one more step evaluates the full step from x and takes it
    if it does not raise the merit (the polishing step), and the loop ends.

    Subclasses give :meth:`linearize`, :meth:`merit`, :meth:`direction`,
    :meth:`slope` and :meth:`slack`; ``memory`` is the number of secant pairs.
    """

    memory: eqx.AbstractVar[int]

    def linearize(self, p: Problem, state, num_nodes: int) -> Linearisation:
        raise NotImplementedError

    def merit(self, lin: Linearisation):
        raise NotImplementedError

    def direction(self, lin: Linearisation, memory: Secants, eps):
        """``(step, ok, dec)`` at ``lin``."""
        raise NotImplementedError

    def slope(self, value, dec):
        """Directional derivative of the merit along the full step."""
        raise NotImplementedError

    def slack(self, value, thr, eps):
        """How far the polishing step may raise the merit."""
        raise NotImplementedError

    def init(self, p: Problem, y0, num_nodes: int, history_len: int) -> SolverState:
        """The state before the first step: nothing evaluated, the warm start ``y0`` next."""
        dtype = _dtype(p)
        b, mem = p.scheme.nvar, self.memory
        inf = jnp.asarray(jnp.inf, dtype)
        zeros = jnp.zeros((num_nodes, b), dtype)
        no = jnp.asarray(False)
        blocks = jnp.zeros((num_nodes, b, b), dtype)
        lower = tuple(
            jnp.zeros((num_nodes - k, b, b), dtype) for k in range(1, p.scheme.width)
        )
        elements = None
        if getattr(self, "keep_elements", False):
            wb = p.scheme.width * b
            E = _edata_len(p)
            elements = (jnp.zeros((E, wb), dtype), jnp.zeros((E, wb, wb), dtype))
        return SolverState(
            lin=Linearisation(inf, zeros, BandedOperator(blocks, lower), elements),
            value=inf,
            step=zeros,
            dec=inf,
            ok=jnp.asarray(True),
            memory=Secants(
                jnp.zeros((mem, num_nodes, b), dtype),
                jnp.zeros((mem, num_nodes, b), dtype),
                jnp.zeros((mem,), dtype),
            ),
            alpha=jnp.asarray(1.0, dtype),
            trials=jnp.asarray(0, jnp.int32),
            it=jnp.asarray(0, jnp.int32),
            first=jnp.asarray(True),
            polish=no,
            converged=no,
            stalled=no,
            done=no,
            E_out=inf,
            thr=inf,
            E0=inf,
            history=jnp.full((history_len,), jnp.nan, dtype),
            evaluations=jnp.asarray(0, jnp.int32),
        )

    def _update_memory(self, c: SolverState, trial_lin, accept, reset, it, eps):
        if self.memory == 0:
            return c.memory
        # Secant pair of the step just taken: positive curvature above the
        # energy's rounding, never the first step's (long, out of the warm
        # start, its pair averages the curvature over a nonlinear stretch).
        M = c.memory
        s = c.alpha * c.step
        y = trial_lin.gradient - c.lin.gradient
        sy = jnp.sum(s * y)
        good = (
            accept
            & (it > 1)
            & jnp.isfinite(sy)
            & (sy > 1e2 * eps * jnp.abs(c.lin.energy))
        )

        def push(new, old):
            return jnp.where(good, jnp.concatenate([new[None], old[:-1]]), old)

        S, Y = push(s, M.S), push(y, M.Y)
        rho = push(1 / jnp.where(good, sy, 1), M.rho)
        return Secants(*(jnp.where(reset, 0, a) for a in (S, Y, rho)))

    def step(
        self, p: Problem, y, c: SolverState, threshold: Callable, max_iters, num_nodes
    ):
        """One pass: evaluate the trial ``retract(y, α·step)``, accept or shorten, new direction."""
        eps = jnp.finfo(_dtype(p)).eps
        trial = p.scheme.retract(y, c.alpha * c.step)
        tl = self.linearize(p, trial, num_nodes)
        vt = self.merit(tl)
        vt = jnp.where(jnp.isfinite(vt), vt, jnp.inf)
        has_pairs = jnp.any(c.memory.rho > 0)
        armijo = (
            (vt <= c.value + 1e-4 * c.alpha * self.slope(c.value, c.dec))
            & (vt < c.value)
            & c.ok
            # A corrected step must also earn a quarter of the reduction its
            # model predicts (the decrement): the secant pairs must help.
            & (~has_pairs | (c.value - vt >= 0.25 * c.dec))
        )
        polish_ok = c.polish & (vt <= c.value + self.slack(c.value, c.thr, eps)) & c.ok
        search = ~c.first & ~c.polish
        accept = c.first | (search & armijo)  # a new iterate, linearised
        # A corrected step is taken at full length or not at all: if it is
        # rejected, the pairs are dropped and the plain step is tried from x.
        reset = search & ~armijo & has_pairs
        failed = search & ~armijo & ~has_pairs & ((c.trials + 1 >= _MAX_TRIALS) | ~c.ok)
        stalled = failed

        it = c.it + (accept & ~c.first)
        thr = jnp.where(c.first, threshold(tl.energy), c.thr)
        memory = self._update_memory(c, tl, accept, reset, it, eps)

        # The direction at the (new or same) point: one factorisation per pass.
        lin = jax.tree.map(lambda u, v: jnp.where(accept, u, v), tl, c.lin)
        value = jnp.where(accept, vt, c.value)
        step, ok, dec = self.direction(lin, memory, eps)
        # A polishing step taken: the loop ends with the linearisation at the
        # point returned (its gradient and matrix are what callers reuse).
        lin = jax.tree.map(lambda u, v: jnp.where(polish_ok, u, v), tl, lin)
        keep = ~(accept | reset)
        step, ok, dec = (
            jnp.where(keep, a, b) for a, b in ((c.step, step), (c.ok, ok), (c.dec, dec))
        )
        converged = accept & (dec <= thr) & jnp.isfinite(dec) & jnp.isfinite(lin.energy)
        y = jax.tree.map(lambda u, v: jnp.where(accept | polish_ok, u, v), trial, y)
        shorten = search & ~armijo & ~failed & ~reset
        capped = accept & ~converged & (it >= max_iters)
        return y, SolverState(
            lin=lin,
            value=value,
            step=step,
            dec=dec,
            ok=ok,
            memory=memory,
            alpha=jnp.where(shorten, 0.5 * c.alpha, jnp.ones_like(c.alpha)),
            trials=jnp.where(shorten, c.trials + 1, 0),
            it=it,
            first=jnp.zeros_like(c.first),
            polish=converged,
            converged=converged | c.converged,
            stalled=stalled,
            done=c.polish | stalled | capped,
            E_out=jnp.where(polish_ok, tl.energy, lin.energy),
            thr=thr,
            E0=jnp.where(c.first, tl.energy, c.E0),
            history=jnp.where(accept, c.history.at[it].set(tl.energy), c.history),
            evaluations=c.evaluations + 1,
        )

    def terminate(self, c: SolverState):
        """``(done, result)``."""
        result = RESULTS.where(
            c.converged,
            RESULTS.successful,
            RESULTS.where(c.stalled, RESULTS.stalled, RESULTS.max_steps_reached),
        )
        return c.done, result


class GaussNewton(_BacktrackingDescent):
    """Gauss–Newton with a secant curvature correction, a banded Cholesky and Armijo backtracking.

    The direction is ``−H̃⁻¹g``, ``H̃`` the L-BFGS update of ``JᵀJ`` by the
    last ``memory`` accepted (step, gradient change) pairs of positive
    curvature, never the first step's: close to plain Gauss–Newton where
    ``JᵀJ`` models the Hessian well, much faster where the residual's own
    curvature cancels or adds to it. A corrected step is taken at full length
    and only if it gains a quarter of its predicted reduction; otherwise the
    pairs are dropped and the plain step is tried from the same point (with
    backtracking) before the run can count as stalled. Every step taken
    decreases the energy (the polishing step at convergence may add
    rounding). The merit is the energy; the stopping quantity the decrement
    ``gᵀH̃⁻¹g``, which is also the reduction the model predicts for the full
    step.
    """

    memory: int = eqx.field(static=True, default=5)

    def linearize(self, p, state, num_nodes):
        return gn_linearize(p, state, num_nodes)

    def merit(self, lin):
        return lin.energy

    def direction(self, lin, memory, eps):
        # A tiny relative Marquardt term guards exactly singular directions
        # without moving the converged point.
        fac = lin.operator.damped(100 * eps).cholesky()
        step = _secant_direction(
            fac.solve, lin.gradient, memory.S, memory.Y, memory.rho
        )
        ok = fac.ok & jnp.all(jnp.isfinite(step))
        return step, ok, jnp.abs(jnp.sum(lin.gradient * step))

    def slope(self, value, dec):
        return -dec

    def slack(self, value, thr, eps):
        # Rounding beyond the merit's sum (1e3 ulps) and the stopping tolerance.
        return 1e3 * eps * jnp.abs(value) + thr


class Newton(_BacktrackingDescent):
    """Newton's method on ∇J = 0 with the exact banded Hessian (LDLᵀ, indefinite allowed).

    Globalised by backtracking on the merit ``½|∇J|²`` (the Newton direction
    descends on it), so it converges to stationary points, saddles of the
    indefinite Klein energy included. The stopping quantity is ``|g||H⁻¹g|``.
    """

    memory: int = eqx.field(static=True, default=0)
    #: the linearisations also hold the element terms (static).
    keep_elements: bool = eqx.field(static=True, default=False)

    def linearize(self, p, state, num_nodes):
        return newton_linearize(p, state, num_nodes, keep=self.keep_elements)

    def merit(self, lin):
        return 0.5 * jnp.sum(lin.gradient * lin.gradient)

    def direction(self, lin, memory, eps):
        step, ok = lin.operator.damped(100 * eps).solve(-lin.gradient)
        ok = ok & jnp.all(jnp.isfinite(step))
        # Indefinite H (saddles): gᵀH⁻¹g can vanish far from a stationary
        # point; its Cauchy–Schwarz bound |g||H⁻¹g| vanishes only at one.
        g = lin.gradient
        return step, ok, jnp.sqrt(jnp.sum(g * g) * jnp.sum(step * step))

    def slope(self, value, dec):
        return -2 * value

    def slack(self, value, thr, eps):
        return 1e3 * eps * jnp.abs(value)


def _batched_with(tree, refs):
    """``tree`` unchanged, every array leaf made to depend on the values in ``refs``.

    Under ``jax.vmap`` a while loop finds which carries are batched by
    batching its body again until nothing changes, and once more for the
    result: a carry that starts unbatched (a counter, an empty linearisation)
    and becomes batched costs one more trace of the body. A carry that
    depends on a batched input is batched from the start. The dependency is
    ``select(p, x, x)``, which XLA folds to ``x``: the compiled program is
    the same.
    """
    floats = [
        x
        for x in jax.tree.leaves(refs)
        if isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating)
    ]
    if not floats:
        return tree
    nan = [jnp.isnan(jnp.ravel(x)[0]) for x in floats]
    p = functools.reduce(jnp.logical_or, [n | ~n for n in nan])

    def depend(x):
        if not isinstance(x, jax.Array):
            return x
        return jax.lax.select(jnp.broadcast_to(p, x.shape), x, x)

    return jax.tree.map(depend, tree)


def iterative_solve(
    solver: _BacktrackingDescent,
    p: Problem,
    y0,
    num_nodes: int,
    max_iters,
    threshold: Callable,
    history_len: int,
):
    """Run ``solver`` from ``y0`` until it terminates.

    Args:
        max_iters: iteration cap (a traced integer is fine).
        threshold: ``threshold(E0) -> thr``, the stopping threshold from the
            warm start's energy.
        history_len: length of ``info["energy_history"]`` (static, at least
            ``max_iters + 1``).

    Returns:
        ``(y, info, lin)``: the solution, its statistics and the
        :class:`Linearisation` at ``y``.
    """
    c0 = solver.init(p, y0, num_nodes, history_len)
    y0, c0 = _batched_with((y0, c0), (y0, p))

    def body(carry):
        y, c = carry
        return solver.step(p, y, c, threshold, max_iters, num_nodes)

    y, c = jax.lax.while_loop(
        lambda carry: ~solver.terminate(carry[1])[0], body, (y0, c0)
    )
    g = c.lin.gradient
    info = {
        "iterations": c.it,
        "converged": c.converged,
        "energy": c.E_out,
        "grad_norm": jnp.sqrt(jnp.sum(g * g)),
        "decrement": c.dec,
        "stalled": c.stalled,
        "energy_history": c.history,
        "warm_start_energy": c.E0,
        "evaluations": c.evaluations,
    }
    return y, info, c.lin


def hessian_inertia(p: Problem, operator: BandedOperator):
    """Inertia of the exact Hessian over the free variables (paper Remark 4.1).

    ``operator``: the masked exact Hessian; its identity rows (the fixed
    variables) are not counted.
    """
    n_pos, n_neg, n_zero = operator.inertia()
    fixed = jnp.sum(~p.mask).astype(jnp.int32)
    return n_pos - fixed, n_neg, n_zero
