"""Finite-difference discretisation (``scheme="fd"``, second order).

Nodes carry poses only. The body twist of step k is the screw's,
``V_{k+½} = log(g_k⁻¹g_{k+1}) / h_k`` (the same in both end frames, since
``Ad_{exp Δ} Δ = Δ``). At node k, ``V_k`` is the average of the two
neighbouring step twists and ``V̇_k`` their difference over the mean step;
the energy is the trapezoid sum of ``⟨A_k, A_k⟩_W``. A prescribed end twist
enters through a ghost step whose average with the first step equals it; a
natural end makes the ghost node a free variable instead.

Each node's residual couples three nodes, so the normal matrix is
block-pentadiagonal (6x6 blocks), solved after regrouping pairs of nodes.
The continuous trajectory is the C² local-chart exp-map spline through the
solved nodes, with the nodal twists at the ends.

Node layout: index 0 and N+2 are ghost nodes, 1..N+1 the real nodes.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from se3jax._model.metrics import Metric
from se3jax._model.ragged import num_valid
from se3jax._model.trajectory import Trajectory
from se3jax.lie.se3 import exp, inverse, log

__all__ = ["FDScheme"]


def _mv(M, x):
    return jnp.einsum("...ij,...j->...i", M, x)


class FDData(NamedTuple):
    """Per-node (element) data."""

    h_prev: Float[Array, " E"]
    h_next: Float[Array, " E"]
    weight: Float[Array, " E"]
    v_fix: Float[Array, "E 6"]  # prescribed end twist (start or end node)
    fix_prev: Bool[Array, " E"]  # node 0 with prescribed start twist
    fix_next: Bool[Array, " E"]  # node N with prescribed end twist


class FDScheme:
    """Element functions of the finite-difference discretisation."""

    nvar = 6
    width = 3
    default_samples = 16
    order = 2  # the energy's integrand: the second derivative (acceleration)

    @staticmethod
    def retract(state, x):
        return state @ exp(x)

    # A window of nodes retracts like the whole state.
    retract_local = retract

    @staticmethod
    def windows(state):
        return jnp.stack([state[:-2], state[1:-1], state[2:]], 1)

    @staticmethod
    def num_nodes(node_times) -> int:
        return node_times.shape[0] + 2

    def _va(self, local, d: FDData):
        g0, g1, g2 = local[0], local[1], local[2]
        v_prev = log(inverse(g0) @ g1) / d.h_prev
        v_next = log(inverse(g1) @ g2) / d.h_next
        # Ghost steps: their average with the neighbouring step is the end twist.
        v_prev = jnp.where(d.fix_prev, 2 * d.v_fix - v_next, v_prev)
        v_next = jnp.where(d.fix_next, 2 * d.v_fix - v_prev, v_next)
        V = 0.5 * (v_prev + v_next)
        Vd = (v_next - v_prev) / (0.5 * (d.h_prev + d.h_next))
        return V, Vd, g1[:3, :3]

    def element_energy(self, local, d: FDData, metric: Metric):
        V, Vd, _ = self._va(local, d)
        A = metric.covariant_accel(V, Vd)
        return d.weight * metric.inner(A, A)

    def element_residual(self, local, d: FDData, metric: Metric, U):
        V, Vd, R = self._va(local, d)
        A = metric.covariant_accel(V, Vd)
        r = U.T @ A
        r = jnp.concatenate([R @ r[:3], R @ r[3:]])
        # (where: padding elements have weight 0, and √ is not differentiable there.)
        on = d.weight > 0
        return jnp.where(on, jnp.sqrt(jnp.where(on, d.weight, 1)), 0) * r

    def node_twists(self, state, d: FDData):
        """Body twist at every real node (for the interpolant's end conditions)."""
        local = self.windows(state)
        return jax.vmap(lambda loc, dd: self._va(loc, dd)[0])(local, d)

    # -- problem set-up --------------------------------------------------------
    @staticmethod
    def _last(kf, node_times):
        """Index of the last valid real node (static -1 without a mask)."""
        if kf.valid is None:
            return -1
        m = (node_times.shape[0] - 1) // (kf.n - 1)
        return (num_valid(kf) - 1) * m

    def element_lengths(self, node_times, kf):
        h = jnp.diff(node_times)
        h_prev = jnp.concatenate([h[:1], h])
        h_next = jnp.concatenate([h, h[-1:]])
        weight = 0.5 * (
            jnp.concatenate([0 * h[:1], h]) + jnp.concatenate([h, 0 * h[:1]])
        )
        E = node_times.shape[0]
        z = jnp.zeros((E, 6), node_times.dtype)
        fix_prev = jnp.zeros(E, bool)
        fix_next = jnp.zeros(E, bool)
        if kf.twist_start is not None:
            z = z.at[0].set(kf.twist_start)
            fix_prev = fix_prev.at[0].set(True)
        last = self._last(kf, node_times)
        if kf.valid is not None:
            # Ragged: node `last` ends the problem (its ghost step has the last
            # valid step's length); elements past it weigh nothing.
            e = jnp.arange(E)
            h_next = jnp.where(e == last, h[last - 1], h_next)
            hn = jnp.where(e < last, jnp.concatenate([h, 0 * h[:1]]), 0)
            hp = jnp.concatenate([0 * h[:1], h])
            weight = jnp.where(e <= last, 0.5 * (hp + hn), 0)
        if kf.twist_end is not None:
            z = z.at[last].set(kf.twist_end)
            fix_next = fix_next.at[last].set(True)
        return FDData(h_prev, h_next, weight, z, fix_prev, fix_next)

    def initial_state(self, kf, warm: Trajectory, node_times, key_idx):
        g = warm.pose(node_times).at[key_idx].set(kf.poses)
        last = self._last(kf, node_times)
        h0 = node_times[1] - node_times[0]
        h1 = node_times[last] - node_times[last - 1]
        v0 = warm.twist(node_times[0]) if kf.twist_start is None else kf.twist_start
        v1 = warm.twist(node_times[last]) if kf.twist_end is None else kf.twist_end
        ghost0 = g[0] @ exp(-h0 * v0)
        ghost1 = g[last] @ exp(h1 * v1)
        if kf.valid is None:
            return jnp.concatenate([ghost0[None], g, ghost1[None]])
        # Ragged: padding at the last valid pose, the end ghost right after it.
        state = jnp.concatenate([ghost0[None], g, g[-1:]])
        j = jnp.arange(state.shape[0])[:, None, None]
        state = jnp.where(j > last + 1, g[last], state)
        return state.at[last + 2].set(ghost1)

    @staticmethod
    def anchor(state, kf, key_idx):
        """``state`` with the keyframe poses from kf (the end twists live in FDData)."""
        return state.at[key_idx + 1].set(kf.poses)

    def free_mask(self, kf, num_nodes, key_idx):
        m = jnp.ones((num_nodes, 6), bool).at[key_idx + 1].set(False)
        if kf.twist_start is not None:
            m = m.at[0].set(False)
        if kf.valid is not None:  # fixed past the end ghost (state index last + 2)
            last = (num_valid(kf) - 1) * ((num_nodes - 3) // (kf.n - 1))
            m = m & (jnp.arange(num_nodes) <= last + 2)[:, None]
            if kf.twist_end is not None:
                m = m.at[last + 2].set(False)
        elif kf.twist_end is not None:
            m = m.at[-1].set(False)
        return m

    def trajectory(self, state, node_times, info, kf) -> Trajectory:
        from se3jax._methods.expmap import local_chart_spline
        from se3jax._model.keyframes import Keyframes

        d = self.element_lengths(node_times, kf)
        V = self.node_twists(state, d)
        last = self._last(kf, node_times)
        valid = None
        if kf.valid is not None:
            valid = jnp.arange(node_times.shape[0]) <= last
        nodes = Keyframes(state[1:-1], node_times, V[0], V[last], valid=valid)
        interp = local_chart_spline(nodes, 8)
        info = dict(info)
        info["interpolant_converged"] = interp.info["converged"]
        return Trajectory(
            interp.knots,
            interp.bases,
            interp.coeffs,
            info,
            "min_accel-fd",
            interp.num_pieces,
        )
