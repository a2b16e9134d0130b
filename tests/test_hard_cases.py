"""Hard cases a real motion brings, in float32 and float64.

Every min_accel problem here has n = 4 keyframes and both end twists, so each
dtype compiles one configuration (plus one for the 50-keyframe set).
"""

import functools

import jax
import numpy as np
import pytest
from conftest import tol
from helpers import random_keyframes

import se3jax as sj

L = sj.lie
TIMES = np.array([0.0, 0.7, 1.5, 2.0])


def solve(kf, metric=None, **kw):
    return sj.min_accel(kf, metric, certify=False, **kw)


def rot(axis, angle, p=(0.0, 0.0, 0.0)):
    a = np.asarray(axis, float)
    T = np.array(L.exp(np.concatenate([angle * a / np.linalg.norm(a), [0, 0, 0]])))
    T[:3, 3] = p
    return T


def keyframes(poses, dtype, ts=None, te=None, times=TIMES):
    rng = np.random.default_rng(5)
    ts = rng.normal(size=6) if ts is None else ts
    te = rng.normal(size=6) if te is None else te
    c = lambda a: np.asarray(a).astype(dtype)  # noqa: E731
    return sj.Keyframes(c(np.stack(poses)), c(times), c(ts), c(te))


def check_interpolates(traj, kf, rtol, twists=True):
    """Through every keyframe (relative to the position scale), end twists met."""
    K = np.asarray(kf.poses, np.float64)
    P = np.asarray(traj.pose(kf.times), np.float64)
    assert np.isfinite(np.asarray(traj.coeffs)).all()
    scale = max(1.0, np.abs(K[:, :3, 3]).max())
    np.testing.assert_allclose(P[:, :3, :3], K[:, :3, :3], atol=rtol)
    np.testing.assert_allclose(P[:, :3, 3], K[:, :3, 3], atol=rtol * scale)
    if not twists:
        return
    for t, V in ((kf.times[0], kf.twist_start), (kf.times[-1], kf.twist_end)):
        V = np.asarray(V, np.float64)
        got = np.asarray(traj.twist(t), np.float64)
        np.testing.assert_allclose(got, V, atol=rtol * max(1.0, np.abs(V).max()))


def all_methods(kf, global_chart=True):
    out = {"local": sj.expmap_spline(kf, "local"), "min_accel": solve(kf)}
    if global_chart:
        out["global"] = sj.expmap_spline(kf, "global")
    return out


def mid_rotvec(traj, kf, i):
    """Rotation vector of A_i⁻¹ γ(t) at the middle of segment i."""
    t = 0.5 * (kf.times[i] + kf.times[i + 1])
    return np.asarray(L.log(L.inverse(kf.poses[i]) @ traj.pose(t)))[:3]


def test_179_degrees_apart(dtype):
    axes = ([0, 0, 1], [1, 0, 0], [0, 1, 1])
    poses = [np.eye(4)]
    rng = np.random.default_rng(1)
    for ax in axes:
        poses.append(poses[-1] @ rot(ax, np.deg2rad(179), rng.normal(size=3)))
    kf = keyframes(poses, dtype)
    for name, tr in all_methods(kf, global_chart=False).items():
        check_interpolates(tr, kf, tol(dtype, 1e-10, 2e-5))
        assert bool(tr.info["converged"]), name
        for i, ax in enumerate(axes):  # turns the 179° way, not the 181° way
            assert mid_rotvec(tr, kf, i) @ np.asarray(ax) > 0, (name, i)
    g = sj.geodesic_path(kf)
    for i, ax in enumerate(axes):
        ax = np.asarray(ax) / np.linalg.norm(ax)
        np.testing.assert_allclose(
            mid_rotvec(g, kf, i), np.deg2rad(89.5) * ax, atol=tol(dtype, 1e-9, 1e-5)
        )


def test_180_degrees_apart_exact_matrix(dtype):
    # diag(1, −1, −1): π about ±x, skew part exactly zero. The documented choice:
    # the axis whose largest component is positive (+x).
    F = np.diag([1.0, -1, -1, 1])
    poses = [
        np.eye(4),
        F,
        F @ rot([0, 0, 1], 1.0, [1, 2, 3]),
        F @ rot([0, 1, 0], -1, [1, 0, 3]),
    ]
    kf = keyframes(poses, dtype, ts=np.zeros(6), te=np.zeros(6))
    g = sj.geodesic_path(kf)
    np.testing.assert_allclose(
        mid_rotvec(g, kf, 0), [np.pi / 2, 0, 0], atol=tol(dtype, 1e-12, 1e-6)
    )
    for name, tr in all_methods(kf, global_chart=False).items():
        check_interpolates(tr, kf, tol(dtype, 1e-10, 2e-5))
        w = mid_rotvec(tr, kf, 0)
        assert w[0] > 1.0 and abs(w[0]) > 5 * np.abs(w[1:]).max(), (name, w)


def test_180_degrees_apart_computed_matrix_follows_rounding():
    # exp(±π x̂) in float64: π_f64 < π, so the residual rotation points the
    # way of the sign and the screw turns that way (the continuous choice).
    # float32 π > π: exp(π x̂) is a rotation just short of π about −x.
    for dtype, flip in ((np.float64, 1), (np.float32, -1)):
        for sign in (1, -1):
            T = np.asarray(L.exp(np.array([sign * np.pi, 0, 0, 0, 0, 0], dtype)))
            kf = sj.Keyframes(
                np.stack([np.eye(4, dtype=dtype), T]), np.array([0, 1], dtype)
            )
            w = mid_rotvec(sj.geodesic_path(kf), kf, 0)
            np.testing.assert_allclose(w, [flip * sign * np.pi / 2, 0, 0], atol=1e-6)


def test_identical_consecutive_poses(dtype):
    kf0 = random_keyframes(1, n=4, dtype=dtype)
    P = np.array(kf0.poses)
    P[2] = P[1]
    kf = sj.Keyframes(P, kf0.times, kf0.twist_start, kf0.twist_end)
    for name, tr in all_methods(kf).items():
        check_interpolates(tr, kf, tol(dtype, 1e-10, 2e-5))
        assert bool(tr.info.get("converged", True)), name
    g = sj.geodesic_path(kf)  # holds the pose on the repeated segment
    t = np.linspace(float(kf.times[1]), float(kf.times[2]), 5)
    np.testing.assert_allclose(
        g.pose(t), np.broadcast_to(P[1], (5, 4, 4)), atol=tol(dtype, 1e-14, 1e-6)
    )


@functools.cache
def base(dtype):
    kf = random_keyframes(2, n=4, dtype=np.float64)
    ts = np.linspace(float(kf.times[0]), float(kf.times[-1]), 41)
    trs = {"min_accel": solve(kf), "local": sj.expmap_spline(kf, "local")}
    ref = {k: (np.asarray(t.pose(ts)), np.asarray(t.twist(ts))) for k, t in trs.items()}
    return kf, ts, ref


@pytest.mark.parametrize("s", [1e6, 1e-6], ids=["pos1e6", "pos1e-6"])
@pytest.mark.parametrize("c", [1e-3, 1e4], ids=["time1e-3", "time1e4"])
def test_change_of_units(s, c, dtype):
    """Lengths ×s and times ×c (twists ×(1, s)/c): the same curve in new units.

    The exp-map spline and the geodesic are equivariant under the dilation of
    SE(3) and time reparametrisation, so they transform exactly. The discrete
    min_accel problem does too when β scales by 1/s² (the energy is then the
    same function of the same motion, up to the factor c⁻³); with β fixed the
    minimiser moves at the level of the discretisation error (the Hermite
    translation space depends on the rotation nodes).
    """
    kf0, ts, ref = base(dtype)
    P = np.array(kf0.poses)
    P[:, :3, 3] *= s
    D = np.array([1, 1, 1, s, s, s]) / c
    cast = lambda a: np.asarray(a, np.float64).astype(dtype)  # noqa: E731
    kf = sj.Keyframes(
        cast(P), cast(kf0.times * c), cast(kf0.twist_start * D), cast(kf0.twist_end * D)
    )
    tr = {
        "min_accel": solve(kf, sj.ParkBrockett(1.0, 1 / s**2)),
        "local": sj.expmap_spline(kf, "local"),
    }
    for name, t in tr.items():
        Q = np.asarray(t.pose(cast(ts * c)), np.float64)
        R, V0 = ref[name]
        assert bool(t.info["converged"]), name
        atol = tol(dtype, 1e-8 if name == "min_accel" else 1e-12, 5e-5)
        np.testing.assert_allclose(Q[:, :3, :3], R[:, :3, :3], atol=atol, err_msg=name)
        np.testing.assert_allclose(
            Q[:, :3, 3] / s, R[:, :3, 3], atol=atol * 10, err_msg=name
        )
        V = (
            np.asarray(t.twist(cast(ts * c)), np.float64)
            * c
            / np.array([1, 1, 1, s, s, s])
        )
        np.testing.assert_allclose(
            V, V0, atol=atol * 100 * max(1, np.abs(V0).max()), err_msg=name
        )


def test_zero_end_twists(dtype):
    kf0 = random_keyframes(3, n=4, dtype=dtype)
    z = np.zeros(6, dtype)
    kf = sj.Keyframes(kf0.poses, kf0.times, z, z)
    for name, tr in all_methods(kf, global_chart=False).items():
        check_interpolates(tr, kf, tol(dtype, 1e-10, 2e-5))
        assert bool(tr.info["converged"]), name
        np.testing.assert_array_equal(tr.twist(kf.times[0]), z)


def test_translational_twist_1e3(dtype):
    kf0 = random_keyframes(3, n=4, dtype=dtype)
    V = np.array([0.3, -0.2, 0.1, 1e3, -6e2, 2e2], dtype)
    kf = sj.Keyframes(kf0.poses, kf0.times, V, -V)
    for name, tr in all_methods(kf, global_chart=False).items():
        check_interpolates(tr, kf, tol(dtype, 1e-10, 2e-5))
        assert bool(tr.info["converged"]), name


def test_rotational_twist_1e3_is_reported_honestly(dtype):
    # 1e3 rad/s at the ends: hundreds of turns per step, far beyond what 4
    # Hermite steps per segment resolve (they need h|ω| < π). The result is
    # finite, interpolates, meets the end twists, and does not claim more
    # than it has: converged only with a decrement below the stopping test.
    kf0 = random_keyframes(3, n=4, dtype=dtype)
    V = np.array([1e3, -6e2, 2e2, 1.0, 2.0, -1.0], dtype)
    kf = sj.Keyframes(kf0.poses, kf0.times, V, V[::-1].copy())
    local = sj.expmap_spline(kf, "local")
    check_interpolates(local, kf, tol(dtype, 1e-10, 2e-5))
    tr = solve(kf)
    # In float32 the pose at a keyframe is g exp(log(g⁻¹g_k)) over a step
    # that turns fast: its rounding depends on where the unconverged
    # iterations left g (1–2.3e-5 of the position scale, seen here).
    check_interpolates(tr, kf, tol(dtype, 1e-10, 5e-5))
    info = jax.tree.map(np.asarray, tr.info)
    assert np.isfinite(info["energy"]) and info["energy"] <= info["warm_start_energy"]
    if info["converged"]:
        assert info["decrement"] <= tol(dtype, 1e-12, 1e-5) * info["warm_start_energy"]
    else:
        assert info["stalled"] or info["iterations"] == 50


@pytest.mark.slow
def test_fifty_keyframes(dtype):
    kf = random_keyframes(4, n=50, dtype=dtype)
    for name, tr in all_methods(kf, global_chart=False).items():
        check_interpolates(tr, kf, tol(dtype, 1e-10, 2e-5))
        assert bool(tr.info["converged"]), name
    check_interpolates(sj.geodesic_path(kf), kf, tol(dtype, 1e-12, 1e-6), twists=False)


def test_solver_meeting_nan_stops_and_says_so(dtype):
    # Validation bypassed (the private solve, same compilation as solve()):
    # NaN in a keyframe must stop the solver without a claim of success.
    from se3jax._methods.minaccel import default_tol, jitted_solve

    kf0 = random_keyframes(3, n=4, dtype=dtype)
    P = np.array(kf0.poses)
    P[1, 0, 3] = np.nan
    kf = sj.Keyframes(P, kf0.times, kf0.twist_start, kf0.twist_end, checks="status")
    tr = jitted_solve()(
        kf,
        sj.ParkBrockett(),
        (jax.numpy.asarray(default_tol(dtype), dtype), jax.numpy.asarray(50)),
        scheme_name="hermite",
        m=4,
        solver="gauss-newton",
        history_len=64,
        certify=False,
    )
    assert not bool(tr.info["converged"])
    assert bool(tr.info["stalled"]) and int(tr.info["iterations"]) < 50
    # The public function refuses it up front, or reports it per member.
    with pytest.raises(ValueError, match=r"min_accel: poses\[1\]: not finite"):
        solve(kf)
    st = solve(kf, checks="status")
    assert not bool(st.info["input_ok"]) and not bool(st.info["converged"])
    assert np.isfinite(np.asarray(st.coeffs)).all()


def test_body_at_rest_away_from_the_origin(dtype):
    # Identical poses, zero twists: the energy is pure rounding. The stopping
    # test has a rounding floor, so this converges instead of stalling.
    T = np.asarray(L.exp(np.array([0.3, -1.0, 2.0, 5.0, 1.0, -3.0])), dtype)
    kf = sj.Keyframes(
        np.stack([T] * 4), TIMES.astype(dtype), np.zeros(6, dtype), np.zeros(6, dtype)
    )
    tr = solve(kf)
    assert bool(tr.info["converged"]) and not bool(tr.info["stalled"])
    t = np.linspace(0.0, 2.0, 21).astype(dtype)
    np.testing.assert_allclose(
        tr.pose(t), np.broadcast_to(T, (21, 4, 4)), atol=tol(dtype, 1e-13, 1e-5)
    )


@pytest.mark.parametrize("scale", [1.0, 1e8])
def test_gauss_newton_drops_useless_secant_pairs(monkeypatch, scale):
    # Should the secant correction ever produce a step without sufficient
    # decrease (a nearly flat pair), Gauss–Newton forgets its pairs and
    # retries plain Gauss–Newton instead of reporting a stall. Forced here: any
    # step computed with pairs in memory is reversed (an ascent direction),
    # and, with scale 1e8, made 1e8 times longer: its shortest trial is then
    # still 9% of the step and raises the energy visibly. Reversed alone
    # (scale 1), near the optimum 30 halvings (31 trials) shrink it until the
    # energy does not change at all; the Armijo test's right-hand side then
    # rounded to the energy and accepted it, a step that moved nothing: 22
    # iterations here, most of them leaving the energy unchanged (to the cap
    # of 50 in an earlier version). The test now asks for a strict decrease
    # as well: 10 iterations (steps that lower it by a few ulps still pass).
    from se3jax._solver import descent as _solvers

    plain = _solvers._secant_direction

    def poisoned(psolve, g, S, Y, rho):
        d = plain(psolve, g, S, Y, rho)
        return jax.numpy.where(jax.numpy.any(rho > 0), -scale * d, d)

    fired = []

    def poisoned_and_counted(psolve, g, S, Y, rho):
        jax.debug.callback(lambda on: fired.append(bool(on)), jax.numpy.any(rho > 0))
        return poisoned(psolve, g, S, Y, rho)

    kf = random_keyframes(11, n=3)
    jax.clear_caches()  # min_accel's traces are cached: retrace with the patch
    try:
        monkeypatch.setattr(_solvers, "_secant_direction", poisoned_and_counted)
        # The coupled SE(3) problem: its Gauss–Newton curvature is the one the
        # secant pairs correct.
        tr = solve(kf, samples_per_segment=3, decouple=False)
        info = jax.tree.map(np.asarray, tr.info)
    finally:
        monkeypatch.undo()
        jax.clear_caches()
    ref = jax.tree.map(
        np.asarray, solve(kf, samples_per_segment=3, decouple=False).info
    )
    assert info["converged"] and not info["stalled"]
    assert int(info["iterations"]) <= 15
    assert any(fired)  # steps with pairs in memory really were computed
    np.testing.assert_allclose(info["energy"], ref["energy"], rtol=1e-10)


def test_gauss_newton_stays_fast_on_fine_meshes():
    # Secant pairs from long steps, where JᵀJ already models the curvature
    # well, polluted Gauss–Newton's model on fine meshes: 16 iterations at
    # m = 512 (44 at m = 1024) where plain Gauss–Newton needs 3. The culprit
    # is the first step's pair (long, out of the warm start), now never kept:
    # with it, and the ratio gate sᵀy ≤ sᵀJᵀJs alone (since dropped), m = 512
    # took 10.
    tr = solve(random_keyframes(11, n=4), samples_per_segment=512)
    assert bool(tr.info["converged"])
    assert int(tr.info["iterations"]) <= 4
