"""Properties on random problems (hypothesis), float64.

Each test has a fixed number of keyframes (parametrised), so every hypothesis
example reuses one compilation: random values, fixed shapes and static
arguments. Relative rotations between consecutive keyframes come from
``strategies.twists``, which weights 0⁺ and π⁻ (up to 1e-7 short of π).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import np_exp
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import poses as pose_strategy
from strategies import twists

import se3jax as sj
from se3jax._methods.hermite import HermiteScheme
from se3jax._methods.minaccel import node_times
from se3jax._solver.descent import Problem, energy

L = sj.lie
M = 4  # Hermite steps per segment (the default)


@st.composite
def problems(draw, n):
    """A keyframe set of n poses: random start, random relative motions, times, twists."""
    T = draw(pose_strategy())
    poses = [T]
    for _ in range(n - 1):
        T = T @ np_exp(draw(twists()))
        poses.append(T)
    steps = draw(st.lists(st.floats(0.3, 1.5), min_size=n - 1, max_size=n - 1))
    times = np.cumsum([draw(st.floats(-1, 1)), *steps])
    end = st.lists(st.floats(-3, 3), min_size=6, max_size=6)
    ts, te = np.array(draw(end)), np.array(draw(end))
    return sj.Keyframes(np.stack(poses), times, ts, te)


frames = pose_strategy()
metrics = st.tuples(st.floats(0.2, 5.0), st.floats(0.2, 5.0))


def moved(kf, C, side):
    """C·kf (left) or kf·C with twists Ad(C⁻¹)V (right)."""
    if side == "left":
        return sj.Keyframes(C @ kf.poses, kf.times, kf.twist_start, kf.twist_end)
    AdCi = L.adjoint(L.inverse(C))
    return sj.Keyframes(
        kf.poses @ C, kf.times, AdCi @ kf.twist_start, AdCi @ kf.twist_end
    )


def apply(traj_pose, C, side):
    return C @ traj_pose if side == "left" else traj_pose @ C


# -- min_accel: converges, interpolates, and beats the exp-map spline ----------------


@functools.cache
def spline_discrete_energy():
    """The min_accel Hermite energy of the local-chart exp-map spline on the same nodes."""

    @jax.jit
    def f(kf, metric):
        t = node_times(kf.times, M)
        spline = sj.expmap_spline(kf, "local")
        state = (spline.pose(t), spline.twist(t))
        scheme = HermiteScheme()
        p = Problem(scheme, metric, scheme.element_lengths(t, kf), None, None)
        return energy(p, state)

    return f


@pytest.mark.parametrize("n", [2, 6])  # the ends of 2–6 (a compilation each)
# This file's min_accel properties are derandomized (fixed draws) since CI drew
# slow cases (2026-12-15): a random draw would turn CI red on any unrelated
# change; one such case is kept as its own test below.
@settings(max_examples=6, deadline=None, derandomize=True)
@given(data=st.data())
def test_min_accel_converges_interpolates_and_is_optimal(n, data):
    kf = data.draw(problems(n))
    alpha, beta = data.draw(metrics)
    metric = sj.ParkBrockett(alpha, beta)
    tr = sj.min_accel(kf, metric, certify=False)
    info = jax.tree.map(np.asarray, tr.info)
    assert info["converged"], info
    np.testing.assert_allclose(tr.pose(kf.times), kf.poses, atol=1e-10)
    np.testing.assert_allclose(tr.twist(kf.times[0]), kf.twist_start, atol=1e-10)
    np.testing.assert_allclose(tr.twist(kf.times[-1]), kf.twist_end, atol=1e-10)
    # The optimum of the discrete energy: no larger than the same discrete
    # energy of the exp-map spline sampled on the same nodes.
    e_spline = float(spline_discrete_energy()(kf, metric))
    assert info["energy"] <= e_spline * (1 + 1e-12), (info["energy"], e_spline)


def test_min_accel_converges_on_a_slow_case():
    # Found by hypothesis in CI (2026-12-15): two equal poses at each end, a
    # rotation near π in between, and an end twist on the final rest interval.
    # Plain Gauss–Newton took 908.1 → 906.183231 in one step, then crept by
    # about 7e-8 per iteration (a large-residual problem, where JᵀJ misses
    # curvature): converged False at the default cap of 50, True after 198
    # iterations, and even then 1e-4 in pose from the optimum along the flat
    # directions. The secant correction of JᵀJ converges in 8.
    P = np.tile(np.eye(4), (6, 1, 1))
    P[2, :2, :2] = [[-0.99996948, 0.00781242], [-0.00781242, -0.99996948]]
    P[3, :2, :2] = [[-0.53371189, 0.84566637], [-0.84566637, -0.53371189]]
    P[4, :2, :2] = [[0.5270889, -0.84981015], [0.84981015, 0.5270889]]
    P[5] = P[4]
    for k in range(6):
        u, _, vt = np.linalg.svd(P[k, :3, :3])
        P[k, :3, :3] = u @ vt
    times = np.array([0.0, 1.0, 2.0, 3.5, 3.8125, 4.3125])
    kf = sj.Keyframes(P, times, np.zeros(6), np.array([0, 0, 0, 0, 1, 1.0]))
    tr = sj.min_accel(kf, sj.ParkBrockett(1.0, 1.0), certify=False)
    assert bool(tr.info["converged"]) and int(tr.info["iterations"]) <= 15
    # At the optimum: Newton on the exact Hessian from there moves nothing.
    tn = sj.min_accel(kf, sj.ParkBrockett(1.0, 1.0), solver="newton", certify=False)
    ts = jnp.linspace(kf.times[0], kf.times[-1], 101)
    np.testing.assert_allclose(tr.pose(ts), tn.pose(ts), atol=1e-7)
    assert float(tr.info["energy"]) <= float(tn.info["energy"]) * (1 + 1e-12)


# -- invariance ------------------------------------------------------------------------


@functools.cache
def spline_poses(chart):
    return jax.jit(lambda k, ts: sj.expmap_spline(k, chart).pose(ts))


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("chart, n", [("local", 4), ("global", 2)])
@settings(max_examples=10, deadline=None, derandomize=True)
@given(data=st.data())
def test_expmap_bi_invariant(chart, n, side, data):
    # (The global chart with n = 2: one relative rotation, always below π.)
    kf = data.draw(problems(n))
    C = data.draw(frames)
    ts = jnp.linspace(kf.times[0], kf.times[-1], 17)
    spline = lambda k: spline_poses(chart)(k, ts)  # noqa: E731
    scale = 1 + np.abs(np.asarray(kf.poses)[:, :3, 3]).max()
    np.testing.assert_allclose(
        spline(moved(kf, C, side)),
        apply(spline(kf), C, side),
        atol=1e-8 * scale * (1 + np.abs(C[:3, 3]).max()),
    )


def klein_solve():
    # An eager call, as test_minaccel's Klein tests make it (n = 3, m = 4): one
    # program for all of them (the persistent cache shares it across files).
    return lambda k: sj.min_accel(k, sj.Klein(), samples_per_segment=M, certify=False)


@pytest.mark.slow
@pytest.mark.parametrize("side", ["left", "right"])
@settings(max_examples=4, deadline=None, derandomize=True)
@given(data=st.data())
def test_klein_bi_invariant(side, data):
    kf = data.draw(problems(3))
    C = data.draw(frames)
    ts = jnp.linspace(kf.times[0], kf.times[-1], 17)
    ref, other = klein_solve()(kf), klein_solve()(moved(kf, C, side))
    assert bool(ref.info["converged"]) and bool(other.info["converged"])
    scale = (1 + np.abs(np.asarray(kf.poses)[:, :3, 3]).max()) * (
        1 + np.abs(C[:3, 3]).max()
    )
    np.testing.assert_allclose(
        other.pose(ts), apply(ref.pose(ts), C, side), atol=1e-7 * scale
    )


@settings(max_examples=6, deadline=None, derandomize=True)
@given(data=st.data())
def test_park_brockett_left_invariant(data):
    kf = data.draw(problems(6))  # n = 6: the compilation of the first test
    C = data.draw(frames)
    metric = sj.ParkBrockett(*data.draw(metrics))
    ts = jnp.linspace(kf.times[0], kf.times[-1], 17)
    ref = sj.min_accel(kf, metric, certify=False)
    left = sj.min_accel(moved(kf, C, "left"), metric, certify=False)
    # The split solve sees only R_kᵀR_{k+1} and the twists: the same
    # iterations, converged or not (a draw that turns by nearly π in 0.375 s
    # from rest stalls at m = 4, both ways).
    assert bool(ref.info["converged"]) == bool(left.info["converged"])
    assert int(ref.info["iterations"]) == int(left.info["iterations"])
    scale = (1 + np.abs(np.asarray(kf.poses)[:, :3, 3]).max()) * (
        1 + np.abs(C[:3, 3]).max()
    )
    np.testing.assert_allclose(left.pose(ts), C @ ref.pose(ts), atol=1e-7 * scale)
    # (atol: a body at rest has an energy of pure rounding, 0 vs 4e-42.)
    np.testing.assert_allclose(
        left.info["energy"], ref.info["energy"], rtol=1e-8, atol=1e-12
    )
