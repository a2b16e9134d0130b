"""Exp-map spline (both charts) and piecewise geodesics: paper §3, Figure 1a/1c."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tol
from helpers import (
    paper_keyframes,
    piece_limits,
    random_keyframes,
    spinning_keyframes,
)
from scipy.interpolate import CubicSpline

import se3jax as sj

L = sj.lie
CHARTS = ["global", "local"]


def _theta(R):
    return np.unwrap(np.arctan2(R[..., 1, 0], R[..., 0, 0]))


@pytest.mark.parametrize("chart", CHARTS)
def test_interpolates_keyframes_and_end_twists(chart, dtype):
    kf = random_keyframes(0, n=5, dtype=dtype, cumulative=(chart == "local"))
    traj = sj.expmap_spline(kf, chart)
    assert traj.pose(kf.times).dtype == dtype
    np.testing.assert_allclose(
        traj.pose(kf.times), kf.poses, atol=tol(dtype, 1e-11, 5e-5)
    )
    np.testing.assert_allclose(
        traj.twist(kf.times[0]), kf.twist_start, atol=tol(dtype, 1e-10, 1e-4)
    )
    np.testing.assert_allclose(
        traj.twist(kf.times[-1]), kf.twist_end, atol=tol(dtype, 1e-10, 2e-4)
    )


@pytest.mark.parametrize("chart", CHARTS)
def test_c2_at_keyframes(chart):
    kf = random_keyframes(1, n=6, cumulative=(chart == "local"))
    traj = sj.expmap_spline(kf, chart)
    for k in range(kf.n - 2):
        left = piece_limits(traj, k, 1)
        right = piece_limits(traj, k + 1, 0)
        for a, b in zip(left, right, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-9)


@pytest.mark.parametrize("chart", CHARTS)
def test_natural_ends(chart):
    kf = random_keyframes(2, n=4, twists=False, cumulative=(chart == "local"))
    traj = sj.expmap_spline(kf, chart)
    np.testing.assert_allclose(traj.pose(kf.times), kf.poses, atol=1e-11)
    # Natural end: zero second derivative of the interpolating coordinates.
    c_first, c_last = traj.coeffs[0], traj.coeffs[-1]
    h_last = float(kf.times[-1] - kf.times[-2])
    np.testing.assert_allclose(2 * c_first[2], 0, atol=1e-10)
    np.testing.assert_allclose(2 * c_last[2] + 6 * h_last * c_last[3], 0, atol=1e-9)


@pytest.mark.parametrize("chart", CHARTS)
def test_paper_example_rotation_is_clamped_cubic(chart, dtype):
    kf = paper_keyframes(dtype)
    traj = sj.expmap_spline(kf, chart)
    ts = np.linspace(0, 1, 201)
    ref = CubicSpline([0, 0.5, 1], [0, -1, np.pi / 3], bc_type=((1, -1.0), (1, 2.0)))(
        ts
    )
    np.testing.assert_allclose(
        _theta(np.asarray(traj.pose(ts.astype(dtype)))),
        ref,
        atol=tol(dtype, 1e-12, 2e-5),
    )
    # Planar motion stays planar.
    P = traj.pose(ts.astype(dtype))
    np.testing.assert_allclose(
        P[:, 2, :3], np.broadcast_to([0, 0, 1], (201, 3)), atol=tol(dtype, 1e-12, 1e-6)
    )
    np.testing.assert_allclose(P[:, 2, 3], 0, atol=tol(dtype, 1e-12, 1e-5))


def _random_C(seed):
    rng = np.random.default_rng(seed)
    return np.asarray(L.exp(np.concatenate([rng.normal(size=3), rng.normal(size=3)])))


@pytest.mark.parametrize("chart", CHARTS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bi_invariance(chart, seed):
    kf = random_keyframes(10 + seed, n=5, cumulative=(chart == "local"))
    C = _random_C(seed)
    ts = np.linspace(kf.times[0], kf.times[-1], 37)
    ref = np.asarray(sj.expmap_spline(kf, chart).pose(ts))
    # Change of inertial frame: C Aᵢ, twists unchanged.
    left = sj.Keyframes(C @ kf.poses, kf.times, kf.twist_start, kf.twist_end)
    np.testing.assert_allclose(
        sj.expmap_spline(left, chart).pose(ts), C @ ref, atol=1e-9
    )
    # Change of body frame: Aᵢ C, twists Ad(C⁻¹) V.
    AdCi = L.adjoint(L.inverse(C))
    right = sj.Keyframes(
        kf.poses @ C, kf.times, AdCi @ kf.twist_start, AdCi @ kf.twist_end
    )
    np.testing.assert_allclose(
        sj.expmap_spline(right, chart).pose(ts), ref @ C, atol=1e-9
    )


@pytest.mark.parametrize("chart", CHARTS)
def test_twist_and_rate_match_finite_differences(chart):
    kf = random_keyframes(3, n=4, cumulative=(chart == "local"))
    traj = sj.expmap_spline(kf, chart)
    ts = np.linspace(kf.times[0] + 1e-3, kf.times[-1] - 1e-3, 23)
    h = 1e-6
    dT = (traj.pose(ts + h) - traj.pose(ts - h)) / (2 * h)
    V_fd = L.vee(L.inverse(traj.pose(ts)) @ dT)
    np.testing.assert_allclose(
        traj.twist(ts), V_fd, atol=1e-6 * (1 + np.abs(V_fd).max())
    )
    Vd_fd = (traj.twist(ts + h) - traj.twist(ts - h)) / (2 * h)
    np.testing.assert_allclose(
        traj.twist_rate(ts), Vd_fd, atol=1e-5 * (1 + np.abs(Vd_fd).max())
    )


def test_many_turns_local_chart():
    kf = spinning_keyframes(n=20, turns=5)
    traj = sj.expmap_spline(kf, "local")
    assert bool(traj.info["converged"])
    np.testing.assert_allclose(traj.pose(kf.times), kf.poses, atol=1e-10)
    for k in range(kf.n - 2):
        for a, b in zip(
            piece_limits(traj, k, 1), piece_limits(traj, k + 1, 0), strict=True
        ):
            np.testing.assert_allclose(a, b, atol=1e-8)
    # The body really turns five times: integrate the angular speed.
    ts = np.linspace(kf.times[0], kf.times[-1], 4001)
    w = np.asarray(traj.twist(ts))[:, :3]
    axis = np.array([0.3, -0.5, 1.0]) / np.linalg.norm([0.3, -0.5, 1.0])
    turns = np.trapezoid(w @ axis, ts) / (2 * np.pi)
    np.testing.assert_allclose(turns, 5.0, atol=0.05)


def test_many_turns_global_chart_refuses():
    kf = spinning_keyframes(n=20, turns=5)
    with pytest.raises(ValueError, match="chart='local'"):
        sj.expmap_spline(kf, "global")
    with pytest.raises(Exception, match="chart='local'"):
        jax.block_until_ready(jax.jit(sj.expmap_spline)(kf).coeffs)


def test_global_chart_ok_info():
    kf = random_keyframes(4, n=4, cumulative=False)
    assert bool(sj.expmap_spline(kf).info["chart_ok"])


def test_unknown_chart():
    with pytest.raises(ValueError, match="chart must be 'global' or 'local'"):
        sj.expmap_spline(paper_keyframes(), chart="polar")


def test_batch_of_1000_in_one_jitted_call():
    kfs = [random_keyframes(100 + i, n=4, cumulative=False) for i in range(8)]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *kfs)
    big = jax.tree.map(lambda a: jnp.tile(a, (125,) + (1,) * (a.ndim - 1)), stacked)
    ts = jnp.linspace(0.0, 1.0, 100)

    @jax.jit
    def run(kf):
        def one(k):
            tr = sj.expmap_spline(k)
            return tr.pose(k.times[0] + ts * (k.times[-1] - k.times[0]))

        return jax.vmap(one)(kf)

    out = run(big)
    assert out.shape == (1000, 100, 4, 4)
    single = sj.expmap_spline(kfs[3]).pose(
        kfs[3].times[0] + ts * (kfs[3].times[-1] - kfs[3].times[0])
    )
    np.testing.assert_allclose(out[3], single, atol=1e-12)
    np.testing.assert_allclose(out[3 + 8 * 7], single, atol=1e-12)
    assert run._cache_size() == 1


@pytest.mark.parametrize("chart", CHARTS)
def test_vmap_local_and_global(chart):
    kfs = [
        random_keyframes(200 + i, n=5, cumulative=(chart == "local")) for i in range(3)
    ]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *kfs)
    t = jnp.asarray(0.7)
    out = jax.jit(jax.vmap(lambda k: sj.expmap_spline(k, chart).pose(k.times[0] + t)))(
        stacked
    )
    for i, k in enumerate(kfs):
        np.testing.assert_allclose(
            out[i], sj.expmap_spline(k, chart).pose(k.times[0] + t), atol=1e-12
        )


@pytest.mark.parametrize("chart", CHARTS)
def test_gradients_match_finite_differences(chart):
    kf = random_keyframes(5, n=4, cumulative=(chart == "local"))
    ts = jnp.linspace(0.05, 0.95, 7)
    target = jnp.asarray(np.random.default_rng(0).normal(size=(7, 4, 4)))

    def loss(poses_tangent, times, ts_, te_):
        poses = kf.poses @ L.exp(poses_tangent)
        k = sj.Keyframes(poses, times, ts_, te_)
        tr = sj.expmap_spline(k, chart)
        tt = times[0] + ts * (times[-1] - times[0])
        return jnp.sum(tr.pose(tt) * target) + 0.1 * jnp.sum(tr.twist(tt) ** 2)

    args = (jnp.zeros((kf.n, 6)), kf.times, kf.twist_start, kf.twist_end)
    grads = jax.grad(loss, argnums=(0, 1, 2, 3))(*args)
    rng = np.random.default_rng(1)
    for i, g in enumerate(grads):
        d = rng.normal(size=np.shape(args[i]))
        if i == 1:  # keep times increasing
            d = d * 0.01
        eps = 1e-6
        a_plus = list(args)
        a_minus = list(args)
        a_plus[i] = args[i] + eps * d
        a_minus[i] = args[i] - eps * d
        fd = (loss(*a_plus) - loss(*a_minus)) / (2 * eps)
        np.testing.assert_allclose(np.sum(np.asarray(g) * d), fd, rtol=1e-6, atol=1e-8)


def test_float32_gradients_finite():
    kf = random_keyframes(6, n=4, dtype=np.float32, cumulative=False)
    g = jax.grad(
        lambda P: jnp.sum(
            sj.expmap_spline(
                sj.Keyframes(P, kf.times, kf.twist_start, kf.twist_end)
            ).pose(jnp.float32(0.5))
        )
    )(kf.poses)
    assert g.dtype == np.float32 and np.isfinite(g).all()


def test_energy_quadrature_converged():
    kf = random_keyframes(7, n=4, cumulative=False)
    traj = sj.expmap_spline(kf)
    for metric in (sj.ParkBrockett(1.0, 2.0), sj.Klein()):
        e16 = traj.energy(metric)
        e64 = traj.energy(metric, points_per_piece=64)
        np.testing.assert_allclose(e16, e64, rtol=1e-10)


def test_geodesic_path_klein_screws():
    # sj.Klein(): screw motions (the default, Park–Brockett: tests/test_geodesic.py)
    kf = random_keyframes(8, n=5)
    g = sj.geodesic_path(kf, sj.Klein())
    np.testing.assert_allclose(g.pose(kf.times), kf.poses, atol=1e-11)
    # Constant body twist log(Aᵢ⁻¹Aᵢ₊₁)/hᵢ on each segment, zero twist rate.
    mid = 0.5 * (kf.times[:-1] + kf.times[1:])
    rel = L.log(L.inverse(kf.poses[:-1]) @ kf.poses[1:]) / np.diff(kf.times)[:, None]
    np.testing.assert_allclose(g.twist(mid), rel, atol=1e-10)
    np.testing.assert_allclose(g.twist_rate(mid), 0, atol=1e-10)
    # Halfway along a screw: exp(½ log(Aᵢ⁻¹Aᵢ₊₁)).
    np.testing.assert_allclose(
        g.pose(mid),
        kf.poses[:-1] @ L.exp(0.5 * L.log(L.inverse(kf.poses[:-1]) @ kf.poses[1:])),
        atol=1e-10,
    )
    # grad through it
    gr = jax.grad(
        lambda P: jnp.sum(
            sj.geodesic_path(sj.Keyframes(P, kf.times), sj.Klein()).pose(mid)
        )
    )(kf.poses)
    assert np.isfinite(gr).all()


def test_keyframes_shape_errors():
    P = np.stack([np.eye(4)] * 3)
    with pytest.raises(ValueError, match="times must have shape"):
        sj.Keyframes(P, np.zeros(4))
    with pytest.raises(ValueError, match="poses must have shape"):
        sj.Keyframes(np.zeros((3, 3, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="twist_start must have shape"):
        sj.Keyframes(P, np.arange(3.0), np.zeros(5))
    with pytest.raises(ValueError, match="at least 2 keyframes"):
        sj.Keyframes(P[:1], np.zeros(1))


def test_keyframes_accept_jaxlie():
    kf = random_keyframes(9, n=3)
    se3 = L.to_jaxlie(kf.poses)
    kf2 = sj.Keyframes(se3, kf.times, kf.twist_start, kf.twist_end)
    np.testing.assert_allclose(kf2.poses, kf.poses, atol=1e-12)


def test_error_if_is_equinox_under_jit():
    # Under jit the global-chart check is staged with equinox.error_if.
    # It guards every output leaf, so it cannot be optimised away.
    kf = spinning_keyframes(n=8, turns=2)
    with pytest.raises(eqx.EquinoxRuntimeError, match="chart='local'"):
        jax.block_until_ready(eqx.filter_jit(lambda k: sj.expmap_spline(k).coeffs)(kf))
    with pytest.raises(jax.errors.JaxRuntimeError, match="chart='local'"):
        jax.block_until_ready(jax.jit(lambda k: sj.expmap_spline(k).coeffs)(kf))
