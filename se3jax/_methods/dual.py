"""The Klein form's stationary motions: the rotation's cubic and one linear solve.

SE(3) is SO(3) over the dual numbers ``ℝ[ε]/(ε²)``: a pose ``(R, p)`` is the
dual rotation ``R + ε p̂R``, a body twist ``(ω, v)`` the dual vector
``ω + εv``, and ``exp``, ``log``, Φ and the Lie-group Hermite elements of
:mod:`se3jax._methods.hermite` are the dual extensions of those of
:mod:`se3jax._methods.so3hermite`. The Klein form is the dual part of the dot
product (``⟨a, b⟩ = a_ω·b_v + a_v·b_ω``), so the discrete Klein energy of the
curve with node variables ``x + εy`` is the dual part of the rotation's
discrete energy ``J(x) = Σ_q w_q |ω̇_q|²``:

    J_K(x + εy) = ∇J(x) · y,

x the rotation's node variables (``R exp(δ)``, ``ω + dω``) and y their dual
parts: the body positions ``Rᵀp`` and linear velocities v at the nodes.
Stationary in the free y: ``∇J(x) = 0``, the rotation is the Riemannian cubic
on SO(3) (Park–Brockett's rotation). Stationary in the free x:
``(∇²J(x) y)_free = 0``, one banded solve with the rotation's exact Hessian H,
y fixed at the keyframes (``Rᵀp``) and at the ends with a prescribed twist
(v). The same holds for the minimum-jerk elements
(:mod:`se3jax._methods.septic` over :mod:`se3jax._methods.so3septic`,
``scheme_name="septic"``): the Klein jerk ``V̈ + ½[V, V̇]`` is the dual
extension of the bi-invariant rotation's ``ω̈ + ½ ω × ω̇``, and the dual
parts of the rates ``(ω̇, ω̈)`` are ``(v̇, v̈)``. The Klein Hessian ``[[∇³J(x)[y], H], [H, 0]]`` is congruent to
``[[0, H], [H, 0]]``: for n free rotation variables and H nonsingular, n
positive and n negative eigenvalues, a saddle.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from se3jax._linalg.operator import BandedOperator
from se3jax._methods.hermite import last_node, past_last
from se3jax._methods.so3hermite import RotationMetric
from se3jax._methods.split import rotation_problem, rotation_run
from se3jax._model.ragged import num_valid
from se3jax._solver.descent import hessian_inertia, windows

__all__ = ["dual_parts", "klein_run"]


def _fixed_dual_parts(kf, R, key_idx, nvar: int):
    """``(N, nvar)`` dual parts of the fixed variables: ``Rᵀp`` at keyframes, v at twisted ends.

    With the minimum-jerk elements (``nvar`` 12: ``Rᵀp, v, v̇, v̈``) also v̇
    at an end with a prescribed twist rate. A ragged member's padded nodes
    hold its last valid pose at rest.
    """
    n_nodes = R.shape[0]
    pk = kf.poses[:, :3, 3]
    y = jnp.zeros((n_nodes, nvar), kf.dtype)
    y = y.at[key_idx, :3].set(jnp.einsum("kji,kj->ki", R[key_idx], pk))
    past = past_last(kf, key_idx, n_nodes)
    if past is not None:
        body = jnp.einsum("kji,j->ki", R, pk[num_valid(kf) - 1])
        rest = jnp.zeros((n_nodes, nvar - 3), kf.dtype)
        y = jnp.where(past[:, None], jnp.concatenate([body, rest], -1), y)
    last = last_node(kf, key_idx)
    for node, tw, col in (
        (0, kf.twist_start, 3),
        (last, kf.twist_end, 3),
        (0, kf.twist_rate_start, 6),
        (last, kf.twist_rate_end, 6),
    ):
        if tw is not None:
            y = y.at[node, col : col + 3].set(tw[3:])
    return y


def dual_parts(kf, state, m: int, elements=None, scheme_name: str = "hermite"):
    """The dual parts y at a stationary rotation: ``(y, ok, gradient, operator)``.

    Args:
        kf: one keyframe set.
        state: ``(R, ω)``, ``(N, 3, 3)`` and ``(N, 3)``: the rotation's nodes
            (``(R, ω, ω̇, ω̈)`` for ``scheme_name="septic"``).
        m: steps per keyframe interval.
        elements: the rotation energy's unmasked element gradients and exact
            Hessians at ``state``, ``((E, 12), (E, 12, 12))``, where a Newton
            solve already formed them (default: formed here).

    Returns:
        ``y`` ``(N, 6)`` (body positions ``Rᵀp``, linear velocities v; with
        the septic elements ``(N, 12)``, and ``v̇``, ``v̈``), ``ok``
        (the solve is finite), the rotation energy's element gradients
        ``(E, 12)`` (unmasked) and the masked Hessian operator.
    """
    rmetric = RotationMetric(jnp.eye(3, dtype=kf.dtype), isotropic=True)
    p = rotation_problem(kf, rmetric, m, scheme_name=scheme_name)
    scheme = p.scheme
    if elements is None:
        _, g_el, H = jax.vmap(lambda loc, d: scheme.energy_hessian(loc, d, rmetric))(
            windows(p, state), p.h
        )
    else:
        g_el, H = elements
    key_idx = np.arange(kf.n) * m
    y_fixed = _fixed_dual_parts(kf, state[0], key_idx, scheme.nvar)
    full = BandedOperator.from_elements(H, scheme.width, jnp.ones_like(p.mask))
    operator = BandedOperator.from_elements(H, scheme.width, p.mask)
    free = p.mask
    # (∇²J y)_free = 0 with y = y_fixed + y_free: H_ff y_free = −(H y_fixed)_free.
    y_free, ok = operator.solve(-full.mv(jnp.where(free, 0, y_fixed)) * free)
    return jnp.where(free, y_free, y_fixed), ok, g_el, operator


def klein_run(kf, controls, *, m, solver, history_len, scheme_name="hermite"):
    """The Klein form's stationary curve on the Hermite (or septic) elements (never differentiated).

    Returns:
        ``((g, V), info, None)`` as the SE(3) solve's ``run``: node poses
        ``(N, 4, 4)`` and body twists ``(N, 6)`` (``(g, V, V̇, V̈)`` for
        ``scheme_name="septic"``). ``info`` is the rotation
        solve's (iterations, convergence, its energy history under
        ``∫|ω̇|²``) with the Klein energy, ``converged`` false unless the
        linear solve is finite too, and the Klein Hessian's inertia over the
        free variables from H's (exact where H is nonsingular; otherwise the
        translation is undetermined, and the counts bound the true ones:
        at least as many of either sign, at most as many zeros).
    """
    rmetric = RotationMetric(jnp.eye(3, dtype=kf.dtype), isotropic=True)
    # Newton's last linearisation holds H at the solution: traced once.
    newton = solver == "newton"
    state, info, lin = rotation_run(
        kf,
        rmetric,
        controls,
        m=m,
        solver=solver,
        history_len=history_len,
        certify=False,
        keep_linearisation=newton,
        scheme_name=scheme_name,
    )
    y, ok, g_el, operator = dual_parts(
        kf, state, m, elements=lin.elements if newton else None, scheme_name=scheme_name
    )
    p = rotation_problem(kf, rmetric, m, scheme_name=scheme_name)
    info = dict(info)
    info["energy"] = jnp.sum(g_el * p.scheme.windows_vector(y))
    info["converged"] = info["converged"] & ok
    n_pos, n_neg, n_zero = hessian_inertia(p, operator)
    n = n_pos + n_neg
    info["inertia"] = jnp.stack([n, n, 2 * n_zero])
    info["is_minimum"] = (n == 0) & (n_zero == 0)
    R = state[0]
    N = R.shape[0]
    g = (
        jnp.zeros((N, 4, 4), kf.dtype)
        .at[:, :3, :3]
        .set(R)
        .at[:, :3, 3]
        .set(jnp.einsum("kij,kj->ki", R, y[:, :3]))
        .at[:, 3, 3]
        .set(1)
    )
    # The twist and its rates: rotational parts and their duals.
    rates = [
        jnp.concatenate([x, y[:, 3 * k + 3 : 3 * k + 6]], -1)
        for k, x in enumerate(state[1:])
    ]
    return (g, *rates), info, None
