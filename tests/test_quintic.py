"""The quintic scheme: C² Lie-group Hermite elements, sixth order.

Both problems are posed under a general ``LeftInvariant`` metric with three
keyframes, so that each m compiles one program shared by the paper's planar
example (Park–Brockett, α = β = 1, whose exact optimum is known) and a coupled
spatial inertia (centre of mass off the body origin, ~1.1 rad per segment),
whose error is estimated by self-convergence over m = 4, 8, 16.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import paper_keyframes, piece_limits, random_keyframes
from paper import planar_error
from test_minaccel_reference import pose_error

import se3jax as sj
from se3jax._methods import minaccel, quintic
from se3jax._methods.quintic import QuinticScheme, end_data, quintic_coeffs

pytestmark = pytest.mark.slow

M = (4, 8, 16)
PB = sj.LeftInvariant(jnp.eye(6))  # Park–Brockett (α = β = 1) as a general metric
INERTIA = sj.LeftInvariant.spatial_inertia(
    2.0, jnp.diag(jnp.array([0.5, 0.8, 1.1])), jnp.array([0.3, -0.2, 0.15])
)


def coupled_keyframes():
    return random_keyframes(6, n=3, max_rel_angle=1.25, spread=1.0)  # 1.10, 1.10 rad


@pytest.fixture(scope="module")
def solves():
    out = {}
    for name, kf, metric in (
        ("paper", paper_keyframes(), PB),
        ("inertia", coupled_keyframes(), INERTIA),
    ):
        for m in M:
            out[name, m] = sj.min_accel(
                kf, metric, scheme="quintic", samples_per_segment=m
            )
    return out


def test_all_converged(solves):
    for key, tr in solves.items():
        assert bool(tr.info["converged"]), key
        assert tr.result == sj.RESULTS.successful, key
        assert tr.method == "min_accel-quintic"


def test_paper_example_sixth_order(solves):
    errs = {m: planar_error(solves["paper", m]) for m in M}
    order = np.log2(errs[8] / errs[16])
    print(
        "\npaper example, Park–Brockett, coupled quintic:", errs, f"order {order:.2f}"
    )
    assert errs[4] <= 3e-5
    assert errs[16] <= 1e-8
    assert order >= 5.5


def test_coupled_inertia_sixth_order(solves):
    kf = coupled_keyframes()
    ts = np.linspace(float(kf.times[0]), float(kf.times[-1]), 401)
    T = {m: np.asarray(solves["inertia", m].pose(ts)) for m in M}
    order = np.log2(np.max(pose_error(T[4], T[8])) / np.max(pose_error(T[8], T[16])))
    err4 = np.max(pose_error(T[4], T[16]))  # m = 16's own error is ~4⁶ times smaller
    print(
        f"\ncoupled inertia: |m4 - m16| {err4:.3e}, self-convergence order {order:.2f}"
    )
    assert err4 <= 2e-5
    # Pre-asymptotic at m = 4 → 8 (≈ 5.3; from m = 8, 16, 32 it is ≈ 5.75).
    assert order >= 5.0


@pytest.mark.parametrize("name", ["paper", "inertia"])
def test_twist_rate_is_continuous_at_every_node(solves, name):
    tr = solves[name, 4]
    scale = np.max(np.abs(np.asarray(tr.twist_rate(tr.knots))))
    for k in range(tr.knots.shape[0] - 2):
        (gl, Vl, Al), (gr, Vr, Ar) = piece_limits(tr, k, 1), piece_limits(tr, k + 1, 0)
        np.testing.assert_allclose(gl, gr, atol=1e-12)
        np.testing.assert_allclose(Vl, Vr, atol=1e-11 * scale)
        np.testing.assert_allclose(Al, Ar, atol=1e-10 * scale)


def test_quadrature_error_is_far_below_the_elements(solves):
    """Twice the Gauss–Legendre points move the m = 4 solution by ≤ 5% of its error."""
    kf = coupled_keyframes()
    fine = _quintic_solve(kf, INERTIA, m=4, quad_points=10)
    ts = np.linspace(float(kf.times[0]), float(kf.times[-1]), 401)
    T4 = np.asarray(solves["inertia", 4].pose(ts))
    moved = np.max(pose_error(T4, np.asarray(fine.pose(ts))))
    err4 = np.max(pose_error(T4, np.asarray(solves["inertia", 16].pose(ts))))
    print(f"\nquadrature moves m = 4 by {moved:.2e}; its error {err4:.2e}")
    assert moved <= 0.05 * err4


def _quintic_solve(kf, metric, m, quad_points):
    # A fresh program with another number of quadrature points (the entry's
    # compiled programs are keyed by the scheme's name only).
    scheme = functools.partial(quintic.QuinticScheme, quad_points)
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(minaccel._SCHEMES, "quintic", scheme)
        solve = jax.jit(
            minaccel._solve_impl,
            static_argnames=("scheme_name", "m", "solver", "history_len", "certify"),
        )
        return solve(
            kf,
            metric,
            (jnp.asarray(1e-9), jnp.asarray(50, jnp.int32)),
            scheme_name="quintic",
            m=m,
            solver="gauss-newton",
            history_len=64,
            certify=False,
        )


def test_quintic_coeffs_match_end_data():
    rng = np.random.default_rng(0)
    p0, v0, a0, p1, v1, a1 = rng.normal(size=(6, 4))
    h = 0.7
    c = np.asarray(quintic_coeffs(p0, v0, a0, p1, v1, a1, jnp.asarray(h)))
    P = [np.polynomial.Polynomial(c[:, i]) for i in range(4)]
    at = lambda s, k: np.array([p.deriv(k)(s) if k else p(s) for p in P])  # noqa: E731
    for got, want in zip(
        [at(0, 0), at(0, 1), at(0, 2), at(h, 0), at(h, 1), at(h, 2)],
        [p0, v0, a0, p1, v1, a1],
        strict=True,
    ):
        np.testing.assert_allclose(got, want, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_element_has_the_node_data_at_both_ends(seed):
    """Pose, body twist and twist rate of ``g₀ exp(ξ(s))`` by autodiff of exp."""
    rng = np.random.default_rng(seed)
    kf = random_keyframes(seed, n=2, max_rel_angle=2.0)
    g0, g1 = (jnp.asarray(x) for x in kf.poses)
    V0, V1, A0, A1 = (jnp.asarray(x) for x in rng.normal(size=(4, 6)))
    h = jnp.asarray(0.8)
    delta = sj.lie.log(sj.lie.inverse(g0) @ g1)
    m1, n1 = end_data(delta, V1, A1)
    c = quintic_coeffs(jnp.zeros(6), V0, A0, delta, m1, n1, h)

    def pose(s):
        xi = c[5]
        for j in range(4, -1, -1):  # Horner: differentiable at s = 0
            xi = c[j] + s * xi
        return g0 @ sj.lie.exp(xi)

    def twist(s):  # (g⁻¹ġ)^∨ in (ω, v)
        B = sj.lie.inverse(pose(s)) @ jax.jacfwd(pose)(s)
        return jnp.stack([B[2, 1], B[0, 2], B[1, 0], B[0, 3], B[1, 3], B[2, 3]])

    ends = jax.jit(jax.vmap(lambda s: (pose(s), twist(s), jax.jacfwd(twist)(s))))
    got = ends(jnp.stack([jnp.asarray(0.0), h]))
    for i, (g, V, A) in enumerate(((g0, V0, A0), (g1, V1, A1))):
        np.testing.assert_allclose(got[0][i], g, atol=1e-12)
        np.testing.assert_allclose(got[1][i], V, atol=1e-11)
        np.testing.assert_allclose(got[2][i], A, atol=1e-10)


def test_retract_is_the_chart_to_first_order():
    """retract agrees with retract_local to first order (the solver's chart)."""
    rng = np.random.default_rng(5)
    kf = random_keyframes(5, n=3)
    state = (
        jnp.asarray(kf.poses),
        jnp.asarray(rng.normal(size=(3, 6))),
        jnp.asarray(rng.normal(size=(3, 6))),
    )
    x = jnp.asarray(rng.normal(size=(3, 18)))

    def diff(t):
        a = QuinticScheme.retract(state, t * x)
        b = QuinticScheme.retract_local(state, t * x)
        return jnp.concatenate(
            [(a[0] - b[0]).reshape(-1), (a[1] - b[1]).ravel(), (a[2] - b[2]).ravel()]
        )

    _, d1 = jax.jvp(diff, (0.0,), (1.0,))
    np.testing.assert_allclose(d1, 0, atol=1e-12)


def test_klein_newton_with_the_exact_hessian():
    """Coupled Newton on the Klein form (one program for both problems)."""
    from paper import TS, paper_exact

    def solve(kf):
        return sj.min_accel(kf, sj.Klein(), scheme="quintic", samples_per_segment=4)

    # The planar rotation is the same cubic under every metric (paper §5).
    T = np.asarray(solve(paper_keyframes()).pose(jnp.asarray(TS)))
    theta = np.unwrap(np.arctan2(T[:, 1, 0], T[:, 0, 0]))
    assert np.max(np.abs(theta - paper_exact()[0])) <= 1e-4
    # Spatial: quadratic convergence (an inexact Hessian would converge
    # linearly), to a stationary point, a saddle.
    tr = solve(coupled_keyframes())
    assert tr.result == sj.RESULTS.successful
    assert int(tr.info["iterations"]) <= 4
    assert float(tr.info["grad_norm"]) <= 1e-8
    n_pos, n_neg, n_zero = (int(x) for x in tr.info["inertia"])
    assert n_pos == n_neg > 0 and n_zero == 0


def test_float32():
    tr = sj.min_accel(
        paper_keyframes(np.float32), scheme="quintic", samples_per_segment=4
    )
    assert tr.coeffs.dtype == jnp.float32
    assert bool(tr.info["converged"])
    assert planar_error(tr) <= 1e-3
