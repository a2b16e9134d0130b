"""Banded Gauss–Newton and Newton on a discretised trajectory, in ``lax.while_loop``.

A *scheme* (``_hermite.HermiteScheme``, ``_fd.FDScheme``) describes the problem
as elements, each coupling ``width`` consecutive nodes with ``nvar`` variables
per node. Element Jacobians or Hessians (the scheme's structured ones where it
has them, else ``vmap`` of ``jacfwd`` / ``hessian``) are assembled into a block-banded matrix: block-tridiagonal for
``width = 2``, block-pentadiagonal (regrouped into pairs) for ``width = 3``.
A block-banded Cholesky (or LDLᵀ for Newton at saddles) solves it in O(N);
no dense N x N matrix exists anywhere on this path. Gauss–Newton corrects
``JᵀJ`` with secant pairs of its last iterations (positive curvature, never
the first step's; L-BFGS with ``(JᵀJ)⁻¹`` as the initial inverse), which costs
a few dot products and no new derivatives.

Fixed variables (keyframe poses, prescribed end twists) are masked: their rows
and columns become identity rows with zero right-hand side.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from se3jax import _banded as bd

__all__ = ["Problem", "gauss_newton", "hessian_inertia", "newton"]


class Problem(NamedTuple):
    """A discretised trajectory problem (all arrays; the scheme is static)."""

    scheme: object
    metric: object
    h: object  # per-element data (leading axis E): step lengths, weights, ...
    mask: Bool[Array, "Nn b"]  # True where a variable is free
    U: Float[Array, "6 6"] | None  # W = U Uᵀ (Gauss–Newton only)


def _edata_len(p: Problem) -> int:
    return jax.tree.leaves(p.h)[0].shape[0]


def _dtype(p: Problem):
    return jax.tree.leaves(p.h)[0].dtype


def _zeros_local(p: Problem, E: int, dtype):
    return jnp.zeros((E, p.scheme.width, p.scheme.nvar), dtype)


def _windows(p: Problem, state):
    return p.scheme.windows(state)


def energy(p: Problem, state) -> Float[Array, ""]:
    """Total discrete energy (any metric)."""
    local = _windows(p, state)
    return jnp.sum(
        jax.vmap(lambda loc, h: p.scheme.element_energy(loc, h, p.metric))(local, p.h)
    )


def _assemble(p: Problem, H: Array, gl: Array, num_nodes: int):
    """Element matrices (E, w·b, w·b) and vectors (E, w·b) → banded blocks + gradient."""
    w, b = p.scheme.width, p.scheme.nvar
    E = H.shape[0]
    H = H.reshape(E, w, b, w, b)
    gl = gl.reshape(E, w, b)
    e = jnp.arange(E)
    g = jnp.zeros((num_nodes, b), H.dtype)
    D = jnp.zeros((num_nodes, b, b), H.dtype)
    L1 = jnp.zeros((num_nodes - 1, b, b), H.dtype)
    for i in range(w):
        g = g.at[e + i].add(gl[:, i])
        D = D.at[e + i].add(H[:, i, :, i, :])
        if i + 1 < w:
            L1 = L1.at[e + i].add(H[:, i + 1, :, i, :])
    Ls = [L1]
    if w == 3:
        L2 = jnp.zeros((num_nodes - 2, b, b), H.dtype).at[e].add(H[:, 2, :, 0, :])
        Ls.append(L2)
    # Masking: fixed variables get identity rows/columns and zero gradient.
    m = p.mask.astype(H.dtype)
    g = g * m
    D = D * m[:, :, None] * m[:, None, :] + jax.vmap(jnp.diag)(1 - m)
    Ls = [
        Lk * m[k:, :, None] * m[: m.shape[0] - k, None, :] for k, Lk in enumerate(Ls, 1)
    ]
    return D, Ls, g


def _solve(D, Ls, rhs, spd: bool):
    """Solve the banded system; returns (x, ok)."""
    n = D.shape[0]
    if len(Ls) == 2 and not spd:
        D2, L2b = bd.group_pairs(D, Ls[0], Ls[1])
        x2 = bd.block_tridiag_solve(D2, L2b, bd.group_rhs(rhs))
        return bd.ungroup(x2, n), jnp.all(jnp.isfinite(x2))
    if spd:
        solve, ok = _spd_factor(D, Ls)
        return solve(rhs), ok
    x = bd.block_tridiag_solve(D, Ls[0], rhs)
    return x, jnp.all(jnp.isfinite(x))


def _spd_factor(D, Ls):
    """Banded Cholesky, once; returns ``(solve, ok)`` for any number of right-hand sides."""
    n = D.shape[0]
    if len(Ls) == 2:
        D2, L2 = bd.group_pairs(D, Ls[0], Ls[1])
        C, S, ok = bd.block_tridiag_cholesky(D2, L2)
        return (
            lambda r: bd.ungroup(
                bd.block_tridiag_cholesky_solve(C, S, bd.group_rhs(r)), n
            )
        ), ok
    C, S, ok = bd.block_tridiag_cholesky(D, Ls[0])
    return (lambda r: bd.block_tridiag_cholesky_solve(C, S, r)), ok


MEMORY = 5  # secant pairs kept by Gauss–Newton's curvature correction


def _secant_direction(psolve, g, S, Y, rho):
    """``−H⁻¹g`` for the L-BFGS inverse with initial matrix ``(JᵀJ)⁻¹`` (two-loop recursion).

    ``S``, ``Y``: ``(MEMORY, N, b)`` steps and gradient changes, newest first;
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


def _gn_linearize(p: Problem, state, num_nodes: int):
    local = _windows(p, state)
    E = _edata_len(p)
    dtype = _dtype(p)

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

        z = _zeros_local(p, E, dtype)
        J, r = jax.vmap(jax.jacfwd(res, has_aux=True))(z, local, p.h)
    J = J.reshape(E, r.shape[1], -1)
    H = jnp.einsum("emi,emj->eij", J, J)
    gl = jnp.einsum("emi,em->ei", J, r)
    D, Ls, g = _assemble(p, H, gl, num_nodes)
    return jnp.sum(r * r), D, Ls, g


def _newton_linearize(p: Problem, state, num_nodes: int, with_hessian: bool = True):
    local = _windows(p, state)
    E = _edata_len(p)
    dtype = _dtype(p)

    if with_hessian and getattr(p.scheme, "energy_hessian", None) is not None:
        # The scheme's structured Hessian (equal to jax.hessian below, a
        # fraction of the cost).
        e_val, gl, H = jax.vmap(
            lambda loc, h: p.scheme.energy_hessian(loc, h, p.metric)
        )(local, p.h)
        D, Ls, g = _assemble(p, H, gl, num_nodes)
        return jnp.sum(e_val), D, Ls, g

    def en(x, loc, h):
        return p.scheme.element_energy(p.scheme.retract_local(loc, x), h, p.metric)

    z = _zeros_local(p, E, dtype)
    e_val, gl = jax.vmap(jax.value_and_grad(en))(z, local, p.h)
    gl = gl.reshape(E, -1)
    if with_hessian:
        H = jax.vmap(jax.hessian(en))(z, local, p.h).reshape(
            E, gl.shape[1], gl.shape[1]
        )
    else:
        H = jnp.zeros((E, gl.shape[1], gl.shape[1]), dtype)
    D, Ls, g = _assemble(p, H, gl, num_nodes)
    return jnp.sum(e_val), D, Ls, g


def _damp(D, mu):
    # Tiny Marquardt term, each variable damped relative to its own curvature:
    # guards exactly singular directions without changing the converged point,
    # and leaves the step invariant to the units of the variables. (Damping by
    # mu·max|diag| was not: with positions in 1e6 units and β scaled by 1e-12,
    # the same problem, translation curvatures sit 1e12 below the rotational
    # ones, the damping swamped them and Gauss–Newton ran 50 iterations without
    # converging where it needs 6; a floor relative to the largest diagonal did
    # the same in float32 once lengths and times were both rescaled.) The
    # absolute floor tiny/eps keeps an exactly zero diagonal damped by a
    # normal number.
    fi = jnp.finfo(D.dtype)
    d = jnp.maximum(jnp.abs(jax.vmap(jnp.diagonal)(D)), fi.tiny / fi.eps)
    return D + mu * jax.vmap(jnp.diag)(d)


class _Carry(NamedTuple):
    state: object
    E: Array  # energy at the last linearisation
    dec: Array  # |gᵀ step| there
    gnorm: Array  # |g| there
    it: Array  # steps taken
    converged: Array
    stalled: Array
    g: Array  # gradient at the last linearisation (secant pairs)
    step: Array  # the step taken from there
    S: Array  # (MEMORY, N, b) secant steps, newest first
    Y: Array  # (MEMORY, N, b) gradient changes along them
    rho: Array  # (MEMORY,) 1 / sᵀy, 0 for an empty slot
    D: Array  # banded matrix of the last linearisation (masked)
    Ls: list
    history: Array  # (max_iters + 1,) energy at each linearisation, NaN after


def _run(p, state0, num_nodes, max_iters, thr, linearize, spd, merit_is_grad):
    """Shared loop: linearise; stop if the decrement passes; else solve, backtrack, step.

    ``converged`` means the stopping test passed at the last linearisation;
    the state returned is that point plus its full step when the step does not
    raise the merit (it only improves it), else the tested point itself. One
    linearisation per iteration (a single copy in the compiled graph).
    """
    eps = jnp.finfo(_dtype(p)).eps
    dtype = _dtype(p)
    # The linearisation and the merit as inner jits: under vmap, batching the
    # while loops re-batches their bodies several times (a fixpoint over which
    # carries are batched, then once more); an inner jit's batched jaxpr is
    # cached, so each is batched once. (Compiled the same: XLA inlines it.)
    linearize = jax.jit(linearize)

    @jax.jit
    def merit(state):
        if merit_is_grad:  # ½|∇J|² (Newton: the direction descends on it)
            _, _, _, g = _newton_linearize(p, state, num_nodes, with_hessian=False)
            return 0.5 * jnp.sum(g * g)
        if p.U is None:
            return energy(p, state)
        local = _windows(p, state)
        r = jax.vmap(lambda loc, h: p.scheme.element_residual(loc, h, p.metric, p.U))(
            local, p.h
        )
        return jnp.sum(r * r)

    def body(c):
        Eval, D, Ls, g = linearize(c.state)
        if merit_is_grad:
            step, ok = _solve(_damp(D, 100 * eps), Ls, -g, spd)
            S, Y, rho = c.S, c.Y, c.rho
        else:
            # Gauss–Newton with a curvature correction: JᵀJ misses the
            # residual's own curvature Σ rᵢ∇²rᵢ, which on large-residual
            # problems cancels most of JᵀJ along a few directions; there
            # plain Gauss–Newton converges linearly at rate up to 0.97
            # (measured: 198 iterations). Secant pairs (step, change of the
            # gradient) of the last iterations correct JᵀJ along exactly
            # those directions (L-BFGS with (JᵀJ)⁻¹ as the initial inverse):
            # 8 iterations on that problem. Where JᵀJ is close to the
            # Hessian the pairs nearly agree with it and change little.
            y = g - c.g
            sy = jnp.sum(c.step * y)
            # A pair above the energy's rounding, with positive curvature,
            # and never the pair of the first step: that step, out of the
            # warm start, is long, and its pair averages the curvature over a
            # nonlinear stretch. On fine meshes, where JᵀJ is already a good
            # model, keeping every pair cost 16 iterations at m = 512 and 44
            # at m = 1024 (3 for plain Gauss–Newton); without the first pair
            # 3 and 4. (A second gate, keeping a pair only where JᵀJ
            # overestimates the curvature along its step, sᵀy ≤ sᵀJᵀJs, changed
            # no iteration count on ParkBrockett problems or fine meshes, but
            # with a coupled LeftInvariant W, where the residual's curvature
            # adds to JᵀJ as often as it cancels it, it threw away the pairs
            # that matter: 17 of 64 random n = 5 sets unconverged at the cap of
            # 50, against a mean of 29 iterations and 5 over 50 without it.)
            good = (c.it > 1) & jnp.isfinite(sy) & (sy > 1e2 * eps * jnp.abs(c.E))
            S = jnp.where(good, jnp.concatenate([c.step[None], c.S[:-1]]), c.S)
            Y = jnp.where(good, jnp.concatenate([y[None], c.Y[:-1]]), c.Y)
            rho = jnp.where(
                good,
                jnp.concatenate([(1 / jnp.where(good, sy, 1))[None], c.rho[:-1]]),
                c.rho,
            )
            psolve, ok = _spd_factor(_damp(D, 100 * eps), Ls)
            step = _secant_direction(psolve, g, S, Y, rho)
            ok = ok & jnp.all(jnp.isfinite(step))
            has_pairs = jnp.any(rho > 0)
        if merit_is_grad:
            # Indefinite H (saddles): gᵀH⁻¹g can vanish far from a stationary
            # point (planar Klein: g is out of plane, H⁻¹g in plane, so
            # gᵀH⁻¹g = 0 exactly while |g| = 753). Use its Cauchy–Schwarz
            # bound |g||H⁻¹g|, which is zero only at a stationary point.
            dec = jnp.sqrt(jnp.sum(g * g) * jnp.sum(step * step))
        else:
            dec = jnp.abs(jnp.sum(g * step))  # the decrement gᵀH̃⁻¹g
        gnorm = jnp.sqrt(jnp.sum(g * g))
        value = 0.5 * jnp.sum(g * g) if merit_is_grad else Eval
        converged = (dec <= thr) & jnp.isfinite(dec) & jnp.isfinite(Eval)
        # Armijo backtracking on the energy (GN) or on ½|g|² (Newton); the
        # GN slope used is half the energy's, which only makes the test laxer.
        slope = -2 * value if merit_is_grad else -dec
        # Strictly below `value` as well: near the optimum a trial so short
        # that the merit does not change at all passed `v <= value + 1e-4·a·slope`
        # once that right-hand side rounded to `value`, and the step was taken,
        # counted and moved nothing, every iteration to the cap, without
        # resetting the secant pairs or reporting a stall. (For Gauss–Newton,
        # short of the stopping test the predicted decrease is above 16 eps
        # of the warm start's energy, so a real step lowers it.)
        armijo = lambda a, v: (v <= value + 1e-4 * a * slope) & (v < value)  # noqa: E731

        # The first pass evaluates the full step (a = 1); a single merit call
        # in the loop body keeps one copy of it in the compiled program.
        def ls_cond(s):
            a, v, k = s
            return (k == 0) | ((k < 31) & ~armijo(a, v) & ~converged)

        def ls_body(s):
            a, _, k = s
            a = jnp.where(k == 0, a, a * 0.5)
            v = merit(p.scheme.retract(c.state, a * step))
            return a, jnp.where(jnp.isfinite(v), v, jnp.inf), k + 1

        alpha, v, _ = jax.lax.while_loop(
            ls_cond, ls_body, (jnp.asarray(1.0, dtype), jnp.asarray(jnp.inf, dtype), 0)
        )
        # Converged: the loop stopped after its first pass, so v is the full step's.
        v1 = v
        # At convergence the full step is still taken when it does not raise
        # the merit: the test passed at c.state, and the energy test alone
        # leaves the state only sqrt(eps)-accurate (fine meshes hit the eps
        # floor), which finite differences of the solution would see.
        # (With slack beyond the rounding of the merit's sum, so that rounding
        # does not decide: 1e3 ulps, plus the stopping tolerance for GN.)
        slack = 1e3 * eps * jnp.abs(value) + (0 if merit_is_grad else thr)
        polish = converged & (v1 <= value + slack)
        take = ok & ((armijo(alpha, v) & ~converged) | polish)
        new_state = jax.tree.map(
            lambda a, b: jnp.where(take, a, b),
            p.scheme.retract(c.state, alpha * step),
            c.state,
        )
        failed = ~converged & ~take
        if merit_is_grad:
            stalled = failed
        else:
            # A nearly flat secant pair can make the corrected step useless
            # (no sufficient decrease in 31 trials): forget the pairs and
            # retry from the same point with plain Gauss–Newton before
            # calling it stalled.
            stalled = failed & ~has_pairs
            reset = failed & has_pairs
            S, Y, rho = (jnp.where(reset, 0, a) for a in (S, Y, rho))
        history = c.history.at[c.it].set(Eval)
        return _Carry(
            new_state,
            Eval,
            dec,
            gnorm,
            c.it + (take & ~converged),
            converged,
            stalled,
            g,
            jnp.where(take, alpha * step, 0),
            S,
            Y,
            rho,
            D,
            Ls,
            history,
        )

    def cond(c):
        return (c.it < max_iters) & ~c.converged & ~c.stalled

    inf = jnp.asarray(jnp.inf, dtype)
    # The banded blocks' shapes, without tracing the linearisation a second
    # time (eval_shape of it doubled the tracing cost of every solver).
    b = p.scheme.nvar
    D0 = jnp.zeros((num_nodes, b, b), dtype)
    Ls0 = [jnp.zeros((num_nodes - k, b, b), dtype) for k in range(1, p.scheme.width)]
    init = _Carry(
        state0,
        inf,
        inf,
        inf,
        jnp.asarray(0, jnp.int32),
        jnp.asarray(False),
        jnp.asarray(False),
        jnp.zeros((num_nodes, b), dtype),
        jnp.zeros((num_nodes, b), dtype),
        jnp.zeros((MEMORY if not merit_is_grad else 0, num_nodes, b), dtype),
        jnp.zeros((MEMORY if not merit_is_grad else 0, num_nodes, b), dtype),
        jnp.zeros((MEMORY if not merit_is_grad else 0,), dtype),
        D0,
        Ls0,
        jnp.full((max_iters + 1,), jnp.nan, dtype),
    )
    c = jax.lax.while_loop(cond, body, init)
    return (
        c.state,
        {
            "iterations": c.it,
            "converged": c.converged,
            "energy": c.E,
            "grad_norm": c.gnorm,
            "decrement": c.dec,
            "stalled": c.stalled,
            "energy_history": c.history,
        },
        (c.D, c.Ls),
    )


def gauss_newton(p: Problem, state0, num_nodes: int, max_iters: int, thr):
    """Gauss–Newton with a secant curvature correction, a banded solve and Armijo backtracking.

    The direction is ``−H̃⁻¹g``, ``H̃`` the L-BFGS update of ``JᵀJ`` by the
    last ``MEMORY`` accepted (step, gradient change) pairs, a pair accepted
    where its curvature ``sᵀy`` is positive, and never the first step's
    (long, out of the warm start): close to plain Gauss–Newton where ``JᵀJ`` models the Hessian
    well, and much faster than it where the residual's own curvature cancels
    much of ``JᵀJ``. If a corrected step finds
    no sufficient decrease, the pairs are dropped and plain Gauss–Newton is
    tried from the same point before the run counts as stalled. A step is
    taken only if it decreases the energy (sufficient decrease along the
    direction; the polishing step at convergence may add rounding). Stops
    when the decrement ``gᵀH̃⁻¹g`` falls below ``thr``.
    """
    lin = lambda s: _gn_linearize(p, s, num_nodes)  # noqa: E731
    return _run(p, state0, num_nodes, max_iters, thr, lin, True, False)


def newton(p: Problem, state0, num_nodes: int, max_iters: int, thr):
    """Newton's method on ∇J = 0 with the exact banded Hessian (LDLᵀ, indefinite ok).

    Globalised by backtracking on the merit ``½|∇J|²`` (the Newton direction is a
    descent direction for it), so it converges to stationary points, saddles of
    the indefinite Klein energy included.
    """
    lin = lambda s: _newton_linearize(p, s, num_nodes)  # noqa: E731
    return _run(p, state0, num_nodes, max_iters, thr, lin, False, True)


def hessian_inertia(p: Problem, state, num_nodes: int, blocks=None):
    """Inertia of the exact Hessian over the free variables (paper Remark 4.1).

    ``blocks``: the masked Hessian blocks if already at hand (Newton's last
    linearisation), else they are computed at ``state``.
    """
    if blocks is None:
        _, D, Ls, _ = _newton_linearize(p, state, num_nodes)
    else:
        D, Ls = blocks
    if len(Ls) == 2:
        D, L = bd.group_pairs(D, Ls[0], Ls[1])
        pad = (D.shape[0] * D.shape[1]) - num_nodes * p.scheme.nvar
    else:
        L, pad = Ls[0], 0
    n_pos, n_neg, n_zero = bd.block_tridiag_inertia(D, L)
    fixed = jnp.sum(~p.mask).astype(jnp.int32) + pad  # identity rows: +1 each
    return n_pos - fixed, n_neg, n_zero
