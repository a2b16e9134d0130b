"""Minimum-acceleration motions (paper §4): accuracy, invariance, metrics, solvers."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    hermite_interpolant,
    paper_keyframes,
    piece_limits,
    random_keyframes,
)
from scipy.interpolate import CubicSpline

import se3jax as sj

L = sj.lie
TS = np.linspace(0.0, 1.0, 1001)


def _paper_exact_curves():
    kf = paper_keyframes()
    P = np.asarray(kf.poses)
    theta = CubicSpline([0, 0.5, 1], [0, -1, np.pi / 3], bc_type=((1, -1.0), (1, 2.0)))
    s0 = P[0, :3, :3] @ np.asarray(kf.twist_start)[3:]
    s1 = P[2, :3, :3] @ np.asarray(kf.twist_end)[3:]
    pos = CubicSpline([0, 0.5, 1], P[:, :3, 3], bc_type=((1, s0), (1, s1)))
    return theta, pos


@functools.cache
def paper_exact():
    """The exact Park–Brockett optimum of the paper's example (DESIGN.md)."""
    theta, pos = _paper_exact_curves()
    return theta(TS), pos(TS)


def paper_exact_nodes(m):
    """Exact poses and body twists at the nodes of m steps per segment."""
    theta, pos = _paper_exact_curves()
    t = np.linspace(0.0, 1.0, 2 * m + 1)
    c, s, z, o = np.cos(theta(t)), np.sin(theta(t)), 0 * t, 1 + 0 * t
    R = np.stack(
        [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2
    )
    g = np.zeros((t.size, 4, 4))
    g[:, :3, :3], g[:, :3, 3], g[:, 3, 3] = R, pos(t), 1.0
    w = np.stack([z, z, theta(t, 1)], -1)
    v = np.einsum("nji,nj->ni", R, pos(t, 1))
    return g, np.concatenate([w, v], -1), t


def planar_error(traj):
    T = np.asarray(traj.pose(jnp.asarray(TS, traj.knots.dtype)), np.float64)
    th = np.unwrap(np.arctan2(T[:, 1, 0], T[:, 0, 0]))
    theta, pos = paper_exact()
    return max(np.abs(th - theta).max(), np.abs(T[:, :3, 3] - pos).max())


@functools.cache
def paper_solve(scheme, m, dtype=np.float64, metric="pb", solver=None, certify=False):
    met = {"pb": sj.ParkBrockett(), "klein": sj.Klein()}[metric]
    return sj.min_accel(
        paper_keyframes(dtype),
        met,
        scheme=scheme,
        samples_per_segment=m,
        solver=solver,
        certify=certify,
    )


def _orders(errors):
    return [np.log2(a / b) for a, b in itertools.pairwise(errors)]


HERMITE_PLANAR_M = (2, 4, 8, 16, 32)


def test_hermite_converges_to_exact_planar_optimum():
    errs = [planar_error(paper_solve("hermite", m)) for m in HERMITE_PLANAR_M]
    orders = _orders(errs)
    print("hermite planar errors", errs, "orders", orders)
    for m in HERMITE_PLANAR_M:
        assert bool(paper_solve("hermite", m).info["converged"])
    # Fourth order once the steps resolve the motion: m = 2, 4 are pre-asymptotic
    # on this example (a 0.25 s step turns the body by up to 0.6 rad while it
    # moves 5 units), where the orders are ≈ 3.3, 3.4.
    assert min(orders[2:]) >= 3.5, (errs, orders)
    assert min(orders) >= 3.2, (errs, orders)
    assert errs[2] < 1e-3 and errs[-1] < 1e-5


def test_hermite_error_is_the_interpolation_error_of_its_space():
    """The solve is as accurate as the discrete space allows.

    The Hermite curve through the *exact* optimum's node poses and twists has
    an error of the same size as the solution's (and the same pre-asymptotic
    behaviour at m = 2, 4): no solver or quadrature change can do much better
    with these elements at a given m.
    """
    for m in (2, 4, 8, 16):
        g, V, t = paper_exact_nodes(m)
        e_int = planar_error(hermite_interpolant(g, V, t))
        e_sol = planar_error(paper_solve("hermite", m))
        print(f"m={m}: interpolant {e_int:.3e}, solution {e_sol:.3e}")
        assert 0.5 * e_int <= e_sol <= 2.5 * e_int, (m, e_int, e_sol)


def test_fd_converges_to_exact_planar_optimum():
    errs = [planar_error(paper_solve("fd", m)) for m in (8, 16, 32, 64)]
    orders = _orders(errs)
    print("fd planar errors", errs, "orders", orders)
    assert min(orders) >= 1.9, (errs, orders)
    for m in (8, 16, 32, 64):
        assert bool(paper_solve("fd", m).info["converged"])


def test_float32_hermite_matches_float64():
    e64 = planar_error(paper_solve("hermite", 8))
    tr32 = paper_solve("hermite", 8, np.float32)
    assert tr32.coeffs.dtype == np.float32
    assert bool(tr32.info["converged"])
    e32 = planar_error(tr32)
    assert e32 <= max(10 * e64, 1e-4) * 20, (e32, e64)  # 20: positions are O(20)


def test_trajectory_is_consistent_with_the_solve():
    kf = paper_keyframes()
    tr = paper_solve("hermite", 4, certify=True)
    info = tr.info
    assert bool(info["converged"]) and bool(info["is_minimum"])
    n_pos, n_neg, n_zero = np.asarray(info["inertia"])
    assert n_neg == 0 and n_zero == 0 and n_pos > 0
    # Through every keyframe, with the end twists.
    np.testing.assert_allclose(tr.pose(kf.times), kf.poses, atol=1e-10)
    np.testing.assert_allclose(tr.twist(kf.times[0]), kf.twist_start, atol=1e-9)
    np.testing.assert_allclose(tr.twist(kf.times[-1]), kf.twist_end, atol=1e-9)
    # C¹ at every node; twist_rate jumps (Hermite elements are C¹ by construction).
    for k in range(tr.coeffs.shape[0] - 1):
        a, b = piece_limits(tr, k, 1), piece_limits(tr, k + 1, 0)
        np.testing.assert_allclose(a[0], b[0], atol=1e-10)
        np.testing.assert_allclose(a[1], b[1], atol=1e-8)
    # Twist and its rate agree with finite differences of the curve.
    ts = np.linspace(0.01, 0.99, 17)
    h = 1e-6
    V_fd = L.vee(L.inverse(tr.pose(ts)) @ (tr.pose(ts + h) - tr.pose(ts - h)) / (2 * h))
    np.testing.assert_allclose(tr.twist(ts), V_fd, atol=1e-5)
    # Energy of the continuous curve = discrete energy up to the quadrature
    # error: 3-point Gauss–Legendre per step, O(h⁶) (measured 1.1e-5 relative
    # at m = 4, 1.2e-7 at m = 8; the pose error is O(h⁴), 7.1e-3 at m = 4).
    np.testing.assert_allclose(tr.energy(sj.ParkBrockett()), info["energy"], rtol=3e-5)
    assert float(info["energy"]) <= float(info["warm_start_energy"])


def test_twist_rate_jump_shrinks_under_refinement():
    jumps = []
    for m in (2, 4, 8):
        tr = paper_solve("hermite", m)
        jumps.append(
            max(
                np.abs(piece_limits(tr, k, 1)[2] - piece_limits(tr, k + 1, 0)[2]).max()
                for k in range(tr.coeffs.shape[0] - 1)
                if (k + 1) % m  # away from keyframes, where the optimum is C² too
            )
        )
    print("max twist-rate jump at nodes", jumps)
    assert jumps[0] > jumps[1] > jumps[2]


def test_gauss_newton_never_increases_energy():
    for m in (2, 4, 8):
        hist = np.asarray(paper_solve("hermite", m).info["energy_history"])
        hist = hist[np.isfinite(hist)]
        assert len(hist) >= 2
        assert np.all(np.diff(hist) <= 1e-12 * hist[0]), hist


def test_max_iters_one_is_not_converged():
    tr = sj.min_accel(
        paper_keyframes(), max_iters=1, samples_per_segment=4, certify=False
    )
    assert not bool(tr.info["converged"])
    assert int(tr.info["iterations"]) == 1


def test_klein_stationary_planar_rotation():
    # m = 4: the Klein program of test_klein_is_bi_invariant (n = 3, m = 4).
    tr = paper_solve("hermite", 4, metric="klein", solver="newton")
    info = tr.info
    assert bool(info["converged"])
    assert float(info["grad_norm"]) < 1e-6
    # A saddle, not a minimum (Remark 4.1: the Hessian is indefinite).
    n_pos, n_neg, _ = np.asarray(info["inertia"])
    assert n_neg > 0 and n_pos > 0 and not bool(info["is_minimum"])
    T = np.asarray(tr.pose(TS))
    th = np.unwrap(np.arctan2(T[:, 1, 0], T[:, 0, 0]))
    np.testing.assert_allclose(th, paper_exact()[0], atol=1e-6)


def test_minimisers_refuse_klein():
    for solver in ("gauss-newton", "lbfgs", "jaxopt-lm"):
        with pytest.raises(ValueError, match="solver='newton'"):
            sj.min_accel(paper_keyframes(), sj.Klein(), solver=solver)


def _random_C(seed):
    rng = np.random.default_rng(seed)
    return np.asarray(L.exp(np.concatenate([rng.normal(size=3), rng.normal(size=3)])))


def _solve_random(kf, metric, solver=None):
    return sj.min_accel(kf, metric, samples_per_segment=4, solver=solver, certify=False)


@pytest.mark.slow
def test_klein_is_bi_invariant():
    kf = random_keyframes(21, n=3)
    C = _random_C(3)
    ts = np.linspace(kf.times[0], kf.times[-1], 51)
    ref = _solve_random(kf, sj.Klein())
    assert bool(ref.info["converged"])
    left = _solve_random(
        sj.Keyframes(C @ kf.poses, kf.times, kf.twist_start, kf.twist_end), sj.Klein()
    )
    np.testing.assert_allclose(left.pose(ts), C @ ref.pose(ts), atol=1e-7)
    AdCi = L.Ad(L.inverse(C))
    right = _solve_random(
        sj.Keyframes(
            kf.poses @ C, kf.times, AdCi @ kf.twist_start, AdCi @ kf.twist_end
        ),
        sj.Klein(),
    )
    np.testing.assert_allclose(right.pose(ts), ref.pose(ts) @ C, atol=1e-7)


@pytest.mark.slow
def test_park_brockett_left_invariant_but_depends_on_body_frame():
    kf = random_keyframes(22, n=4)
    C = _random_C(4)
    ts = np.linspace(kf.times[0], kf.times[-1], 51)
    pb = sj.ParkBrockett()
    ref = _solve_random(kf, pb)
    left = _solve_random(
        sj.Keyframes(C @ kf.poses, kf.times, kf.twist_start, kf.twist_end), pb
    )
    np.testing.assert_allclose(left.pose(ts), C @ ref.pose(ts), atol=1e-7)
    AdCi = L.Ad(L.inverse(C))
    right = _solve_random(
        sj.Keyframes(
            kf.poses @ C, kf.times, AdCi @ kf.twist_start, AdCi @ kf.twist_end
        ),
        pb,
    )
    assert bool(right.info["converged"])
    # Same keyframes, same boundary twists, different body frame: a different motion.
    gap = np.abs(np.asarray(right.pose(ts)) - np.asarray(ref.pose(ts) @ C)).max()
    assert gap > 1e-3, gap


@pytest.mark.slow
def test_coupled_metric_changes_the_answer():
    kf = random_keyframes(23, n=4)
    W = sj.LeftInvariant.spatial_inertia(
        2.0, np.diag([0.3, 0.5, 0.7]), [0.8, -0.4, 0.3]
    )
    assert bool(W.is_positive_definite())
    pb_traj = _solve_random(kf, sj.ParkBrockett())
    w_traj = _solve_random(kf, W)
    assert bool(w_traj.info["converged"])
    ts = np.linspace(kf.times[0], kf.times[-1], 51)
    assert (
        np.abs(np.asarray(w_traj.pose(ts)) - np.asarray(pb_traj.pose(ts))).max() > 1e-3
    )
    e_w, e_pb = float(w_traj.energy(W)), float(pb_traj.energy(W))
    assert e_w < e_pb * (1 - 1e-4), (e_w, e_pb)
    # And the other way round under Park–Brockett.
    assert float(pb_traj.energy(sj.ParkBrockett())) < float(
        w_traj.energy(sj.ParkBrockett())
    )


@pytest.mark.slow
def test_every_solver_reaches_the_same_optimum():
    kf = random_keyframes(24, n=3)
    ts = np.linspace(kf.times[0], kf.times[-1], 41)
    results = {s: _solve_random(kf, sj.ParkBrockett(), s) for s in sj._minaccel.SOLVERS}
    ref = np.asarray(results["newton"].pose(ts))
    for s, tr in results.items():
        assert bool(tr.info["converged"]), s
        np.testing.assert_allclose(tr.pose(ts), ref, atol=1e-6, err_msg=s)
        np.testing.assert_allclose(
            tr.info["energy"], results["newton"].info["energy"], rtol=1e-9
        )


@pytest.mark.slow
def test_jaxopt_lm_runs_in_float32_under_x64():
    # jaxopt's LM update promotes a float32 state to float64 when x64 is on
    # (the suite runs with it); se3jax casts the loop carry back.
    kf = random_keyframes(24, n=3)
    kf32 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), kf)
    ts = np.linspace(kf.times[0], kf.times[-1], 41)
    tr = _solve_random(kf32, sj.ParkBrockett(), "jaxopt-lm")
    ref = _solve_random(kf, sj.ParkBrockett(), "gauss-newton")  # as above
    assert bool(tr.info["converged"])
    assert tr.info["energy"].dtype == jnp.float32
    T = tr.pose(jnp.asarray(ts, jnp.float32))
    assert T.dtype == jnp.float32
    np.testing.assert_allclose(T, ref.pose(ts), atol=1e-3)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"solver": "adam"}, "solver must be one of"),
        ({"scheme": "spectral"}, "scheme must be 'hermite' or 'fd'"),
        ({"samples_per_segment": 0}, "samples_per_segment must be an integer"),
        ({"samples_per_segment": 2.5}, "samples_per_segment must be an integer"),
        ({"max_iters": 0}, "max_iters must be an integer"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        sj.min_accel(paper_keyframes(), **kwargs)


def test_indefinite_left_invariant_refused_by_minimiser():
    W = np.diag([1.0, 1, 1, 1, 1, -1])
    with pytest.raises(ValueError, match="positive-definite"):
        sj.min_accel(paper_keyframes(), sj.LeftInvariant(W))


def test_metric_covariant_acceleration_closed_forms():
    rng = np.random.default_rng(0)
    V, Vd = rng.normal(size=(2, 6))
    pb = sj.ParkBrockett(2.0, 3.0)
    generic = sj.LeftInvariant(pb.matrix())
    np.testing.assert_allclose(
        pb.covariant_accel(V, Vd), generic.covariant_accel(V, Vd), atol=1e-12
    )
    np.testing.assert_allclose(
        pb.covariant_accel(V, Vd)[3:], Vd[3:] + np.cross(V[:3], V[3:])
    )
    kl = sj.Klein()
    np.testing.assert_allclose(
        sj.LeftInvariant(kl.matrix()).covariant_accel(V, Vd),
        kl.covariant_accel(V, Vd),
        atol=1e-12,
    )
    np.testing.assert_allclose(kl.inner(V, Vd), V @ kl.matrix() @ Vd)
    assert not bool(kl.is_positive_definite())


def test_jit_and_vmap_min_accel():
    kfs = [random_keyframes(30 + i, n=3) for i in range(3)]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *kfs)
    solve = jax.jit(
        jax.vmap(lambda k: sj.min_accel(k, samples_per_segment=4, certify=False))
    )
    out = solve(stacked)
    assert out.coeffs.shape[0] == 3
    for i, k in enumerate(kfs):
        single = sj.min_accel(k, samples_per_segment=4, certify=False)
        t = k.times[0] + 0.3
        np.testing.assert_allclose(
            jax.tree.map(lambda a, i=i: a[i], out).pose(t), single.pose(t), atol=1e-9
        )
    # Same shapes again: no recompilation.
    solve(stacked)
    assert solve._cache_size() == 1


def test_generic_covariant_acceleration_matches_definition():
    # A = V̇ − W⁻¹ ad_Vᵀ W V with the explicit 6x6 ad.
    rng = np.random.default_rng(1)
    V, Vd = rng.normal(size=(2, 6))
    M = rng.normal(size=(6, 6))
    W = M @ M.T + 6 * np.eye(6)
    ref = Vd - np.linalg.solve(W, np.asarray(L.ad(V)).T @ W @ V)
    np.testing.assert_allclose(
        sj.LeftInvariant(W).covariant_accel(V, Vd), ref, atol=1e-12
    )


def test_residual_factor_reproduces_metric():
    from se3jax._minaccel import residual_factor

    W = sj.LeftInvariant.spatial_inertia(
        2.0, np.diag([0.3, 0.5, 0.7]), [0.8, -0.4, 0.3]
    ).W
    U = residual_factor(W)
    np.testing.assert_allclose(U @ U.T, W, atol=1e-12)
    # The translational residual row is √m (A_v − ĉ A_ω): the centre of mass.
    c = np.array([0.8, -0.4, 0.3])
    np.testing.assert_allclose(U.T[3:, 3:], np.sqrt(2.0) * np.eye(3), atol=1e-12)
    np.testing.assert_allclose(
        U.T[3:, :3], -np.sqrt(2.0) * np.asarray(L.hat(c)), atol=1e-12
    )
