"""An independent reference for minimum-acceleration motions under Park–Brockett.

With ``W = diag(αI, βI)`` rotation and translation decouple (the left-invariant
metric is the product of SO(3)'s and ℝ³'s, since |v| = |Rᵀṗ| = |ṗ|), so the
optimum is built from two classical pieces, with scipy only (no se3jax
numerics):

* translation: the world position ``p(t)`` is the C² cubic spline through the
  keyframe positions with clamped end slopes ``R(t₁) v₁`` and ``R(tₙ) v₂``
  (``v`` the translational part of the body end twists);
* rotation: the bi-invariant Riemannian cubic on SO(3), whose body angular
  velocity satisfies ``ω⃛ + ω × ω̈ = 0`` on every keyframe interval, with ω and ω̇
  continuous at interior keyframes (ω̈ may jump) and ω prescribed at both ends.

The rotation is solved as ONE two-point BVP with ``scipy.integrate.solve_bvp``:
the n−1 segments are stacked on a normalised time ``τ ∈ [0, 1]``
(``t = tᵢ + τ hᵢ``, so ``d/dτ = hᵢ d/dt``). Segment i carries 12 states,
``φ`` (the rotation vector of ``Rᵢᵀ R(t)``, i.e. ``R = Rᵢ exp(φ̂)``), ``ω``, ``ω̇``
and ``ω̈`` (the last three in physical time units), with
``φ̇ = J_r(φ)⁻¹ ω``, ``J_r`` the right Jacobian of SO(3).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_bvp
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

__all__ = ["RotationReference", "park_brockett_reference", "so3_angle"]


def _hat(w):
    """``(..., 3) -> (..., 3, 3)`` skew matrices."""
    w = np.asarray(w)
    z = np.zeros_like(w[..., 0])
    return np.stack(
        [
            np.stack([z, -w[..., 2], w[..., 1]], -1),
            np.stack([w[..., 2], z, -w[..., 0]], -1),
            np.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def _log(R):
    return Rotation.from_matrix(R).as_rotvec()


def _exp(phi):
    return Rotation.from_rotvec(phi).as_matrix()


def so3_angle(Ra, Rb):
    """Rotation angle of ``Raᵀ Rb`` (``(..., 3, 3)`` each), in [0, π]."""
    Ra, Rb = np.asarray(Ra), np.asarray(Rb)
    rel = np.swapaxes(Ra, -1, -2) @ Rb
    flat = rel.reshape(-1, 3, 3)
    ang = np.linalg.norm(Rotation.from_matrix(flat).as_rotvec(), axis=-1)
    return ang.reshape(rel.shape[:-2])


def _jr_inv_apply(phi, w):
    """``J_r(φ)⁻¹ w`` for ``phi, w`` of shape ``(3, K)`` (columns are points)."""
    th2 = np.sum(phi * phi, axis=0)
    th = np.sqrt(th2)
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    # c(θ) = 1/θ² − (1 + cos θ) / (2 θ sin θ) = 1/12 + θ²/720 + θ⁴/30240 + …
    c_big = 1.0 / ths**2 - (1.0 + np.cos(ths)) / (2.0 * ths * np.sin(ths))
    c_small = 1.0 / 12.0 + th2 / 720.0 + th2 * th2 / 30240.0
    c = np.where(small, c_small, c_big)
    pxw = np.cross(phi, w, axis=0)
    return w + 0.5 * pxw + c * np.cross(phi, pxw, axis=0)


class RotationReference:
    """The Riemannian cubic on SO(3) through the keyframe rotations (one BVP).

    Args:
        rotations: ``(n, 3, 3)`` keyframe rotations.
        times: ``(n,)`` strictly increasing times.
        omega_start, omega_end: ``(3,)`` body angular velocities at the ends.
        tol: solve_bvp tolerance on the collocation residual.
        nodes: initial mesh size on τ ∈ [0, 1].
    """

    def __init__(self, rotations, times, omega_start, omega_end, tol=1e-10, nodes=101):
        self.R = np.asarray(rotations, np.float64)
        self.times = np.asarray(times, np.float64)
        self.h = np.diff(self.times)
        w0 = np.asarray(omega_start, np.float64)
        w1 = np.asarray(omega_end, np.float64)
        n = self.R.shape[0]
        self.nseg = S = n - 1
        self.rel = np.stack([_log(self.R[i].T @ self.R[i + 1]) for i in range(S)])
        h = self.h

        def fun(tau, y):
            dy = np.empty_like(y)
            for i in range(S):
                Y = y[12 * i : 12 * i + 12]
                phi, w, wd, wdd = Y[0:3], Y[3:6], Y[6:9], Y[9:12]
                o = 12 * i
                dy[o : o + 3] = h[i] * _jr_inv_apply(phi, w)
                dy[o + 3 : o + 6] = h[i] * wd
                dy[o + 6 : o + 9] = h[i] * wdd
                dy[o + 9 : o + 12] = -h[i] * np.cross(w, wdd, axis=0)
            return dy

        def bc(ya, yb):
            res = []
            for i in range(S):
                o = 12 * i
                res.append(ya[o : o + 3])  # φᵢ(0) = 0
                res.append(yb[o : o + 3] - self.rel[i])  # φᵢ(1) = log(Rᵢᵀ Rᵢ₊₁)
            res.append(ya[3:6] - w0)
            res.append(yb[12 * (S - 1) + 3 : 12 * (S - 1) + 6] - w1)
            for i in range(S - 1):
                o, q = 12 * i, 12 * (i + 1)
                res.append(yb[o + 3 : o + 6] - ya[q + 3 : q + 6])  # ω continuous
                res.append(yb[o + 6 : o + 9] - ya[q + 6 : q + 9])  # ω̇ continuous
            return np.concatenate(res)

        # Initial guess: the geodesic on each segment (linear φ, constant ω).
        tau = np.linspace(0.0, 1.0, nodes)
        y0 = np.zeros((12 * S, tau.size))
        for i in range(S):
            y0[12 * i : 12 * i + 3] = np.outer(self.rel[i], tau)
            y0[12 * i + 3 : 12 * i + 6] = (self.rel[i] / h[i])[:, None]
        sol = solve_bvp(fun, bc, tau, y0, tol=tol, max_nodes=200_000)
        if not sol.success:
            raise RuntimeError(f"solve_bvp failed: {sol.message}")
        self.sol = sol
        self.max_bc_residual = float(np.max(np.abs(bc(sol.y[:, 0], sol.y[:, -1]))))

    def _locate(self, t):
        t = np.asarray(t, np.float64)
        i = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self.nseg - 1)
        tau = (t - self.times[i]) / self.h[i]
        return i, tau

    def state(self, t):
        """``(i, φ, ω, ω̇, ω̈)`` at times t (any shape), i the segment index."""
        t = np.asarray(t, np.float64)
        i, tau = self._locate(t.reshape(-1))
        Y = self.sol.sol(tau)  # (12 S, K)
        cols = np.arange(tau.size)
        parts = []
        for k in range(4):
            rows = 12 * i[:, None] + 3 * k + np.arange(3)[None, :]
            parts.append(Y[rows, cols[:, None]].reshape(*t.shape, 3))
        return (i.reshape(t.shape), *parts)

    def rotation(self, t):
        """``(..., 3, 3)`` rotations R(t) = Rᵢ exp(φ̂)."""
        t = np.asarray(t, np.float64)
        i, phi, _, _, _ = self.state(t)
        E = _exp(phi.reshape(-1, 3)).reshape(*t.shape, 3, 3)
        return self.R[i] @ E

    def omega(self, t):
        """``(..., 3)`` body angular velocity."""
        return self.state(t)[2]

    def energy(self, points_per_step=8):
        """``∫ |ω̇|² dt``, Gauss–Legendre on every mesh interval of the BVP solution."""
        x, w = np.polynomial.legendre.leggauss(points_per_step)
        mesh = self.sol.x
        a, b = mesh[:-1, None], mesh[1:, None]
        tau = (a + 0.5 * (b - a) * (x + 1)).reshape(-1)
        wts = (0.5 * (b - a) * w).reshape(-1)
        Y = self.sol.sol(tau)
        total = 0.0
        for i in range(self.nseg):
            wd = Y[12 * i + 6 : 12 * i + 9]
            total += self.h[i] * np.sum(wts * np.sum(wd * wd, 0))
        return float(total)


def translation_reference(poses, times, v_start, v_end):
    """The clamped C² cubic spline of the world positions (scipy CubicSpline)."""
    P = np.asarray(poses, np.float64)
    s0 = P[0, :3, :3] @ np.asarray(v_start, np.float64)
    s1 = P[-1, :3, :3] @ np.asarray(v_end, np.float64)
    return CubicSpline(
        np.asarray(times, np.float64), P[:, :3, 3], axis=0, bc_type=((1, s0), (1, s1))
    )


def park_brockett_reference(kf, tol=1e-10):
    """Minimum-acceleration motion under Park–Brockett, independent of se3jax.

    Args:
        kf: a ``se3jax.Keyframes`` with both end twists given (body, ``(ω, v)``).
        tol: solve_bvp tolerance for the rotational BVP.

    Returns:
        ``pose(t) -> (*t.shape, 4, 4)`` numpy float64 poses; the callable also
        carries ``.rotation`` (a :class:`RotationReference`), ``.translation``
        (the scipy CubicSpline) and ``.energy(alpha=1, beta=1)``, the energy
        ``∫ α|ω̇|² + β|p̈|² dt`` of the reference curve.
    """
    if kf.twist_start is None or kf.twist_end is None:
        raise ValueError("park_brockett_reference needs both end twists")
    P = np.asarray(kf.poses, np.float64)
    times = np.asarray(kf.times, np.float64)
    ts = np.asarray(kf.twist_start, np.float64)
    te = np.asarray(kf.twist_end, np.float64)
    rot = RotationReference(P[:, :3, :3], times, ts[:3], te[:3], tol=tol)
    trans = translation_reference(P, times, ts[3:], te[3:])

    def pose(t):
        t = np.asarray(t, np.float64)
        T = np.zeros((*t.shape, 4, 4))
        T[..., :3, :3] = rot.rotation(t)
        T[..., :3, 3] = trans(t)
        T[..., 3, 3] = 1.0
        return T

    def energy(alpha=1.0, beta=1.0):
        # p̈ is piecewise linear: two-point Gauss–Legendre is exact for |p̈|².
        x = np.array([-1.0, 1.0]) / np.sqrt(3.0)
        a, b = times[:-1, None], times[1:, None]
        t = (a + 0.5 * (b - a) * (x + 1)).reshape(-1)
        wts = np.broadcast_to(0.5 * (b - a), (times.size - 1, 2)).reshape(-1)
        acc = trans(t, 2)
        e_trans = float(np.sum(wts * np.sum(acc * acc, -1)))
        return alpha * rot.energy() + beta * e_trans

    pose.rotation = rot
    pose.translation = trans
    pose.energy = energy
    return pose
