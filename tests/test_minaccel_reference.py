"""se3jax.min_accel (Park–Brockett) against an independent scipy reference.

The reference (tests/reference.py) is the exact optimum built from a
solve_bvp Riemannian cubic on SO(3) and a clamped cubic spline of the world
positions. Pose error at time t is

    e(t) = angle(R_refᵀ R) + ‖p − p_ref‖₂     (radians + length units),

and a scheme's error is the max of e over 401 equally spaced times on
[t₁, tₙ] (almost all of them inside the steps). Each solve is computed once
(module-scoped fixtures): every distinct (m, scheme) compiles for ~20 s.
"""

import itertools

import numpy as np
import pytest
from helpers import hermite_interpolant, paper_keyframes, random_keyframes
from reference import park_brockett_reference, so3_angle
from scipy.interpolate import CubicSpline

import se3jax as sj

pytestmark = pytest.mark.slow

SEED = 11  # relative rotations 1.05, 1.10, 0.88 rad; intervals 0.60, 0.40, 0.77
HERMITE_M = (2, 4, 8, 16)
FD_M = (8, 16, 32)
QUINTIC_M = (2, 4)
# (name, scheme, decouple, m): the default split solve (exact position, SO(3)
# Hermite rotation), the split solve with SO(3) quintic elements, the coupled
# SE(3) Hermite and finite-difference solves.
FAMILIES = (
    ("split", "hermite", None, HERMITE_M),
    ("split-quintic", "quintic", None, QUINTIC_M),
    ("hermite", "hermite", False, HERMITE_M),
    ("fd", "fd", False, FD_M),
)


def pose_error(Ta, Tb):
    """Pointwise rotation angle + position distance, ``(..., 4, 4)`` each."""
    Ta, Tb = np.asarray(Ta, np.float64), np.asarray(Tb, np.float64)
    ang = so3_angle(Ta[..., :3, :3], Tb[..., :3, :3])
    pos = np.linalg.norm(Ta[..., :3, 3] - Tb[..., :3, 3], axis=-1)
    return ang + pos


@pytest.fixture(scope="module")
def kf():
    return random_keyframes(SEED, n=4)


@pytest.fixture(scope="module")
def times(kf):
    T = np.asarray(kf.times)
    return np.linspace(T[0], T[-1], 401)


@pytest.fixture(scope="module")
def ref(kf):
    return park_brockett_reference(kf)


@pytest.fixture(scope="module")
def solves(kf):
    out = {}
    for name, scheme, decouple, ms in FAMILIES:
        for m in ms:
            out[name, m] = sj.min_accel(
                kf,
                sj.ParkBrockett(),
                scheme=scheme,
                samples_per_segment=m,
                certify=False,
                decouple=decouple,
            )
    return out


@pytest.fixture(scope="module")
def errors(solves, ref, times):
    T_ref = ref(times)
    errs = {
        k: float(np.max(pose_error(tr.pose(times), T_ref))) for k, tr in solves.items()
    }
    e_ref = ref.energy()
    print(f"\nPark–Brockett min-accel vs solve_bvp reference (seed {SEED}, n = 4)")
    print("error = max_t [angle(R_ref^T R) + |p - p_ref|], 401 times")
    print(f"reference energy {e_ref:.10f}")
    print(
        f"{'scheme':>8} {'m':>4} {'error':>10} {'order':>6} {'iters':>5} {'energy':>16}"
    )
    for scheme, _, _, ms in FAMILIES:
        for j, m in enumerate(ms):
            tr = solves[scheme, m]
            order = (
                f"{np.log2(errs[scheme, ms[j - 1]] / errs[scheme, m]):6.2f}"
                if j
                else "     -"
            )
            E = float(tr.energy(sj.ParkBrockett()))
            it = int(tr.info["iterations"])
            print(
                f"{scheme:>8} {m:>4} {errs[scheme, m]:10.3e} {order} {it:5d} {E:16.10f}"
            )
    return errs


def _orders(errs, scheme, ms):
    return [
        np.log2(errs[scheme, a] / errs[scheme, b]) for a, b in itertools.pairwise(ms)
    ]


# --- the reference itself -------------------------------------------------------


def test_reference_interpolates_and_matches_end_twists(kf, ref):
    rot = ref.rotation
    assert rot.sol.success
    assert rot.max_bc_residual < 1e-10
    P, T = np.asarray(kf.poses), np.asarray(kf.times)
    np.testing.assert_allclose(ref(T), P, atol=1e-12)
    np.testing.assert_allclose(
        rot.omega(T[0]), np.asarray(kf.twist_start)[:3], atol=1e-10
    )
    np.testing.assert_allclose(
        rot.omega(T[-1]), np.asarray(kf.twist_end)[:3], atol=1e-10
    )
    # ω and ω̇ continuous across interior keyframes (from both sides of the BVP).
    for i in range(1, kf.n - 1):
        eps = 1e-9
        _, _, wl, wdl, _ = rot.state(T[i] - eps)
        _, _, wr, wdr, _ = rot.state(T[i] + eps)
        np.testing.assert_allclose(wl, wr, atol=1e-7)
        np.testing.assert_allclose(wdl, wdr, atol=1e-6)
    # Translation: clamped end slopes R v.
    ts, te = np.asarray(kf.twist_start), np.asarray(kf.twist_end)
    np.testing.assert_allclose(
        ref.translation(T[0], 1), P[0, :3, :3] @ ts[3:], atol=1e-12
    )
    np.testing.assert_allclose(
        ref.translation(T[-1], 1), P[-1, :3, :3] @ te[3:], atol=1e-12
    )


def test_reference_planar_is_scalar_cubic_spline():
    kf = paper_keyframes()
    ref = park_brockett_reference(kf)
    t = np.linspace(0.0, 1.0, 1001)
    R = ref.rotation.rotation(t)
    theta = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    cs = CubicSpline(
        [0.0, 0.5, 1.0], [0.0, -1.0, np.pi / 3], bc_type=((1, -1.0), (1, 2.0))
    )
    np.testing.assert_allclose(theta, cs(t), atol=1e-8)
    np.testing.assert_allclose(R[:, 2, 2], 1.0, atol=1e-12)
    w = ref.rotation.omega(t)
    np.testing.assert_allclose(w[:, 2], cs(t, 1), atol=1e-7)
    np.testing.assert_allclose(w[:, :2], 0.0, atol=1e-12)


# --- se3jax against it ------------------------------------------------------------


def test_all_solves_converged(solves):
    bad = {
        k: {n: np.asarray(v) for n, v in tr.info.items()}
        for k, tr in solves.items()
        if not bool(tr.info["converged"])
    }
    assert not bad, f"not converged: {bad}"


def test_hermite_fourth_order(errors):
    orders = _orders(errors, "hermite", HERMITE_M)
    msg = (
        f"hermite errors {[errors['hermite', m] for m in HERMITE_M]}, "
        f"orders log2(e_m/e_2m) = {np.round(orders, 2).tolist()}"
    )
    assert min(orders) >= 3.5, msg
    # This case moves fast (position steps 3.4, 1.4, 4.2 in 0.6, 0.4, 0.77 s):
    # 2.1e-4 at m = 8 (rotation 1.1e-4, position 1.7e-4), 1.2e-5 at m = 16. The
    # interpolation error of the space is of the same size at m = 8 (next test).
    assert errors["hermite", 8] < 3e-4, msg
    assert errors["hermite", 16] < 1e-4, msg


def test_split_fourth_order_and_exact_position(solves, errors, ref, times):
    # The split solve's error is the rotation's alone (the position is the
    # clamped spline, exact), fourth order, below the coupled solve's.
    orders = _orders(errors, "split", HERMITE_M)
    msg = f"split errors {[errors['split', m] for m in HERMITE_M]}, orders {orders}"
    assert min(orders[1:]) >= 3.5, msg
    for m in HERMITE_M:
        assert errors["split", m] <= errors["hermite", m], (m, msg)
        p = np.asarray(solves["split", m].pose(times))[:, :3, 3]
        np.testing.assert_allclose(p, ref.translation(times), atol=1e-10)
    assert errors["split", 16] < 2e-5, msg


def test_split_quintic_sixth_order_and_exact_position(solves, errors, ref, times):
    orders = _orders(errors, "split-quintic", QUINTIC_M)
    msg = f"split-quintic errors {[errors['split-quintic', m] for m in QUINTIC_M]}, orders {orders}"
    assert orders[-1] >= 5.5, msg  # 2 → 4
    # Two quintic steps per interval beat four cubic ones (half the nodes).
    assert errors["split-quintic", 2] < errors["split", 4], msg
    assert errors["split-quintic", 4] < 2e-7, msg
    for m in QUINTIC_M:
        p = np.asarray(solves["split-quintic", m].pose(times))[:, :3, 3]
        np.testing.assert_allclose(p, ref.translation(times), atol=1e-10)


def test_hermite_error_is_the_interpolation_error_of_its_space(kf, ref, errors, times):
    """The Hermite curve through the reference's own node poses and twists is
    about as far from the reference as the solution: the solve is as accurate
    as the elements allow at each m."""
    T = np.asarray(kf.times, np.float64)
    for m in HERMITE_M[1:]:
        t = np.concatenate(
            [np.linspace(a, b, m + 1)[:-1] for a, b in itertools.pairwise(T)] + [T[-1:]]
        )
        g = ref(t)
        v = np.einsum("nji,nj->ni", g[:, :3, :3], ref.translation(t, 1))
        V = np.concatenate([ref.rotation.omega(t), v], -1)
        e_int = float(
            np.max(pose_error(hermite_interpolant(g, V, t).pose(times), ref(times)))
        )
        e_sol = errors["hermite", m]
        print(f"m={m}: interpolant {e_int:.3e}, solution {e_sol:.3e}")
        assert 0.5 * e_int <= e_sol <= 2.5 * e_int, (m, e_int, e_sol)


def test_fd_second_order(errors):
    orders = _orders(errors, "fd", FD_M)
    msg = (
        f"fd errors {[errors['fd', m] for m in FD_M]}, "
        f"orders log2(e_m/e_2m) = {np.round(orders, 2).tolist()}"
    )
    assert min(orders) >= 1.9, msg


def test_schemes_agree(solves, errors, times):
    d = float(
        np.max(
            pose_error(solves["hermite", 8].pose(times), solves["fd", 32].pose(times))
        )
    )
    bound = errors["fd", 32] + errors["hermite", 8]
    print(f"hermite m=8 vs fd m=32: {d:.3e} (bound {bound:.3e})")
    assert d <= bound, (d, bound)


def test_reference_energy_is_the_minimum(solves, ref):
    # Every hermite (C¹) or quintic (C²) trajectory is admissible (through the
    # keyframes, end twists imposed), so its continuous energy is ≥ the
    # optimum; the gap closes with m.
    e_ref = ref.energy()
    for name, ms in (
        ("hermite", HERMITE_M),
        ("split", HERMITE_M),
        ("split-quintic", QUINTIC_M),
    ):
        gaps = [float(solves[name, m].energy(sj.ParkBrockett())) - e_ref for m in ms]
        orders = [np.log2(a / b) for a, b in itertools.pairwise(gaps)]
        print(f"energy gaps E_{name} - E_ref: {gaps}, orders {np.round(orders, 2)}")
        assert min(gaps) > 0.0, (name, e_ref, gaps)
        assert min(orders) >= 2.5, (name, e_ref, gaps, orders)
        assert gaps[-1] < 1e-4 * e_ref, (name, e_ref, gaps)
