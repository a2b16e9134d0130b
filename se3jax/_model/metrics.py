"""Left-invariant metrics on SE(3): Park–Brockett, the Klein form, any W.

A left-invariant (pseudo-)metric is a symmetric 6x6 form W on se(3), in the
``(ω, v)`` order of twists. Its Levi-Civita connection along a curve with body
twist V gives the covariant acceleration, in body coordinates,

    A = ∇_V V = V̇ − W⁻¹ ad_Vᵀ W V,

and the paper's energy is ``∫ ⟨A, A⟩_W dt``. The covariant jerk (the
minimum-jerk energy's integrand) is ``J = ∇_V A = Ȧ + ∇̃(V, A)``, with
``∇̃(X, Y) = ½([X, Y] − W⁻¹(ad_Xᵀ W Y + ad_Yᵀ W X))`` the connection on
left-invariant fields. For Park–Brockett
``W = diag(αI, βI)`` this is ``(ω̇, v̇ + ω × v) = (ω̇, Rᵀp̈)`` and
``J = (ω̈ + ½ ω × ω̇, Rᵀp⃛)``; for the Klein form ``[[0, I], [I, 0]]``
(bi-invariant) ``A = V̇`` and ``J = V̈ + ½ [V, V̇]``.

Metrics are equinox Modules (pytrees): their parameters can be traced, batched
and differentiated.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from se3jax._util.checks import as_array, is_concrete
from se3jax.lie.phi import cross as _cross
from se3jax.lie.so3 import skew

__all__ = ["Klein", "LeftInvariant", "Metric", "ParkBrockett", "ProductMetric"]

_Twist = Float[Array, "*b 6"]


class Metric(eqx.Module):
    """A left-invariant form W on se(3) (abstract base).

    Subclasses provide :meth:`matrix`; the rest follows from it, with closed
    forms where the structure allows.
    """

    #: Whether W is positive definite *by construction* (static: solvers that
    #: minimise dispatch on it at trace time). ``None`` means "check the values".
    definite: bool | None = eqx.field(static=True, default=None, kw_only=True)

    def matrix(self) -> Float[Array, "6 6"]:
        """The 6x6 form W, ``(ω, v)`` order."""
        raise NotImplementedError

    def product_parts(self):
        """``(J, β, isotropic)`` if W is ``blockdiag(J, βI)`` by construction, else None.

        Static in structure (decided by the metric's type, not its values):
        under such a W the minimum-acceleration problem splits into a
        rotation problem under J and a Euclidean one for the position.
        """
        return None

    def is_positive_definite(self) -> Bool[Array, ""]:
        """Whether W is positive definite (a traced boolean for LeftInvariant)."""
        W = self.matrix()
        return jnp.all(jnp.linalg.eigvalsh(0.5 * (W + W.T)) > 0)

    def inner(self, a: _Twist, b: _Twist) -> Float[Array, "*b"]:
        """``⟨a, b⟩_W = aᵀ W b`` over the last axis (broadcasts)."""
        return jnp.einsum("...i,ij,...j->...", a, self.matrix().astype(a.dtype), b)

    def covariant_accel(self, V: _Twist, Vdot: _Twist) -> _Twist:
        """Covariant acceleration ``V̇ − W⁻¹ ad_Vᵀ W V`` in body coordinates.

        A subclass that overrides it must keep the form ``V̇ + f(V)``: the
        structured Hessian (``HermiteScheme.energy_hessian``) and Gauss–Newton's
        closed-form point Jacobian (``se3jax._methods.pointjac``) rely on the
        acceleration being affine in V̇ with identity coefficient (otherwise
        Gauss–Newton's gradient, and so its solution, would be wrong).

        Args:
            V: body twist ``(..., 6)``.
            Vdot: its time derivative ``(..., 6)``.

        Returns:
            ``(..., 6)``.
        """
        V, Vdot = jnp.asarray(V), jnp.asarray(Vdot)
        W = self.matrix().astype(V.dtype)
        WV = jnp.einsum("ij,...j->...i", W, V)
        X = _ad_transpose(V, WV)
        # One factorisation of W for all points (solve() with X[..., None]
        # would broadcast W and factorise it once per point).
        Y = jnp.linalg.solve(W, X.reshape(-1, 6).T).T.reshape(X.shape)
        return Vdot - Y

    def _solve(self, X: Array) -> Array:
        # W⁻¹X over the last axis, one factorisation for all points.
        W = self.matrix().astype(X.dtype)
        return jnp.linalg.solve(W, X.reshape(-1, 6).T).T.reshape(X.shape)

    def connection(self, X: _Twist, Y: _Twist) -> _Twist:
        """``∇̃(X, Y) = ½([X, Y] − W⁻¹(ad_Xᵀ W Y + ad_Yᵀ W X))`` (body coordinates).

        The Levi-Civita connection of W on left-invariant fields: along a
        curve with body twist V, a field with body coordinates Y has
        ``∇_V Y = Ẏ + ∇̃(V, Y)``. Broadcasts over leading axes.
        """
        X, Y = jnp.asarray(X), jnp.asarray(Y)
        W = self.matrix().astype(X.dtype)
        WX = jnp.einsum("ij,...j->...i", W, X)
        WY = jnp.einsum("ij,...j->...i", W, Y)
        S = self._solve(_ad_transpose(X, WY) + _ad_transpose(Y, WX))
        return 0.5 * (_ad(X, Y) - S)

    def covariant_jerk(self, V: _Twist, Vdot: _Twist, Vddot: _Twist) -> _Twist:
        """Covariant jerk ``J = ∇_V A = Ȧ + ∇̃(V, A)``, ``A`` the covariant acceleration.

        ``Ȧ = V̈ − W⁻¹(ad_V̇ᵀ W V + ad_Vᵀ W V̇)``. Affine in V̈ with identity
        coefficient, as the acceleration is in V̇.

        Args:
            V, Vdot, Vddot: body twist and its first two time derivatives,
                ``(..., 6)`` each.

        Returns:
            ``(..., 6)``.
        """
        V, Vdot, Vddot = jnp.asarray(V), jnp.asarray(Vdot), jnp.asarray(Vddot)
        W = self.matrix().astype(V.dtype)
        WV = jnp.einsum("ij,...j->...i", W, V)
        WVd = jnp.einsum("ij,...j->...i", W, Vdot)
        A = self.covariant_accel(V, Vdot)
        Adot = Vddot - self._solve(_ad_transpose(Vdot, WV) + _ad_transpose(V, WVd))
        return Adot + self.connection(V, A)


def _ad(X: Array, Y: Array) -> Array:
    # [X, Y] = ad_X Y = (ω_X × ω_Y, ω_X × v_Y + v_X × ω_Y).
    wx, vx = X[..., :3], X[..., 3:]
    wy, vy = Y[..., :3], Y[..., 3:]
    return jnp.concatenate([_cross(wx, wy), _cross(wx, vy) + _cross(vx, wy)], -1)


def _ad_transpose(V: Array, X: Array) -> Array:
    # ad_Vᵀ X with ad_V = [[ω̂, 0], [v̂, ω̂]] and ω̂ᵀ = −ω̂:
    # (−ω × X_ω − v × X_v, −ω × X_v).
    w, v = V[..., :3], V[..., 3:]
    xw, xv = X[..., :3], X[..., 3:]
    return -jnp.concatenate([_cross(w, xw) + _cross(v, xv), _cross(w, xv)], axis=-1)


class ParkBrockett(Metric):
    """Park–Brockett metric ``W = diag(αI₃, βI₃)`` (a product metric).

    Rotation and translation decouple; ``A = (ω̇, v̇ + ω × v)``. The minimum-
    acceleration curve does not depend on α, β (both > 0), but the energy does.

    Args:
        alpha: weight of the rotational part (finite, nonzero; > 0 for the
            minimising solvers).
        beta: weight of the translational part (likewise).

    Raises:
        ValueError: concrete α or β not finite, or zero (W singular).
    """

    alpha: Float[Array, ""]
    beta: Float[Array, ""]

    def __init__(self, alpha: ArrayLike = 1.0, beta: ArrayLike = 1.0):
        self.alpha = as_array(alpha, dtype=jnp.result_type(float, alpha))
        self.beta = as_array(beta, dtype=jnp.result_type(float, beta))
        self.definite = None
        for name in ("alpha", "beta"):
            x = getattr(self, name)
            if not is_concrete(x):
                continue
            v = np.asarray(x)  # host-side checks: no device program to compile
            if not np.all(np.isfinite(v) & (v != 0)):
                what = "not finite" if not np.all(np.isfinite(v)) else "zero"
                raise ValueError(
                    f"ParkBrockett: {name} = {x.tolist()} is {what} (W = diag(αI, βI) "
                    "must be finite and nonsingular)"
                )

    def matrix(self) -> Float[Array, "6 6"]:
        d = jnp.concatenate(
            [jnp.broadcast_to(self.alpha, 3), jnp.broadcast_to(self.beta, 3)]
        )
        return jnp.diag(d)

    def is_positive_definite(self) -> Bool[Array, ""]:
        return (self.alpha > 0) & (self.beta > 0)

    def product_parts(self):
        return self.alpha * jnp.eye(3, dtype=self.alpha.dtype), self.beta, True

    def inner(self, a: _Twist, b: _Twist) -> Float[Array, "*b"]:
        alpha, beta = self.alpha.astype(a.dtype), self.beta.astype(a.dtype)
        return alpha * jnp.sum(a[..., :3] * b[..., :3], -1) + beta * jnp.sum(
            a[..., 3:] * b[..., 3:], -1
        )

    def covariant_accel(self, V: _Twist, Vdot: _Twist) -> _Twist:
        V, Vdot = jnp.asarray(V), jnp.asarray(Vdot)
        w, v = V[..., :3], V[..., 3:]
        return jnp.concatenate([Vdot[..., :3], Vdot[..., 3:] + _cross(w, v)], -1)

    def connection(self, X: _Twist, Y: _Twist) -> _Twist:
        # ½[X, Y] on the rotations, ω_X × v_Y on the translations (α, β cancel).
        X, Y = jnp.asarray(X), jnp.asarray(Y)
        return jnp.concatenate(
            [0.5 * _cross(X[..., :3], Y[..., :3]), _cross(X[..., :3], Y[..., 3:])], -1
        )

    def covariant_jerk(self, V: _Twist, Vdot: _Twist, Vddot: _Twist) -> _Twist:
        # (ω̈ + ½ ω × ω̇, v̈ + ω̇ × v + 2 ω × v̇ + ω × (ω × v)) = (…, Rᵀp⃛).
        V, Vdot, Vddot = jnp.asarray(V), jnp.asarray(Vdot), jnp.asarray(Vddot)
        w, v, wd, vd = V[..., :3], V[..., 3:], Vdot[..., :3], Vdot[..., 3:]
        return jnp.concatenate(
            [
                Vddot[..., :3] + 0.5 * _cross(w, wd),
                Vddot[..., 3:]
                + _cross(wd, v)
                + 2 * _cross(w, vd)
                + _cross(w, _cross(w, v)),
            ],
            -1,
        )


class Klein(Metric):
    """The Klein form ``W = [[0, I], [I, 0]]``: bi-invariant and indefinite.

    ``⟨ξ, ξ⟩ = 2 ω·v``, so the "energy" can be negative; its critical curves
    (``A = V̇``, so cubics in the exp-map coordinates' sense) are saddles, not
    minima: find them with ``solver="newton"``.
    """

    def __init__(self):
        self.definite = False

    def matrix(self) -> Float[Array, "6 6"]:
        z, i = jnp.zeros((3, 3)), jnp.eye(3)
        return jnp.block([[z, i], [i, z]])

    def is_positive_definite(self) -> Bool[Array, ""]:
        return jnp.asarray(False)

    def inner(self, a: _Twist, b: _Twist) -> Float[Array, "*b"]:
        return jnp.sum(a[..., :3] * b[..., 3:], -1) + jnp.sum(
            a[..., 3:] * b[..., :3], -1
        )

    def covariant_accel(self, V: _Twist, Vdot: _Twist) -> _Twist:
        # ad_Vᵀ W V = 0 for the bi-invariant form.
        return jnp.asarray(Vdot)

    def connection(self, X: _Twist, Y: _Twist) -> _Twist:
        return 0.5 * _ad(jnp.asarray(X), jnp.asarray(Y))

    def covariant_jerk(self, V: _Twist, Vdot: _Twist, Vddot: _Twist) -> _Twist:
        return jnp.asarray(Vddot) + 0.5 * _ad(jnp.asarray(V), jnp.asarray(Vdot))


class LeftInvariant(Metric):
    """Any symmetric left-invariant form W (e.g. a rigid body's spatial inertia).

    For minimisation W must be positive definite; a coupled W (off-diagonal
    blocks, e.g. a centre of mass away from the body origin) couples rotation
    and translation and changes the optimal curve.

    Args:
        W: ``(6, 6)`` symmetric matrix in ``(ω, v)`` order (integers are cast
            to float).

    Raises:
        ValueError: wrong shape; concrete W not finite, not symmetric (beyond
            √eps relative), or numerically singular. Definiteness is checked
            by the solvers that need it.
    """

    W: Float[Array, "6 6"]

    def __init__(self, W: ArrayLike):
        W = jnp.asarray(W)
        if W.shape != (6, 6):
            raise ValueError(f"LeftInvariant: W must have shape (6, 6), got {W.shape}")
        if not jnp.issubdtype(W.dtype, jnp.floating):
            W = W.astype(float)
        self.W = W
        self.definite = None
        if is_concrete(W):
            from se3jax._model.validate import metric_messages

            msgs = metric_messages(self, False, W.dtype)
            if msgs:
                raise ValueError("LeftInvariant: " + "; ".join(msgs))

    def matrix(self) -> Float[Array, "6 6"]:
        return self.W

    @staticmethod
    def product(J: ArrayLike, beta: ArrayLike = 1.0) -> ProductMetric:
        """``W = blockdiag(J, βI)``, flagged as such: see :class:`ProductMetric`."""
        return ProductMetric(J, beta)

    @staticmethod
    def spatial_inertia(
        mass: ArrayLike, inertia_com: ArrayLike, com: ArrayLike
    ) -> LeftInvariant:
        """The kinetic-energy metric of a rigid body, in ``(ω, v)`` order.

        Args:
            mass: total mass m.
            inertia_com: ``(3, 3)`` rotational inertia about the centre of mass,
                in body axes.
            com: ``(3,)`` centre of mass in the body frame.

        Returns:
            ``LeftInvariant([[I_c − m ĉ², m ĉ], [−m ĉ, m I]])`` (ĉ = skew(com)),
            so that ``½ Vᵀ W V`` is the kinetic energy.
        """
        m = jnp.asarray(mass, dtype=float)
        c = skew(jnp.asarray(com, dtype=m.dtype))
        Ic = jnp.asarray(inertia_com, dtype=m.dtype)
        W = jnp.block(
            [[Ic - m * c @ c, m * c], [-m * c, m * jnp.eye(3, dtype=m.dtype)]]
        )
        return LeftInvariant(W)


class ProductMetric(Metric):
    """``W = blockdiag(J, βI₃)``: a rotational inertia J and an isotropic translational weight.

    The metric of SO(3) under J times Euclidean ℝ³ (``|v| = |ṗ|`` for the body
    velocity ``v = Rᵀṗ``), so :func:`se3jax.min_accel` solves it split: the
    position is the clamped cubic spline of the keyframe positions and the
    rotation a Riemannian cubic on SO(3) under J. ``ParkBrockett(α, β)`` is
    the case ``J = αI``. Values are traced, so the structure is declared by
    the type (``LeftInvariant.product(J, β)``); ``LeftInvariant(W)`` with the
    same matrix is solved as a coupled SE(3) problem.

    Args:
        J: ``(3, 3)`` symmetric rotational block.
        beta: translational weight.

    Raises:
        ValueError: J not of shape (3, 3); concrete values not finite, not
            symmetric or singular.
    """

    J: Float[Array, "3 3"]
    beta: Float[Array, ""]

    def __init__(self, J: ArrayLike, beta: ArrayLike = 1.0):
        J = jnp.asarray(J)
        if J.shape != (3, 3):
            raise ValueError(f"ProductMetric: J must have shape (3, 3), got {J.shape}")
        if not jnp.issubdtype(J.dtype, jnp.floating):
            J = J.astype(float)
        self.J = J
        self.beta = jnp.asarray(beta, dtype=jnp.result_type(J.dtype, beta))
        self.definite = None
        if is_concrete(J) and is_concrete(self.beta):
            from se3jax._model.validate import metric_messages

            msgs = metric_messages(self, False, J.dtype)
            if msgs:
                raise ValueError("ProductMetric: " + "; ".join(msgs))

    def matrix(self) -> Float[Array, "6 6"]:
        z = jnp.zeros((3, 3), self.J.dtype)
        b = self.beta.astype(self.J.dtype) * jnp.eye(3, dtype=self.J.dtype)
        return jnp.block([[self.J, z], [z, b]])

    def product_parts(self):
        return self.J, self.beta, False
