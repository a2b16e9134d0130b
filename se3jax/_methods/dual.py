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
(v). The Klein Hessian ``[[∇³J(x)[y], H], [H, 0]]`` is congruent to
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


def _fixed_dual_parts(kf, R, key_idx):
    """``(N, 6)`` dual parts of the fixed variables: ``Rᵀp`` at keyframes, v at twisted ends.

    A ragged member's padded nodes hold its last valid pose at rest.
    """
    n_nodes = R.shape[0]
    pk = kf.poses[:, :3, 3]
    y = jnp.zeros((n_nodes, 6), kf.dtype)
    y = y.at[key_idx, :3].set(jnp.einsum("kji,kj->ki", R[key_idx], pk))
    past = past_last(kf, key_idx, n_nodes)
    if past is not None:
        body = jnp.einsum("kji,j->ki", R, pk[num_valid(kf) - 1])
        y = jnp.where(past[:, None], jnp.concatenate([body, 0 * body], -1), y)
    if kf.twist_start is not None:
        y = y.at[0, 3:].set(kf.twist_start[3:])
    if kf.twist_end is not None:
        y = y.at[last_node(kf, key_idx), 3:].set(kf.twist_end[3:])
    return y


def dual_parts(kf, state, m: int, elements=None):
    """The dual parts y at a stationary rotation: ``(y, ok, gradient, operator)``.

    Args:
        kf: one keyframe set.
        state: ``(R, ω)``, ``(N, 3, 3)`` and ``(N, 3)``: the rotation's nodes.
        m: steps per keyframe interval.
        elements: the rotation energy's unmasked element gradients and exact
            Hessians at ``state``, ``((E, 12), (E, 12, 12))``, where a Newton
            solve already formed them (default: formed here).

    Returns:
        ``y`` ``(N, 6)`` (body positions ``Rᵀp``, linear velocities v), ``ok``
        (the solve is finite), the rotation energy's element gradients
        ``(E, 12)`` (unmasked) and the masked Hessian operator.
    """
    rmetric = RotationMetric(jnp.eye(3, dtype=kf.dtype), isotropic=True)
    p = rotation_problem(kf, rmetric, m)
    scheme = p.scheme
    if elements is None:
        _, g_el, H = jax.vmap(lambda loc, d: scheme.energy_hessian(loc, d, rmetric))(
            windows(p, state), p.h
        )
    else:
        g_el, H = elements
    key_idx = np.arange(kf.n) * m
    y_fixed = _fixed_dual_parts(kf, state[0], key_idx)
    full = BandedOperator.from_elements(H, scheme.width, jnp.ones_like(p.mask))
    operator = BandedOperator.from_elements(H, scheme.width, p.mask)
    free = p.mask
    # (∇²J y)_free = 0 with y = y_fixed + y_free: H_ff y_free = −(H y_fixed)_free.
    y_free, ok = operator.solve(-full.mv(jnp.where(free, 0, y_fixed)) * free)
    return jnp.where(free, y_free, y_fixed), ok, g_el, operator


def klein_run(kf, controls, *, m, solver, history_len):
    """The Klein form's stationary curve on the Hermite elements (never differentiated).

    Returns:
        ``((g, V), info, None)`` as the SE(3) solve's ``run``: node poses
        ``(N, 4, 4)`` and body twists ``(N, 6)``. ``info`` is the rotation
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
    (R, w), info, lin = rotation_run(
        kf,
        rmetric,
        controls,
        m=m,
        solver=solver,
        history_len=history_len,
        certify=False,
        keep_linearisation=newton,
    )
    y, ok, g_el, operator = dual_parts(
        kf, (R, w), m, elements=lin.elements if newton else None
    )
    p = rotation_problem(kf, rmetric, m)
    info = dict(info)
    info["energy"] = jnp.sum(g_el * p.scheme.windows_vector(y))
    info["converged"] = info["converged"] & ok
    n_pos, n_neg, n_zero = hessian_inertia(p, operator)
    n = n_pos + n_neg
    info["inertia"] = jnp.stack([n, n, 2 * n_zero])
    info["is_minimum"] = (n == 0) & (n_zero == 0)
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
    return (g, jnp.concatenate([w, y[:, 3:]], -1)), info, None
