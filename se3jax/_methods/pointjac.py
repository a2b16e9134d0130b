"""Closed-form Jacobian of the Hermite scheme's residual at one quadrature point.

Gauss–Newton's linearisation evaluates it at every quadrature point of every
element (``HermiteScheme.residual_jacobian``), so it is the solver's hot path.
Instead of forward mode through ``twist_and_rate`` (18 tangents, six of them
second order through Φ's cross-product chains), the closed form needs Φ and
three of its directional derivatives as 6x6 matrices (one second-order and
one first-order jvp, each along a single direction) and a few 6x6 products.
It equals forward mode to rounding (``tests/test_phi.py``).

Conventions as in :mod:`se3jax.lie.phi`: twists ``(ω, v)``, Φ the right Jacobian,
``ad_X Y = [X, Y]``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from se3jax._model.metrics import Metric
from se3jax.lie.phi import cross, dexp_apply
from se3jax.lie.so3 import so3_exp

__all__ = ["point_jacobian"]


def _ad_rows(X, M):
    """``ad_X`` applied to each row of M (rows are twists): ``(ω×m_ω, v×m_ω + ω×m_v)``."""
    w, v = X[:3], X[3:]
    mw, mv = M[..., :3], M[..., 3:]
    return jnp.concatenate([cross(w, mw), cross(v, mw) + cross(w, mv)], -1)


def point_jacobian(
    a: Float[Array, " 6"],
    b: Float[Array, " 6"],
    c: Float[Array, " 6"],
    metric: Metric,
    U: Float[Array, "6 6"],
    R0: Float[Array, "3 3"],
):
    """Residual ``[R₀e^â u_ω; R₀e^â u_v]`` (u = UᵀA) at one point and its Jacobian in (ξ, ξ̇, ξ̈).

    Closed form instead of forward mode through ``twist_and_rate``: with
    Φ, Ψ_b = DΦ(ξ)[ξ̇], Ψ_c = DΦ(ξ)[ξ̈] and Ψ_bb = D²Φ(ξ)[ξ̇, ξ̇] (6x6 each,
    one second-order jvp of Φ along ξ̇ and one first-order along ξ̈), the
    structure equation ``DΦ(ξ)[δ]η = DΦ(ξ)[η]δ + ad_{Φη} Φδ`` turns the
    derivatives in ξ of ``V = Φξ̇`` and ``V̇ = Φξ̈ + Ψ_b ξ̇`` into
    ``∂V/∂ξ = Ψ_b + ad_V Φ``, ``∂V̇/∂ξ̇ = 2Ψ_b + ad_V Φ`` and
    ``∂V̇/∂ξ = Ψ_c + ad_{Φξ̈}Φ + Ψ_bb + ad_{Ψ_b ξ̇}Φ + ad_V Ψ_b``. The
    acceleration is ``V̇ + f(V)`` (``Metric.covariant_accel``), and
    ``∂(e^â u)/∂a = −e^â û J_r(a)`` with J_r Φ's rotation block.

    Args:
        a, b, c: ξ, ξ̇, ξ̈ at the point (exp-map coordinates from the element's
            first node, and their time derivatives).
        metric: the metric W (acceleration ``V̇ + f(V)``).
        U: ``(6, 6)`` with ``W = U Uᵀ``.
        R0: ``(3, 3)`` rotation of the element's first node (world axes).

    Returns:
        ``(r, z, Jp)``: ``(6,)``, ``(2, 3)`` (``e^â u`` per half), and
        ``(3, 6, 6)`` with ``Jp[k] = ∂r/∂(k-th of ξ, ξ̇, ξ̈)``.
    """
    eye = jnp.eye(6, dtype=a.dtype)
    F = lambda t: dexp_apply(t, eye)  # noqa: E731  (rows: Φ(t) e_j)
    Phi, Pc = jax.jvp(F, (a,), (c,))
    Pb, Pbb = jax.jvp(lambda t: jax.jvp(F, (t,), (b,))[1], (a,), (b,))
    V = b @ Phi
    Phic = c @ Phi
    Pbb_b = b @ Pb
    Vd = Phic + Pbb_b
    A = metric.covariant_accel(V, Vd)
    # ∂f/∂V (rows: inputs), f = A − V̇.
    JAV = jax.jacfwd(lambda v: metric.covariant_accel(v, Vd))(V).T
    dV_da = Pb + _ad_rows(V, Phi)
    dVd_da = Pc + _ad_rows(Phic, Phi) + Pbb + _ad_rows(Pbb_b, Phi) + _ad_rows(V, Pb)
    dVd_db = 2 * Pb + _ad_rows(V, Phi)
    dA = jnp.stack([dV_da @ JAV + dVd_da, Phi @ JAV + dVd_db, Phi])  # (3, in, out)
    u = U.T @ A
    du = dA @ U
    Ea = so3_exp(a[:3])
    Rr = R0 @ Ea
    z = jnp.stack([Ea @ u[:3], Ea @ u[3:]])
    r = jnp.concatenate([R0 @ z[0], R0 @ z[1]])
    RrT = Rr.T
    dr = jnp.concatenate([du[..., :3] @ RrT, du[..., 3:] @ RrT], -1)
    Jr = Phi[:3, :3]  # rows: J_r(a) e_j
    extra = jnp.concatenate([cross(u[:3], Jr) @ RrT, cross(u[3:], Jr) @ RrT], -1)
    dr = dr.at[0, :3].add(-extra)
    return r, z, jnp.swapaxes(dr, -1, -2)
