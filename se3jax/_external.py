"""Off-the-shelf optimisers on the same discrete energy: optax L-BFGS, jaxopt LM.

Both work on a flat vector of the free variables, as tangent coordinates
around the warm start (``g = g₀ exp(δ)``, ``V = V₀ + dV``): the way a JAX user
would pose the problem by hand. ``"jaxopt-lm"`` builds the dense Jacobian of the
residual by forward mode (no banded structure) and solves LM's damped normal
equations by a dense Cholesky factorisation: the point of comparison for the
banded Gauss–Newton; jaxopt is imported here only, so ``import se3jax`` stays quiet.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from se3jax._solvers import Problem, _windows, energy

__all__ = ["solve_external"]


def solve_external(
    p: Problem, state0, num_nodes: int, max_iters, tol, solver: str, history_len: int
):
    """Minimise with optax L-BFGS or jaxopt Levenberg–Marquardt.

    Args:
        p: the problem (SPD metric).
        state0: warm-start state.
        num_nodes: number of nodes (static).
        max_iters: iteration cap (a traced integer is fine).
        tol: relative tolerance: stop when ``|∇J| ≤ max(tol, √(32 eps)) ·
            |∇J(warm start)|``.
        solver: ``"lbfgs"`` or ``"jaxopt-lm"``.
        history_len: length of the (NaN) ``energy_history`` (static).

    Returns:
        ``(state, info)``.
    """
    b = p.scheme.nvar
    mask = p.mask.reshape(-1)
    free = jnp.flatnonzero(mask, size=mask.shape[0], fill_value=mask.shape[0])
    nfree = jnp.sum(mask)

    def to_state(z):
        x = jnp.zeros(mask.shape[0] + 1, z.dtype).at[free].set(z)[:-1]
        return p.scheme.retract(state0, x.reshape(num_nodes, b))

    def f(z):
        return energy(p, to_state(z))

    # Padded slots (beyond nfree) are dummies; they do not enter the energy.
    z0 = jnp.zeros(mask.shape[0], jax.tree.leaves(p.h)[0].dtype)
    valid = jnp.arange(mask.shape[0]) < nfree
    g0 = jax.grad(f)(z0)
    # The banded solvers' test is floored at 32 eps relative energy; the same
    # floor on |g|/|g₀| is its square root. Below it the gradient is rounding,
    # and a smaller tolerance would decide ``converged`` by chance.
    rtol = jnp.maximum(tol, jnp.sqrt(32 * jnp.finfo(z0.dtype).eps))
    gtol = rtol * jnp.sqrt(jnp.sum(g0 * g0))

    if solver == "lbfgs":
        opt = optax.lbfgs()
        vg = optax.value_and_grad_from_state(f)

        def body(c):
            z, st, it, _ = c
            v, g = vg(z, state=st)
            gn = jnp.sqrt(jnp.sum(g * g))
            # The test is made where the state is returned: stop before the
            # update once |g| passes, so ``converged`` describes the answer.
            done = gn <= gtol
            upd, st1 = opt.update(g, st, z, value=v, grad=g, value_fn=f)
            z1 = optax.apply_updates(z, upd) * valid
            z, st = jax.tree.map(lambda a, b: jnp.where(done, a, b), (z, st), (z1, st1))
            return z, st, it + (~done).astype(it.dtype), gn

        def cond(c):
            _, _, it, gn = c
            return (it < max_iters) & ~(gn <= gtol)

        init = (
            z0,
            opt.init(z0),
            jnp.asarray(0, jnp.int32),
            jnp.asarray(jnp.inf, z0.dtype),
        )
        z, _, it, _ = jax.lax.while_loop(cond, body, init)
    else:
        import jaxopt

        def residual(z):
            # Under x64 jaxopt hands back float64 trial points for a float32
            # problem (its damping identity is float64): evaluate in z0's dtype.
            z = z.astype(z0.dtype)
            st = to_state(z)
            local = _windows(p, st)
            r = jax.vmap(
                lambda loc, h: p.scheme.element_residual(loc, h, p.metric, p.U)
            )(local, p.h)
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

        # jaxopt's own stopping tests are absolute; ours (relative gradient) is
        # applied through a custom loop over its update so both solvers stop alike.

        def body(c):
            z, s, it, _ = c
            gn = jnp.sqrt(jnp.sum(jax.grad(f)(z) ** 2))
            done = gn <= gtol  # tested at the state returned, as for L-BFGS
            z1, s1 = lm.update(z, s)
            # Under x64 jaxopt's update turns a float32 state into float64
            # (float64 constants); the loop carry must keep its dtypes. Its
            # linear solve stays float64 (mixed precision), its residuals not.
            z1, s1 = jax.tree.map(
                lambda a, b: jnp.asarray(a, jnp.result_type(b)), (z1, s1), (z, s)
            )
            z1 = z1 * valid
            z, s = jax.tree.map(lambda a, b: jnp.where(done, a, b), (z, s), (z1, s1))
            return z, s, it + (~done).astype(it.dtype), gn

        def cond(c):
            _, _, it, gn = c
            # A NaN state cannot recover: stop rather than run to the cap.
            return (it < max_iters) & ~(gn <= gtol) & ~jnp.isnan(gn)

        init = (z0, st, jnp.asarray(0, jnp.int32), jnp.asarray(jnp.inf, z0.dtype))
        z, _, it, _ = jax.lax.while_loop(cond, body, init)

    g = jax.grad(f)(z)
    gnorm = jnp.sqrt(jnp.sum(g * g))
    state = to_state(z)
    return state, {
        "iterations": it,
        "converged": (gnorm <= gtol) & jnp.isfinite(gnorm),
        "energy": f(z),
        "grad_norm": gnorm,
        "decrement": jnp.asarray(jnp.nan, z.dtype),
        "stalled": jnp.asarray(False),
        "energy_history": jnp.full((history_len,), jnp.nan, z.dtype),
    }
