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

__all__ = ["Problem", "assemble_vector", "gauss_newton", "hessian_inertia", "newton"]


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


def assemble_vector(p: Problem, gl: Array, num_nodes: int) -> Array:
    """Element vectors (E, w·b) → node vector (N, b), zero on the fixed variables."""
    w, b = p.scheme.width, p.scheme.nvar
    gl = gl.reshape(gl.shape[0], w, b)
    e = jnp.arange(gl.shape[0])
    g = jnp.zeros((num_nodes, b), gl.dtype)
    for i in range(w):
        g = g.at[e + i].add(gl[:, i])
    return g * p.mask.astype(gl.dtype)


def _assemble(p: Problem, H: Array, gl: Array, num_nodes: int):
    """Element matrices (E, w·b, w·b) and vectors (E, w·b) → banded blocks + gradient."""
    w, b = p.scheme.width, p.scheme.nvar
    E = H.shape[0]
    H = H.reshape(E, w, b, w, b)
    e = jnp.arange(E)
    g = assemble_vector(p, gl, num_nodes)
    D = jnp.zeros((num_nodes, b, b), H.dtype)
    L1 = jnp.zeros((num_nodes - 1, b, b), H.dtype)
    for i in range(w):
        D = D.at[e + i].add(H[:, i, :, i, :])
        if i + 1 < w:
            L1 = L1.at[e + i].add(H[:, i + 1, :, i, :])
    Ls = [L1]
    if w == 3:
        L2 = jnp.zeros((num_nodes - 2, b, b), H.dtype).at[e].add(H[:, 2, :, 0, :])
        Ls.append(L2)
    # Masking: fixed variables get identity rows/columns (and zero gradient).
    m = p.mask.astype(H.dtype)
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
    state: object  # the accepted point x
    E: Array  # energy at x
    value: Array  # merit at x (the energy, or ½|∇J|² for Newton)
    g: Array  # gradient at x
    step: Array  # the full step (search direction) from x
    dec: Array  # decrement at x (the stopping test's quantity)
    ok: Array  # the step is finite
    S: Array  # (MEMORY, N, b) secant steps, newest first
    Y: Array  # (MEMORY, N, b) gradient changes along them
    rho: Array  # (MEMORY,) 1 / sᵀy, 0 for an empty slot
    D: Array  # banded matrix at x (masked, undamped)
    Ls: list
    alpha: Array  # length of the next trial along `step`
    trials: Array  # trials of the current line search so far
    it: Array  # accepted steps
    first: Array  # nothing evaluated yet: the next trial is x itself
    polish: Array  # the stopping test passed: the next trial is the polishing step
    converged: Array
    stalled: Array
    done: Array
    thr: Array  # stopping threshold (set from the first evaluation)
    E0: Array  # energy at the warm start
    history: Array  # (max_iters + 1,) energy at each accepted point, NaN after
    evaluations: Array  # linearisations so far (passes of the loop)


_MAX_TRIALS = 31  # line-search trials per step: steps down to 2⁻³⁰ of the full one


def _run(p, state0, num_nodes, max_iters, threshold, linearize, newton_merit):
    """One loop for Gauss–Newton and Newton: each pass evaluates one trial point.

    A pass retracts the accepted point x along its step by the current trial
    length and linearises there (energy, banded matrix, gradient): the
    linearisation is the only element kernel in the loop, traced once, and an
    accepted trial's linearisation is the next iteration's, so a step accepted
    at full length costs one kernel evaluation. The first pass evaluates the
    warm start itself (a zero step). A rejected trial halves the length (Armijo
    on the merit); after ``_MAX_TRIALS`` the secant pairs are dropped and the
    plain step retried, then the run counts as stalled. Once the decrement at x
    passes the test, one more pass evaluates the full step from x and takes it
    if it does not raise the merit (the polishing step), and the loop ends.

    Args:
        threshold: ``threshold(E0) -> thr``, the stopping threshold from the
            warm start's energy.
        linearize: ``x -> (E, D, Ls, g)``, masked banded blocks.
        newton_merit: Newton (merit ½|g|², indefinite LDLᵀ solve, no secant
            pairs) instead of Gauss–Newton (merit E, Cholesky, secant pairs).

    Returns:
        ``(state, info, (D, Ls))``, the blocks at the returned state except
        after a polishing step (then at the point before it).
    """
    dtype = _dtype(p)
    eps = jnp.finfo(dtype).eps
    b = p.scheme.nvar
    mem = 0 if newton_merit else MEMORY

    def direction(D, Ls, g, S, Y, rho):
        if newton_merit:
            step, ok = _solve(_damp(D, 100 * eps), Ls, -g, False)
        else:
            psolve, ok = _spd_factor(_damp(D, 100 * eps), Ls)
            step = _secant_direction(psolve, g, S, Y, rho)
        ok = ok & jnp.all(jnp.isfinite(step))
        if newton_merit:
            # Indefinite H (saddles): gᵀH⁻¹g can vanish far from a stationary
            # point; its Cauchy–Schwarz bound |g||H⁻¹g| vanishes only at one.
            dec = jnp.sqrt(jnp.sum(g * g) * jnp.sum(step * step))
        else:
            dec = jnp.abs(jnp.sum(g * step))  # gᵀH̃⁻¹g
        return step, ok, dec

    def body(c):
        trial = p.scheme.retract(c.state, c.alpha * c.step)
        Et, Dt, Lst, gt = linearize(trial)
        vt = 0.5 * jnp.sum(gt * gt) if newton_merit else Et
        vt = jnp.where(jnp.isfinite(vt), vt, jnp.inf)
        slope = -2 * c.value if newton_merit else -c.dec
        # Strictly below as well: a trial too short to change the merit must
        # not count as a step.
        armijo = (vt <= c.value + 1e-4 * c.alpha * slope) & (vt < c.value) & c.ok
        # The polishing step may add rounding beyond the merit's sum (1e3
        # ulps), and for Gauss–Newton up to the stopping tolerance.
        slack = 1e3 * eps * jnp.abs(c.value) + (0 if newton_merit else c.thr)
        polish_ok = c.polish & (vt <= c.value + slack) & c.ok
        search = ~c.first & ~c.polish
        accept = c.first | (search & armijo)  # a new iterate, linearised
        last_trial = c.trials + 1 >= _MAX_TRIALS
        failed = search & ~armijo & (last_trial | ~c.ok)
        has_pairs = jnp.any(c.rho > 0)
        reset = failed & has_pairs  # retry the plain step from x
        stalled = failed & ~has_pairs

        it = c.it + (accept & ~c.first)
        thr = jnp.where(c.first, threshold(Et), c.thr)
        if newton_merit:
            S, Y, rho = c.S, c.Y, c.rho
        else:
            # Secant pair of the step just taken: positive curvature above the
            # energy's rounding, never the first step's (long, out of the warm
            # start, its pair averages the curvature over a nonlinear stretch).
            s = c.alpha * c.step
            y = gt - c.g
            sy = jnp.sum(s * y)
            good = (
                accept & (it > 1) & jnp.isfinite(sy) & (sy > 1e2 * eps * jnp.abs(c.E))
            )
            S = jnp.where(good, jnp.concatenate([s[None], c.S[:-1]]), c.S)
            Y = jnp.where(good, jnp.concatenate([y[None], c.Y[:-1]]), c.Y)
            inv = 1 / jnp.where(good, sy, 1)
            rho = jnp.where(good, jnp.concatenate([inv[None], c.rho[:-1]]), c.rho)
            S, Y, rho = (jnp.where(reset, 0, a) for a in (S, Y, rho))

        # The direction at the (new or same) point: one factorisation per pass.
        sel = lambda a, b: jax.tree.map(lambda u, v: jnp.where(accept, u, v), a, b)  # noqa: E731
        D, Ls, g, E = sel((Dt, Lst, gt, Et), (c.D, c.Ls, c.g, c.E))
        value = jnp.where(accept, vt, c.value)
        step, ok, dec = direction(D, Ls, g, S, Y, rho)
        keep_dir = ~(accept | reset)
        step, ok, dec = (
            jnp.where(keep_dir, a, b)
            for a, b in ((c.step, step), (c.ok, ok), (c.dec, dec))
        )
        converged = accept & (dec <= thr) & jnp.isfinite(dec) & jnp.isfinite(E)

        state = jax.tree.map(
            lambda u, v: jnp.where(accept | polish_ok, u, v), trial, c.state
        )
        E_out = jnp.where(polish_ok, Et, E)
        history = jnp.where(accept, c.history.at[it].set(Et), c.history)
        shorten = search & ~armijo & ~failed
        alpha = jnp.where(shorten, 0.5 * c.alpha, jnp.ones_like(c.alpha))
        trials = jnp.where(shorten, c.trials + 1, 0)
        done = c.polish | stalled | (accept & ~converged & (it >= max_iters))
        return _Carry(
            state=state,
            E=E_out,
            value=value,
            g=g,
            step=step,
            dec=dec,
            ok=ok,
            S=S,
            Y=Y,
            rho=rho,
            D=D,
            Ls=Ls,
            alpha=alpha,
            trials=trials,
            it=it,
            first=jnp.zeros_like(c.first),
            polish=converged,
            converged=converged | c.converged,
            stalled=stalled,
            done=done,
            thr=thr,
            E0=jnp.where(c.first, Et, c.E0),
            history=history,
            evaluations=c.evaluations + 1,
        )

    def cond(c):
        return ~c.done

    inf = jnp.asarray(jnp.inf, dtype)
    zeros = jnp.zeros((num_nodes, b), dtype)
    no = jnp.asarray(False)
    init = _Carry(
        state0,
        inf,
        inf,
        zeros,
        zeros,
        inf,
        jnp.asarray(True),
        jnp.zeros((mem, num_nodes, b), dtype),
        jnp.zeros((mem, num_nodes, b), dtype),
        jnp.zeros((mem,), dtype),
        jnp.zeros((num_nodes, b, b), dtype),
        [jnp.zeros((num_nodes - k, b, b), dtype) for k in range(1, p.scheme.width)],
        jnp.asarray(1.0, dtype),
        jnp.asarray(0, jnp.int32),
        jnp.asarray(0, jnp.int32),
        jnp.asarray(True),
        no,
        no,
        no,
        no,
        inf,
        inf,
        jnp.full((max_iters + 1,), jnp.nan, dtype),
        jnp.asarray(0, jnp.int32),
    )
    c = jax.lax.while_loop(cond, body, init)
    info = {
        "iterations": c.it,
        "converged": c.converged,
        "energy": c.E,
        "grad_norm": jnp.sqrt(jnp.sum(c.g * c.g)),
        "decrement": c.dec,
        "stalled": c.stalled,
        "energy_history": c.history,
        "warm_start_energy": c.E0,
        "evaluations": c.evaluations,
    }
    return c.state, info, (c.D, c.Ls)


def gauss_newton(p: Problem, state0, num_nodes: int, max_iters: int, threshold):
    """Gauss–Newton with a secant curvature correction, a banded solve and Armijo backtracking.

    The direction is ``−H̃⁻¹g``, ``H̃`` the L-BFGS update of ``JᵀJ`` by the
    last ``MEMORY`` accepted (step, gradient change) pairs of positive
    curvature, never the first step's: close to plain Gauss–Newton where
    ``JᵀJ`` models the Hessian well, much faster where the residual's own
    curvature cancels part of it. If a corrected step finds no sufficient
    decrease, the pairs are dropped and the plain step is tried from the same
    point before the run counts as stalled. Every step taken decreases the
    energy (the polishing step at convergence may add rounding). Stops when
    the decrement ``gᵀH̃⁻¹g`` is at most ``threshold(E0)``.
    """
    lin = lambda s: _gn_linearize(p, s, num_nodes)  # noqa: E731
    return _run(p, state0, num_nodes, max_iters, threshold, lin, False)


def newton(p: Problem, state0, num_nodes: int, max_iters: int, threshold):
    """Newton's method on ∇J = 0 with the exact banded Hessian (LDLᵀ, indefinite ok).

    Globalised by backtracking on the merit ``½|∇J|²`` (the Newton direction
    descends on it), so it converges to stationary points, saddles of the
    indefinite Klein energy included. Stops when ``|g||H⁻¹g|`` is at most
    ``threshold(E0)``.
    """
    lin = lambda s: _newton_linearize(p, s, num_nodes)  # noqa: E731
    return _run(p, state0, num_nodes, max_iters, threshold, lin, True)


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
