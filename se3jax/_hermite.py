"""Lie-group cubic Hermite elements (``scheme="hermite"``, fourth order).

Each node k carries a pose ``g_k`` and a body twist ``V_k``. On the step from
node k to k+1 (length h) the curve is ``g_k exp(ξ(s))``, ξ the cubic Hermite
polynomial with ``ξ(0) = 0``, ``ξ̇(0) = V_k``, ``ξ(h) = Δ = log(g_k⁻¹g_{k+1})``
and ``ξ̇(h) = Φ(Δ)⁻¹V_{k+1}``, so the body twist is exactly ``V_k`` and
``V_{k+1}`` at the ends: the curve is C¹ and *is* the continuous trajectory.
The energy of the step is Gauss–Legendre quadrature of ``⟨A, A⟩_W``.

For Gauss–Newton the residual at each quadrature point is
``√(w h/2) · blockdiag(R, R) · Uᵀ A`` (``W = U Uᵀ``, R the rotation of the
pose there): its squared norm is the energy density, and rotating it into
world-aligned axes keeps ``JᵀJ`` from over-counting rotational curvature
(body-axis residuals make Gauss–Newton converge linearly at rate ≈ 0.9).

Node variables (12 per node): ``(δ, dV)`` with ``g ← g exp(δ)``, ``V ← V + dV``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from se3jax._expmap import hermite_coeffs
from se3jax._metrics import Metric
from se3jax._ragged import num_valid
from se3jax._se3 import dexp_inv, exp, inverse, log
from se3jax._so3 import so3_exp
from se3jax._trajectory import Trajectory, _twist_and_rate

__all__ = ["HermiteScheme"]

QUAD_POINTS = 4


def _mv(M, x):
    return jnp.einsum("...ij,...j->...i", M, x)


class HermiteData(NamedTuple):
    """Per-element data: step length, and for ragged members 1 on valid steps, 0 on padding."""

    h: Float[Array, " E"]
    on: Float[Array, " E"] | None = None


def _last_node(kf, key_idx):
    """Node of the last valid keyframe (static -1 without a mask)."""
    return -1 if kf.valid is None else jnp.asarray(key_idx)[num_valid(kf) - 1]


def _past_last(kf, key_idx, num_nodes):
    """True on the padded nodes of a ragged member (None without a mask)."""
    if kf.valid is None:
        return None
    return jnp.arange(num_nodes) > _last_node(kf, key_idx)


class HermiteScheme:
    """Element functions of the Hermite discretisation (static helper, no state)."""

    nvar = 12  # per node: δ (6) then dV (6)
    width = 2  # an element couples nodes k and k+1
    default_samples = 4

    def __init__(self, quad_points: int = QUAD_POINTS):
        x, w = np.polynomial.legendre.leggauss(quad_points)
        self.x = 0.5 * (x + 1)  # on [0, 1]
        self.w = 0.5 * w

    # -- state ---------------------------------------------------------------
    @staticmethod
    def retract(state, x):
        g, V = state
        return g @ exp(x[:, :6]), V + x[:, 6:]

    @staticmethod
    def windows(state):
        """Per-element local states: ((g_k, V_k), (g_{k+1}, V_{k+1}))."""
        g, V = state
        return jnp.stack([g[:-1], g[1:]], 1), jnp.stack([V[:-1], V[1:]], 1)

    # A window of nodes retracts like the whole state.
    retract_local = retract

    # -- one element ---------------------------------------------------------
    def _accel(self, local, h, metric: Metric):
        """Covariant acceleration and pose rotation at the quadrature points."""
        g, V = local
        g0, g1 = g[0], g[1]
        delta = log(inverse(g0) @ g1)
        m1 = _mv(dexp_inv(delta), V[1])
        c = hermite_coeffs(jnp.zeros_like(delta), delta, V[0], m1, h)
        s = (h * jnp.asarray(self.x, h.dtype))[:, None]
        xi = c[0] + s * (c[1] + s * (c[2] + s * c[3]))
        dxi = c[1] + s * (2 * c[2] + 3 * s * c[3])
        ddxi = 2 * c[2] + 6 * s * c[3]
        Vq, Vdq = _twist_and_rate(xi, dxi, ddxi)
        A = metric.covariant_accel(Vq, Vdq)
        R = g0[:3, :3] @ so3_exp(xi[:, :3])
        return A, R

    def element_energy(self, local, d: HermiteData, metric: Metric) -> Float[Array, ""]:
        h = d.h
        A, _ = self._accel(local, h, metric)
        w = h * jnp.asarray(self.w, h.dtype)
        e = jnp.sum(w * metric.inner(A, A))
        return e if d.on is None else d.on * e

    def element_residual(
        self, local, d: HermiteData, metric: Metric, U
    ) -> Float[Array, " m"]:
        h = d.h
        A, R = self._accel(local, h, metric)
        r = jnp.einsum("ji,qj->qi", U, A)  # Uᵀ A
        r = jnp.concatenate([_mv(R, r[:, :3]), _mv(R, r[:, 3:])], -1)
        w = jnp.sqrt(h * jnp.asarray(self.w, h.dtype))[:, None]
        r = (w * r).reshape(-1)
        return r if d.on is None else d.on * r

    # -- problem set-up --------------------------------------------------------
    @staticmethod
    def initial_state(kf, warm: Trajectory, node_times, key_idx):
        g = warm.pose(node_times)
        g = g.at[key_idx].set(kf.poses)  # keyframes exactly
        V = warm.twist(node_times)
        past = _past_last(kf, key_idx, node_times.shape[0])
        if past is not None:  # padding: the last valid pose at rest (never evaluated)
            g = jnp.where(past[:, None, None], kf.poses[num_valid(kf) - 1], g)
            V = jnp.where(past[:, None], 0, V)
        if kf.twist_start is not None:
            V = V.at[0].set(kf.twist_start)
        if kf.twist_end is not None:
            V = V.at[_last_node(kf, key_idx)].set(kf.twist_end)
        return g, V

    @staticmethod
    def anchor(state, kf, key_idx):
        """``state`` with the fixed variables (keyframe poses, end twists) from kf."""
        g, V = state
        g = g.at[key_idx].set(kf.poses)
        if kf.twist_start is not None:
            V = V.at[0].set(kf.twist_start)
        if kf.twist_end is not None:
            V = V.at[_last_node(kf, key_idx)].set(kf.twist_end)
        return g, V

    @staticmethod
    def free_mask(kf, num_nodes, key_idx):
        m = jnp.ones((num_nodes, 12), bool)
        m = m.at[key_idx, :6].set(False)
        past = _past_last(kf, key_idx, num_nodes)
        if past is not None:
            m = m & ~past[:, None]
        if kf.twist_start is not None:
            m = m.at[0, 6:].set(False)
        if kf.twist_end is not None:
            m = m.at[_last_node(kf, key_idx), 6:].set(False)
        return m

    @staticmethod
    def element_lengths(node_times, kf):
        h = jnp.diff(node_times)
        if kf.valid is None:
            return HermiteData(h)
        m = (h.shape[0]) // (kf.n - 1)  # steps per keyframe interval
        on = jnp.arange(h.shape[0]) < (num_valid(kf) - 1) * m
        return HermiteData(h, on.astype(h.dtype))

    @staticmethod
    def num_nodes(node_times) -> int:
        return node_times.shape[0]

    @staticmethod
    def trajectory(state, node_times, info, kf) -> Trajectory:
        g, V = state
        delta = log(inverse(g[:-1]) @ g[1:])
        h = jnp.diff(node_times)
        coeffs = hermite_coeffs(
            jnp.zeros_like(delta), delta, V[:-1], _mv(dexp_inv(delta), V[1:]), h
        )
        pieces = None
        if kf is not None and kf.valid is not None:
            pieces = (num_valid(kf) - 1) * (h.shape[0] // (kf.n - 1))
        return Trajectory(node_times, g[:-1], coeffs, info, "min_accel-hermite", pieces)
