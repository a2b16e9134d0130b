"""Minimum-acceleration motions (paper §4): accuracy on the paper's example, convergence, the solve's trajectory."""

import itertools

import numpy as np
import pytest
from helpers import hermite_interpolant, paper_keyframes, piece_limits
from paper import paper_exact_nodes, paper_solve, planar_error

import se3jax as sj

L = sj.lie


def _orders(errors):
    return [np.log2(a / b) for a, b in itertools.pairwise(errors)]


HERMITE_PLANAR_M = (2, 4, 8, 16)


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
    assert errs[2] < 1e-3 and errs[-1] < 1e-4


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
    errs = [planar_error(paper_solve("fd", m)) for m in (8, 16, 32)]
    orders = _orders(errs)
    print("fd planar errors", errs, "orders", orders)
    assert min(orders) >= 1.9, (errs, orders)
    for m in (8, 16, 32):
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
    # (The coupled solve: the split one is exact on this example after one step.)
    tr = sj.min_accel(
        paper_keyframes(),
        max_iters=1,
        samples_per_segment=4,
        certify=False,
        decouple=False,
    )
    assert not bool(tr.info["converged"])
    assert int(tr.info["iterations"]) == 1
    assert bool(tr.result == sj.RESULTS.max_steps_reached)
    assert "iteration cap" in tr.message
    # throw=True raises that message (the same compiled solve).
    with pytest.raises(Exception, match="iteration cap"):
        sj.min_accel(
            paper_keyframes(),
            max_iters=1,
            samples_per_segment=4,
            certify=False,
            decouple=False,
            throw=True,
        )
