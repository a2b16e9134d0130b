"""Piecewise geodesics (paper Figure 1a): Park–Brockett product curves and Klein screws."""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tol
from helpers import random_keyframes
from scipy.spatial.transform import Rotation

import se3jax as sj

L = sj.lie


def exact_pb(kf, t):
    """The Park–Brockett geodesic path in closed form: (R(t), p(t)), numpy float64."""
    P, T = np.asarray(kf.poses, np.float64), np.asarray(kf.times, np.float64)
    t = np.asarray(t, np.float64)
    i = np.clip(np.searchsorted(T, t, side="right") - 1, 0, len(T) - 2)
    s = (t - T[i]) / (T[i + 1] - T[i])
    R0, R1 = P[i, :3, :3], P[i + 1, :3, :3]
    w = Rotation.from_matrix(np.swapaxes(R0, -1, -2) @ R1).as_rotvec()
    R = R0 @ Rotation.from_rotvec(s[:, None] * w).as_matrix()
    p = P[i, :3, 3] + s[:, None] * (P[i + 1, :3, 3] - P[i, :3, 3])
    return R, p


def quarter_turn_keyframes(seed, n=5, dtype=np.float64):
    """Every segment rotates by exactly π/2 about a random axis and moves by |Δp| = 1."""
    rng = np.random.default_rng(seed)
    poses = [np.eye(4)]
    for _ in range(n - 1):
        ax = rng.normal(size=3)
        dp = rng.normal(size=3)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(
            np.pi / 2 * ax / np.linalg.norm(ax)
        ).as_matrix()
        T[:3, 3] = dp / np.linalg.norm(dp)
        poses.append(poses[-1] @ T)
    times = np.cumsum(np.r_[0.0, rng.uniform(0.5, 2.0, n - 1)])
    return sj.Keyframes(np.stack(poses).astype(dtype), times.astype(dtype))


def max_errors(traj, kf, num=2001):
    t = np.linspace(float(kf.times[0]), float(kf.times[-1]), num)
    R, p = exact_pb(kf, t)
    G = np.asarray(traj.pose(jnp.asarray(t, kf.dtype)), np.float64)
    return np.abs(G[:, :3, 3] - p).max(), np.abs(G[:, :3, :3] - R).max()


def test_passes_through_keyframes(dtype):
    kf = random_keyframes(0, n=6, dtype=dtype)
    g = sj.geodesic_path(kf)
    assert g.pose(kf.times).dtype == dtype
    assert g.coeffs.shape == ((kf.n - 1) * 16, 4, 6) and g.method == "geodesic"
    np.testing.assert_allclose(g.knots[::16], kf.times, rtol=0, atol=0)
    np.testing.assert_allclose(g.pose(kf.times), kf.poses, atol=tol(dtype, 1e-12, 2e-5))
    assert float(g.t0) == float(kf.times[0]) and float(g.t1) == float(kf.times[-1])


def test_is_the_product_curve(dtype):
    """Rotation Rᵢ exp(s log(RᵢᵀRᵢ₊₁)), position on the straight line at constant speed."""
    kf = random_keyframes(3, n=5, dtype=dtype)
    g = sj.geodesic_path(kf)
    dp, dR = max_errors(g, kf)
    scale = float(np.abs(np.diff(np.asarray(kf.poses[:, :3, 3]), axis=0)).max())
    assert dR <= tol(dtype, 1e-13, 2e-6), dR  # rotation exact to rounding
    assert dp <= tol(dtype, 1e-8, 2e-5) * scale, dp
    # body twist (ω, Rᵀṗ): constant rotation rate, constant world velocity
    mid = jnp.linspace(kf.times[0], kf.times[-1], 301)
    i = np.clip(
        np.searchsorted(np.asarray(kf.times), np.asarray(mid), "right") - 1, 0, 3
    )
    h = np.diff(np.asarray(kf.times, np.float64))[i]
    P = np.asarray(kf.poses, np.float64)
    w = Rotation.from_matrix(np.swapaxes(P[i, :3, :3], -1, -2) @ P[i + 1, :3, :3])
    V = np.asarray(g.twist(mid), np.float64)
    R = np.asarray(g.pose(mid), np.float64)[:, :3, :3]
    np.testing.assert_allclose(
        V[:, :3], w.as_rotvec() / h[:, None], atol=tol(dtype, 1e-12, 1e-4)
    )
    pdot = np.einsum("kij,kj->ki", R, V[:, 3:])
    vel = (P[i + 1, :3, 3] - P[i, :3, 3]) / h[:, None]
    np.testing.assert_allclose(
        pdot, vel, atol=tol(dtype, 1e-6, 1e-3) * np.abs(vel).max()
    )


def test_accuracy_at_quarter_turns():
    """Segments turning by π/2: ≤ 1e-8 per unit displacement at the default S = 16.

    The translation error falls like S⁻⁵ (≈ 2e-4 |Δp| θ⁴/S⁵): measured 1.2e-9 at
    S = 16, 3.7e-8 at S = 8.
    """
    errs = {}
    for S in (8, 16, 32):
        worst = 0.0
        for seed in range(3):
            kf = quarter_turn_keyframes(seed)
            dp, dR = max_errors(sj.geodesic_path(kf, samples_per_segment=S), kf)
            assert dR <= 1e-14
            worst = max(worst, dp)
        errs[S] = worst
    print("max position error per unit displacement:", errs)
    assert errs[16] <= 1e-8
    assert errs[8] / errs[16] > 20 and errs[16] / errs[32] > 20  # ≈ 32: fifth order


def test_klein_gives_screws(dtype):
    kf = random_keyframes(8, n=5, dtype=dtype)
    g = sj.geodesic_path(kf, sj.Klein())
    assert g.method == "geodesic-screw" and g.coeffs.shape[0] == kf.n - 1
    mid = 0.5 * (kf.times[:-1] + kf.times[1:])
    rel = L.log(L.inverse(kf.poses[:-1]) @ kf.poses[1:])
    np.testing.assert_allclose(
        g.pose(mid), kf.poses[:-1] @ L.exp(0.5 * rel), atol=tol(dtype, 1e-10, 1e-4)
    )
    np.testing.assert_allclose(
        g.twist(mid), rel / jnp.diff(kf.times)[:, None], atol=tol(dtype, 1e-10, 1e-4)
    )
    # The screw is not the Park–Brockett geodesic: its centre leaves the straight line.
    dp, _ = max_errors(g, kf)
    assert dp > 1e-2
    # ParkBrockett (any α, β) and None give the same path.
    a = sj.geodesic_path(kf)
    b = sj.geodesic_path(kf, sj.ParkBrockett(2.0, 0.3))
    np.testing.assert_array_equal(a.coeffs, b.coeffs)


def test_pure_rotations_and_translations_agree_with_screws():
    kf = random_keyframes(5, n=4)
    P = np.asarray(kf.poses)
    rot, trans = P.copy(), P.copy()
    rot[:, :3, 3] = P[0, :3, 3]  # rotations about a fixed point (the origin of A)
    trans[:, :3, :3] = P[0, :3, :3]
    ts = jnp.linspace(kf.times[0], kf.times[-1], 101)
    for Q in (rot, trans):
        k = sj.Keyframes(Q, kf.times)
        np.testing.assert_allclose(
            sj.geodesic_path(k).pose(ts),
            sj.geodesic_path(k, sj.Klein()).pose(ts),
            atol=1e-9,
        )


def test_energy_zero_on_geodesics(dtype):
    """Geodesics have zero covariant acceleration under their own metric."""
    kf = random_keyframes(2, n=5, dtype=dtype)
    pb = sj.ParkBrockett(1.0, 1.0)
    g = sj.geodesic_path(kf)
    screw = sj.geodesic_path(kf, sj.Klein())
    e_pb, e_screw = float(g.energy(pb)), float(screw.energy(pb))
    print(f"Park–Brockett energy: PB geodesics {e_pb:.2e}, screws {e_screw:.3f}")
    assert e_screw > 1.0
    assert abs(e_pb) <= tol(dtype, 1e-9, 1e-4) * e_screw
    assert abs(float(screw.energy(sj.Klein()))) <= tol(dtype, 1e-12, 1e-4) * e_screw
    # (the Park–Brockett density is ≥ 0, so every segment's energy is ≈ 0 too)


def test_ragged_batch_equals_individual_calls(dtype):
    sets = [random_keyframes(s, n=n, dtype=dtype) for s, n in ((0, 2), (1, 5), (2, 3))]
    batch = sj.stack(sets)
    ts = jnp.linspace(0.0, 1.0, 57, dtype=dtype)

    def sample(kf):
        tr = sj.geodesic_path(kf, samples_per_segment=8)
        t = tr.t0 + (tr.t1 - tr.t0) * ts
        return (
            tr.pose(t),
            tr.twist(t),
            tr.energy(sj.ParkBrockett()),
            tr.t1,
            tr.num_pieces,
        )

    P, V, E, t1, npieces = jax.jit(jax.vmap(sample))(batch)
    one = jax.jit(sample)
    for b, kf in enumerate(sets):
        Pi, Vi, Ei, t1i, _ = one(kf)
        assert int(npieces[b]) == (kf.n - 1) * 8
        assert float(t1[b]) == float(t1i) == float(kf.times[-1])
        np.testing.assert_allclose(P[b], Pi, atol=tol(dtype, 1e-12, 1e-5) * 10)
        np.testing.assert_allclose(V[b], Vi, atol=tol(dtype, 1e-10, 1e-3) * 10)
        np.testing.assert_allclose(E[b], Ei, atol=tol(dtype, 1e-10, 1e-3))


def test_jit_vmap_with_metric():
    kfs = jax.tree.map(
        lambda *x: jnp.stack(x), *[random_keyframes(s, n=4) for s in range(3)]
    )
    f = eqx.filter_jit(jax.vmap(functools.partial(sj.geodesic_path, metric=sj.Klein())))
    g = f(kfs)
    assert g.coeffs.shape == (3, 3, 4, 6)
    g = eqx.filter_jit(jax.vmap(sj.geodesic_path))(kfs)
    assert g.coeffs.shape == (3, 48, 4, 6)


def test_gradient_matches_finite_differences():
    kf = random_keyframes(11, n=4)
    ts = jnp.linspace(kf.times[0], kf.times[-1], 37)
    xi = jnp.array([0.3, -0.2, 0.5, 1.0, -0.4, 0.2])

    def loss(kf):
        return jnp.sum(jnp.sin(sj.geodesic_path(kf).pose(ts)[:, :3, :]) ** 2)

    L_ = jax.jit(loss)
    gk = jax.jit(jax.grad(loss))(kf)
    eps = 1e-5
    for i in (0, 1, 3):
        # pose i ← pose i · exp(e ξ): directional derivative ⟨∂L/∂Pᵢ, Pᵢ ξ̂⟩
        def moved(e, i=i):
            P = kf.poses.at[i].set(kf.poses[i] @ L.exp(e * xi))
            return L_(eqx.tree_at(lambda k: k.poses, kf, P))

        ad = float(jnp.sum(gk.poses[i] * (kf.poses[i] @ L.hat(xi))))
        fd = float((moved(eps) - moved(-eps)) / (2 * eps))
        assert abs(ad - fd) <= 1e-6 * max(abs(fd), 1.0), (i, ad, fd)

        # time i
        def shifted(e, i=i):
            return L_(eqx.tree_at(lambda k: k.times, kf, kf.times.at[i].add(e)))

        fd = float((shifted(eps) - shifted(-eps)) / (2 * eps))
        assert abs(float(gk.times[i]) - fd) <= 1e-6 * max(abs(fd), 1.0), (i, fd)


def test_argument_errors():
    kf = random_keyframes(0, n=3)
    with pytest.raises(ValueError, match=r"metric.*LeftInvariant.*no closed form"):
        sj.geodesic_path(kf, sj.LeftInvariant(np.eye(6)))
    with pytest.raises(ValueError, match="metric must be None"):
        sj.geodesic_path(kf, "klein")
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match="samples_per_segment"):
            sj.geodesic_path(kf, samples_per_segment=bad)
    # The former name still works, with a deprecation warning.
    with pytest.warns(DeprecationWarning, match="pieces_per_segment"):
        old = sj.geodesic_path(kf, pieces_per_segment=4)
    new = sj.geodesic_path(kf, samples_per_segment=4)
    np.testing.assert_array_equal(old.coeffs, new.coeffs)
