"""Off-the-shelf optimisers on the same discrete energy: optax L-BFGS, jaxopt LM.

``"lbfgs"`` is optax's L-BFGS (and its zoom line search) preconditioned by the
banded Gauss–Newton matrix: it iterates on whitened tangent coordinates
``z = Lᵀx``, ``JᵀJ = L Lᵀ`` at a base point refreshed every :data:`REFRESH`
iterations. ``"jaxopt-lm"`` works on a flat vector of the free variables, as
tangent coordinates around the warm start (``g = g₀ exp(δ)``, ``V = V₀ + dV``),
the way a JAX user would pose the problem by hand: it builds the dense Jacobian
of the residual by forward mode (no banded structure) and solves LM's damped
normal equations by a dense Cholesky factorisation, the point of comparison for
the banded Gauss–Newton; jaxopt is imported here only, so ``import se3jax``
stays quiet.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax

from se3jax._solver.descent import Problem, energy, gn_linearize, windows

__all__ = ["REFRESH", "solve_external"]

#: L-BFGS iterations between refreshes of its banded preconditioner.
REFRESH = 20


def solve_external(
    p: Problem,
    state0,
    num_nodes: int,
    max_iters,
    solver: str,
    history_len: int,
    threshold: Callable,
):
    """Minimise with optax L-BFGS or jaxopt Levenberg–Marquardt.

    Args:
        p: the problem (SPD metric).
        state0: warm-start state.
        num_nodes: number of nodes (static).
        max_iters: iteration cap (a traced integer is fine).
        solver: ``"lbfgs"`` or ``"jaxopt-lm"``.
        history_len: length of the (NaN) ``energy_history`` (static).
        threshold: ``threshold(E0) -> thr``, the banded solvers' stopping
            threshold on the Gauss–Newton decrement ``gᵀ(JᵀJ)⁻¹g``: L-BFGS
            applies it to its whitened gradient, jaxopt-lm to the decrement
            from its dense ``JᵀJ``.

    Returns:
        ``(state, info)``.
    """
    if solver == "lbfgs":
        return _lbfgs(p, state0, num_nodes, max_iters, threshold, history_len)
    import jaxopt

    b = p.scheme.nvar
    mask = p.mask.reshape(-1)
    free = jnp.flatnonzero(mask, size=mask.shape[0], fill_value=mask.shape[0])
    nfree = jnp.sum(mask)

    def to_state(z):
        x = jnp.zeros(mask.shape[0] + 1, z.dtype).at[free].set(z)[:-1]
        return p.scheme.retract(state0, x.reshape(num_nodes, b))

    # Padded slots (beyond nfree) are dummies; they do not enter the energy.
    z0 = jnp.zeros(mask.shape[0], jax.tree.leaves(p.h)[0].dtype)
    valid = jnp.arange(mask.shape[0]) < nfree
    eps = jnp.finfo(z0.dtype).eps

    def residual(z):
        # Under x64 jaxopt hands back float64 trial points for a float32
        # problem (its damping identity is float64): evaluate in z0's dtype.
        z = z.astype(z0.dtype)
        st = to_state(z)
        local = windows(p, st)
        r = jax.vmap(lambda loc, h: p.scheme.element_residual(loc, h, p.metric, p.U))(
            local, p.h
        )
        # The padded slots as residuals of their own: unit Jacobian columns
        # rather than zero ones, whose damped normal-equation block μI goes
        # singular when μ underflows. They stay 0 (``z1 * valid``).
        return jnp.concatenate([r.reshape(-1), jnp.where(valid, 0, z)])

    # materialize_jac: the dense Jacobian (forward mode) and a Cholesky
    # solve of the damped normal equations, the dense baseline. jaxopt's
    # default is matrix-free CG on JᵀJ products instead.
    lm = jaxopt.LevenbergMarquardt(
        residual,
        maxiter=1,  # unused: the loop below calls ``update`` itself
        tol=1e-300,
        xtol=0.0,
        gtol=0.0,
        jit=True,
        materialize_jac=True,
        solver="cholesky",
    )
    # jaxopt starts increase_factor as the Python int 2; a float keeps it
    # from an integer carry (int32 without x64 overflows at its 2³¹ cap).
    st = lm.init_state(z0)._replace(increase_factor=jnp.asarray(2.0, z0.dtype))
    # The energy is |r|² and jaxopt's value ½|r|²: its gradient Jᵀr and its
    # JᵀJ are the banded Gauss–Newton's, here dense.
    thr = threshold(2 * st.value.astype(z0.dtype))

    def decrement(s):
        # gᵀ(JᵀJ)⁻¹g, the banded solvers' stopping quantity, from the JᵀJ and
        # Jᵀr jaxopt keeps at its current point (a tiny relative Marquardt
        # term for exactly singular directions, as the banded solve has).
        g = s.gradient.astype(z0.dtype)
        A = s.jtj.astype(z0.dtype)
        A = A + 100 * eps * jnp.max(jnp.abs(jnp.diag(A))) * jnp.eye(
            A.shape[0], dtype=A.dtype
        )
        c = jax.scipy.linalg.cho_factor(A)
        return jnp.abs(jnp.sum(g * jax.scipy.linalg.cho_solve(c, g)))

    # jaxopt's own stopping tests are absolute; the custom loop over its
    # update applies the banded solvers' test instead, so all solvers stop alike.

    def body(c):
        z, s, it, _ = c
        dec = decrement(s)
        done = dec <= thr  # tested at the state returned
        z1, s1 = lm.update(z, s)
        # Under x64 jaxopt's update turns a float32 state into float64
        # (float64 constants); the loop carry must keep its dtypes. Its
        # linear solve stays float64 (mixed precision), its residuals not.
        z1, s1 = jax.tree.map(
            lambda a, b: jnp.asarray(a, jnp.result_type(b)), (z1, s1), (z, s)
        )
        z1 = z1 * valid
        z, s = jax.tree.map(lambda a, b: jnp.where(done, a, b), (z, s), (z1, s1))
        return z, s, it + (~done).astype(it.dtype), dec

    def cond(c):
        _, _, it, dec = c
        # A NaN state cannot recover: stop rather than run to the cap.
        return (it < max_iters) & ~(dec <= thr) & ~jnp.isnan(dec)

    init = (z0, st, jnp.asarray(0, jnp.int32), jnp.asarray(jnp.inf, z0.dtype))
    z, s, it, _ = jax.lax.while_loop(cond, body, init)

    dec = decrement(s)
    g = s.gradient.astype(z0.dtype)
    state = to_state(z)
    return state, {
        "iterations": it,
        "converged": (dec <= thr) & jnp.isfinite(dec),
        "energy": 2 * s.value.astype(z0.dtype),
        "grad_norm": jnp.sqrt(jnp.sum(g * g)),
        "decrement": dec,
        "stalled": jnp.asarray(False),
        "energy_history": jnp.full((history_len,), jnp.nan, z.dtype),
    }


def _lbfgs(p: Problem, state0, num_nodes: int, max_iters, threshold, history_len):
    """optax L-BFGS, preconditioned by the banded Gauss–Newton matrix.

    With ``JᵀJ = L Lᵀ`` at a base point (one banded Cholesky), L-BFGS works on
    ``z = Lᵀ x``, ``x`` the tangent coordinates around the base: the energy's
    Hessian in ``z`` is close to the identity whatever the mesh, where in ``x``
    its condition grows like m⁴. Every :data:`REFRESH` iterations the base
    moves to the current point and the factor is recomputed there (L-BFGS
    restarts with it), so a Hessian that changes along the way stays whitened.
    It stops when ``|∇_z J|²``, at the base the Gauss–Newton decrement
    ``gᵀ(JᵀJ)⁻¹g``, is below the banded solvers' threshold.
    """
    dtype = jax.tree.leaves(p.h)[0].dtype
    eps = jnp.finfo(dtype).eps
    m = p.mask.astype(dtype)
    thr = threshold(energy(p, state0))
    opt = optax.lbfgs()

    def whitened(base):
        fac = gn_linearize(p, base, num_nodes).operator.damped(100 * eps).cholesky()

        def to_x(z):
            # Fixed variables: identity rows of JᵀJ, so x = z there, kept at 0.
            return jnp.where(fac.ok, fac.solve_t(z * m), z) * m

        return lambda z: energy(p, p.scheme.retract(base, to_x(z))), to_x

    def run(base, budget):
        """L-BFGS around ``base`` for at most ``budget`` iterations."""
        f, to_x = whitened(base)
        vg = optax.value_and_grad_from_state(f)

        def body(c):
            z, st, it, _ = c
            v, g = vg(z, state=st)
            dec = jnp.sum(g * g)
            # Tested where the state is returned: stop before the update.
            done = dec <= thr
            upd, st1 = opt.update(g, st, z, value=v, grad=g, value_fn=f)
            z1 = optax.apply_updates(z, upd) * m
            z, st = jax.tree.map(lambda a, b: jnp.where(done, a, b), (z, st), (z1, st1))
            return z, st, it + (~done).astype(it.dtype), dec

        def cond(c):
            _, _, it, dec = c
            return (it < budget) & ~(dec <= thr) & ~jnp.isnan(dec)

        z0 = jnp.zeros(m.shape, dtype)
        init = (
            z0,
            opt.init(z0),
            jnp.asarray(0, jnp.int32),
            jnp.asarray(jnp.inf, dtype),
        )
        z, _, it, dec = jax.lax.while_loop(cond, body, init)
        return p.scheme.retract(base, to_x(z)), it, dec

    def outer(c):
        base, it, _ = c
        budget = jnp.minimum(REFRESH, max_iters - it)
        base, k, dec = run(base, budget)
        return base, it + k, dec

    def outer_cond(c):
        _, it, dec = c
        return (it < max_iters) & ~(dec <= thr) & ~jnp.isnan(dec)

    state, it, dec = jax.lax.while_loop(
        outer_cond,
        outer,
        (state0, jnp.asarray(0, jnp.int32), jnp.asarray(jnp.inf, dtype)),
    )
    g = jax.grad(lambda x: energy(p, p.scheme.retract_local(state, x)))(
        jnp.zeros(m.shape, dtype)
    )
    return state, {
        "iterations": it,
        "converged": (dec <= thr) & jnp.isfinite(dec),
        "energy": energy(p, state),
        "grad_norm": jnp.sqrt(jnp.sum((g * m) ** 2)),
        "decrement": dec,
        "stalled": jnp.asarray(False),
        "energy_history": jnp.full((history_len,), jnp.nan, dtype),
    }
