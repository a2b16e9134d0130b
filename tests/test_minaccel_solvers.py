"""Minimum-acceleration motions: Klein saddles, invariances, metrics, every solver, arguments."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import paper_keyframes, random_keyframes
from paper import TS, paper_exact, paper_solve

import se3jax as sj

L = sj.lie


def test_klein_stationary_planar_rotation():
    # Coupled Newton, m = 4: the program of
    # test_klein_decoupled_is_the_coupled_stationary_curve (n = 3, m = 4).
    tr = paper_solve("hermite", 4, metric="klein", solver="newton")
    info = tr.info
    assert bool(info["converged"])
    assert float(info["grad_norm"]) < 1e-6
    # A saddle, not a minimum (Remark 4.1: the Hessian is indefinite).
    n_pos, n_neg, _ = np.asarray(info["inertia"])
    assert n_neg > 0 and n_pos > 0 and not bool(info["is_minimum"])
    assert bool(tr.result == sj.RESULTS.successful)  # the saddle asked for
    T = np.asarray(tr.pose(TS))
    th = np.unwrap(np.arctan2(T[:, 1, 0], T[:, 0, 0]))
    np.testing.assert_allclose(th, paper_exact()[0], atol=1e-6)


def test_minimisers_refuse_klein():
    # Coupled, the Klein energy is the problem: a minimiser cannot find its
    # saddle. (Decoupled, the default, they minimise the rotation's energy.)
    for solver in ("gauss-newton", "lbfgs", "jaxopt-lm"):
        with pytest.raises(ValueError, match=r"solver='newton'.*decoupled"):
            sj.min_accel(paper_keyframes(), sj.Klein(), solver=solver, decouple=False)


def _random_C(seed):
    rng = np.random.default_rng(seed)
    return np.asarray(L.exp(np.concatenate([rng.normal(size=3), rng.normal(size=3)])))


def _solve_random(kf, metric, solver=None, decouple=None):
    return sj.min_accel(
        kf,
        metric,
        samples_per_segment=4,
        solver=solver,
        certify=False,
        decouple=decouple,
    )


@pytest.mark.slow
def test_klein_decoupled_is_the_coupled_stationary_curve():
    # se3jax/_methods/dual.py: the Klein form's discrete stationary curve is
    # the rotation's cubic and one banded solve with its Hessian; the coupled
    # Newton solve of the SE(3) problem (decouple=False) finds it another
    # way. The programs of test_klein_stationary_planar_rotation (coupled) and
    # test_klein_is_bi_invariant (decoupled), on a spatial problem.
    kf = random_keyframes(23, n=3)
    a = _solve_random(kf, sj.Klein())
    b = _solve_random(kf, sj.Klein(), solver="newton", decouple=False)
    assert a.method == "min_accel-split" and b.method == "min_accel-hermite"
    assert bool(a.info["converged"]) and bool(b.info["converged"])
    assert a.result == sj.RESULTS.successful  # the saddle asked for
    span = float(kf.times[-1] - kf.times[0])
    t = jnp.linspace(kf.times[0] - 0.05 * span, kf.times[-1] + 0.05 * span, 97)
    P, Pb = a.pose(t), b.pose(t)
    np.testing.assert_allclose(P, Pb, atol=1e-8 * (1 + float(jnp.max(jnp.abs(Pb)))))
    V, Vb = a.twist(t), b.twist(t)
    np.testing.assert_allclose(V, Vb, atol=1e-7 * (1 + float(jnp.max(jnp.abs(Vb)))))
    np.testing.assert_allclose(a.info["energy"], b.info["energy"], rtol=1e-9)
    # A saddle: as many negative as positive eigenvalues, none zero.
    np.testing.assert_array_equal(a.info["inertia"], b.info["inertia"])
    n_pos, n_neg, n_zero = np.asarray(a.info["inertia"])
    assert n_pos == n_neg > 0 and n_zero == 0 and not bool(a.info["is_minimum"])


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
    AdCi = L.adjoint(L.inverse(C))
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
    AdCi = L.adjoint(L.inverse(C))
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
    from se3jax._methods.minaccel import SOLVERS

    results = {s: _solve_random(kf, sj.ParkBrockett(), s) for s in SOLVERS}
    ref = np.asarray(results["newton"].pose(ts))
    for s, tr in results.items():
        assert bool(tr.info["converged"]), s
        np.testing.assert_allclose(tr.pose(ts), ref, atol=1e-6, err_msg=s)
        np.testing.assert_allclose(
            tr.info["energy"], results["newton"].info["energy"], rtol=1e-9
        )


@pytest.mark.slow
@pytest.mark.parametrize("m", [16, 64])
def test_preconditioned_lbfgs_reaches_the_default_optimum_on_fine_meshes(m):
    # Whitened by the banded JᵀJ, L-BFGS needs few iterations whatever m
    # (unpreconditioned, the energy's condition grows like m⁴).
    kf = random_keyframes(0, n=5)
    ts = np.linspace(kf.times[0], kf.times[-1], 101)
    ref = sj.min_accel(kf, samples_per_segment=m)
    tr = sj.min_accel(kf, samples_per_segment=m, solver="lbfgs")
    assert bool(tr.info["converged"]) and int(tr.info["iterations"]) <= 150
    np.testing.assert_allclose(tr.pose(ts), ref.pose(ts), atol=1e-7)
    assert float(tr.info["energy"]) <= float(ref.info["energy"]) * (1 + 1e-12)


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
        ({"scheme": "spectral"}, "scheme must be one of"),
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
    from se3jax._methods.minaccel import residual_factor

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
