"""Minimum-jerk motions (``sj.min_jerk``): the covariant jerk, the septic elements, the solves.

References are computed another way: the Euclidean minimum-jerk spline by a
dense solve of its interpolation and C⁴ conditions (numpy), the covariant
jerk by differentiating world positions three times, the series by nested
forward mode. Compiled configurations are shared: the paper's example and
the random three-keyframe sets have one structure (n = 3, both end twists).
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gradcheck import assert_matches_fd, fd5
from helpers import paper_keyframes, random_keyframes

import se3jax as sj
from se3jax._methods.hermite import HermiteData
from se3jax._methods.minaccel import node_times
from se3jax._methods.septic import SepticScheme
from se3jax.lie.phi import dexp_apply, dexp_series, twist_and_rate, twist_rate_jerk

pytestmark = pytest.mark.slow

TS = np.linspace(0.0, 1.0, 401)
PB_COUPLED = sj.LeftInvariant(jnp.eye(6))  # Park–Brockett, solved coupled


def euclidean_min_jerk(t, y, s0, s1):
    """``min ∫|y⃛|²`` through (t, y) with end slopes s0, s1 (None: natural): numpy.

    Piecewise quintic: interpolation, C¹…C⁴ at interior knots, the end slope
    or ``y⁗ = 0`` where it is free, ``y⃛ = 0`` at both ends (no end rate).
    """
    n, d = len(t), y.shape[1]
    P = n - 1
    A, b, rows = np.zeros((6 * P, 6 * P)), np.zeros((6 * P, d)), []

    def row(i, s, k):
        v = np.zeros(6 * P)
        for j in range(k, 6):
            v[6 * i + j] = np.prod(np.arange(j - k + 1, j + 1)) * s ** (j - k)
        return v

    for i in range(P):
        rows += [(row(i, 0, 0), y[i]), (row(i, t[i + 1] - t[i], 0), y[i + 1])]
    for i in range(P - 1):
        h = t[i + 1] - t[i]
        rows += [(row(i, h, k) - row(i + 1, 0, k), 0) for k in range(1, 5)]
    hl = t[-1] - t[-2]
    for i, s, slope in ((0, 0.0, s0), (P - 1, hl, s1)):
        rows.append((row(i, s, 1), slope) if slope is not None else (row(i, s, 4), 0))
        rows.append((row(i, s, 3), 0))
    for r, (a, v) in enumerate(rows):
        A[r], b[r] = a, v
    c = np.linalg.solve(A, b).reshape(P, 6, d)

    def ev(tt):
        i = np.clip(np.searchsorted(t, tt, side="right") - 1, 0, P - 1)
        s = (tt - t[i])[:, None]
        return sum(c[i, j] * s**j for j in range(6))

    return ev


@functools.cache
def paper_exact():
    kf = paper_keyframes()
    P, t = np.asarray(kf.poses), np.asarray(kf.times)
    s0 = P[0, :3, :3] @ np.asarray(kf.twist_start)[3:]
    s1 = P[-1, :3, :3] @ np.asarray(kf.twist_end)[3:]
    pos = euclidean_min_jerk(t, P[:, :3, 3], s0, s1)(TS)
    th = euclidean_min_jerk(t, np.array([[0.0], [-1.0], [np.pi / 3]]), [-1.0], [2.0])
    return pos, th(TS)[:, 0]


def planar_error(traj):
    g = np.asarray(traj.pose(TS))
    pos, th = paper_exact()
    ang = np.arctan2(g[:, 1, 0], g[:, 0, 0])
    return max(np.abs(g[:, :3, 3] - pos).max(), np.abs(ang - th).max())


@pytest.fixture(scope="module")
def solves():
    kf = paper_keyframes()
    out = {"split": sj.min_jerk(kf)}
    for m in (2, 4):
        out["coupled", m] = sj.min_jerk(kf, PB_COUPLED, samples_per_segment=m)
    return out


# -- the covariant jerk and the series ---------------------------------------------


def _curve(seed):
    c = jnp.asarray(np.random.default_rng(seed).normal(size=(4, 6)))
    return lambda t: 0.4 * c[0] + c[1] * t + c[2] * t**2 + c[3] * t**3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_covariant_jerk_park_brockett_is_the_world_third_derivative(seed):
    xi, t = _curve(seed), 0.37
    d1 = jax.jacfwd(xi)
    d2, d3 = jax.jacfwd(d1), jax.jacfwd(jax.jacfwd(d1))
    V, Vd, Vdd = twist_rate_jerk(xi(t), d1(t), d2(t), d3(t))
    g = sj.lie.exp(xi(t))
    R = g[:3, :3]
    p3 = jax.jacfwd(jax.jacfwd(jax.jacfwd(lambda s: sj.lie.exp(xi(s))[:3, 3])))(t)
    pb = sj.ParkBrockett(2.0, 3.0)
    J = pb.covariant_jerk(V, Vd, Vdd)
    np.testing.assert_allclose(J[3:], R.T @ p3, atol=1e-11)
    w, wd = V[:3], Vd[:3]
    np.testing.assert_allclose(J[:3], Vdd[:3] + 0.5 * jnp.cross(w, wd), atol=1e-12)
    # The closed forms are the general formula's.
    for metric in (pb, sj.Klein()):
        general = sj.Metric.covariant_jerk(metric, V, Vd, Vdd)
        np.testing.assert_allclose(
            metric.covariant_jerk(V, Vd, Vdd), general, atol=1e-12
        )
    # A product metric's rotational jerk is SO(3)'s under J.
    from se3jax._methods.so3hermite import RotationMetric

    Jr = jnp.asarray([[2.0, 0.3, 0.1], [0.3, 1.5, -0.2], [0.1, -0.2, 1.1]])
    full = sj.LeftInvariant.product(Jr, 2.0).covariant_jerk(V, Vd, Vdd)
    rot = RotationMetric(Jr).covariant_jerk(w, wd, Vdd[:3])
    np.testing.assert_allclose(full[:3], rot, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-9, np.pi - 1e-6, np.pi])
def test_series_match_nested_forward_mode_and_are_grad_safe(angle):
    rng = np.random.default_rng(3)
    axis = rng.normal(size=3)
    xi = np.concatenate([angle * axis / np.linalg.norm(axis), rng.normal(size=3)])
    d = [jnp.asarray(xi)] + [jnp.asarray(rng.normal(size=6)) for _ in range(3)]

    def nested(a, b, c, e):
        (V, Vd), (_, Vdd) = jax.jvp(twist_and_rate, (a, b, c), (b, c, e))
        return V, Vd, Vdd

    for x, y in zip(twist_rate_jerk(*d), nested(*d), strict=True):
        np.testing.assert_allclose(x, y, atol=1e-12)
    assert np.allclose(dexp_series([d[0]], [d[1]])[0], dexp_apply(d[0], d[1]))
    g = jax.grad(lambda z: sum(jnp.sum(v**2) for v in twist_rate_jerk(z, *d[1:])))(d[0])
    assert np.all(np.isfinite(g))


# -- the elements ------------------------------------------------------------------


def test_septic_element_derivatives_are_autodiff():
    # The SE(3) element's Jacobian and Hessian take the chart's logarithm to
    # second order (lie.phi.relative_log_quadratic); against forward mode
    # through the element after the retraction with the exact logarithm, on
    # a generic element and one near π, under a coupled W.
    dtype = jnp.float64
    key = jax.random.split(jax.random.PRNGKey(6), 5)
    angle = jnp.array([0.7, 3.0], dtype)[:, None]
    axis = jax.random.normal(key[0], (2, 3), dtype)
    axis = angle * axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    rel = jnp.concatenate([axis, jnp.ones_like(axis)], -1)
    g0 = sj.lie.exp(jax.random.normal(key[1], (2, 6), dtype))
    g = jnp.stack([g0, g0 @ sj.lie.exp(rel)], 1)  # (2 elements, 2 nodes, 4, 4)
    rates = [jax.random.normal(k, (2, 2, 6), dtype) for k in key[2:5]]
    L = jnp.eye(6, dtype=dtype) + 0.2 * jnp.tril(jnp.ones((6, 6), dtype), -1)
    metric = sj.LeftInvariant(L @ L.T)
    U = jnp.linalg.cholesky(metric.W)
    sc = SepticScheme()
    h = jnp.asarray(0.3, dtype)
    v = jax.random.normal(key[0], (48,), dtype)  # a random direction

    @functools.partial(jax.jit, compiler_options=sj.compiler_options(optimize=False))
    @jax.vmap
    def both(g, V, A, B):
        # The reference along v (a random direction detects any error in
        # J, g or the symmetric H): r, Jv, e, g·v and vᵀHv by nested jvp.
        d = HermiteData(h)

        def at(x):
            return sc.retract_local((g, V, A, B), x.reshape(2, 24)), d

        def res(x):
            return sc.element_residual(*at(x), metric, U)

        def en(x):
            return sc.element_energy(*at(x), metric)

        def den(x):
            return jax.jvp(en, (x,), (v,))[1]

        x0 = jnp.zeros(48, dtype)
        r, Jv = jax.jvp(res, (x0,), (v,))
        (e, gv), (_, vHv) = jax.jvp(lambda x: (en(x), den(x)), (x0,), (v,))
        Jx, r_ours = sc.residual_jacobian((g, V, A, B), d, metric, U)
        e_ours, g_ours, H = sc.energy_hessian((g, V, A, B), d, metric)
        ours = (r_ours, Jx @ v, e_ours, g_ours @ v, v @ H @ v)
        return ours, (r, Jv, e, gv, vHv)

    ours, ref = both(g, *rates)
    for name, a, b in zip(("r", "Jv", "e", "g·v", "vᵀHv"), ours, ref, strict=True):
        scale = max(1.0, float(jnp.max(jnp.abs(b))))
        np.testing.assert_allclose(a, b, atol=1e-9 * scale, err_msg=name)


def test_element_has_the_node_data_at_both_ends():
    rng = np.random.default_rng(4)
    g = jnp.stack([sj.lie.exp(jnp.asarray(rng.normal(size=6) * s)) for s in (0.0, 0.7)])
    V, A, B = (jnp.asarray(rng.normal(size=(2, 6))) for _ in range(3))
    h = jnp.asarray(0.4)
    traj = SepticScheme.trajectory((g, V, A, B), jnp.asarray([0.0, 0.4]), {}, None)
    for t, k in ((0.0, 0), (0.4, 1)):  # one piece: t = h evaluates it at its end
        out = traj.twist_rates(jnp.asarray(t))
        for x, ref in zip(out, (V[k], A[k], B[k]), strict=True):
            np.testing.assert_allclose(x, ref, atol=1e-8)
    np.testing.assert_allclose(traj.pose(h), g[1], atol=1e-10)


# -- the solves ----------------------------------------------------------------------


def test_all_converged(solves):
    for key, tr in solves.items():
        assert tr.result == sj.RESULTS.successful, key
        assert bool(tr.info["converged"]), key
    assert solves["split"].method == "min_jerk-split"
    assert solves["coupled", 2].method == "min_jerk"


def test_park_brockett_is_the_euclidean_minimum_jerk_spline(solves):
    """Split: the position and the planar rotation angle are exact, to rounding."""
    tr = solves["split"]
    assert planar_error(tr) < 1e-11
    # The discrete energy is the trajectory's, and both are the exact one's.
    e = float(tr.info["energy"])
    np.testing.assert_allclose(e, float(tr.jerk_energy(sj.ParkBrockett())), rtol=1e-10)


def test_coupled_elements_converge_at_high_order(solves):
    errs = {m: planar_error(solves["coupled", m]) for m in (2, 4)}
    order = np.log2(errs[2] / errs[4])
    print(f"coupled septic: errors {errs}, order {order:.2f}")
    assert errs[4] < 1e-6
    assert order > 6.5
    # C³: the jerk-rate V̈ is continuous at the nodes.
    tr = solves["coupled", 4]
    knots = np.asarray(tr.knots)[1:-1]
    left = tr.twist_rates(knots - 1e-9)[2]
    right = tr.twist_rates(knots + 1e-9)[2]
    np.testing.assert_allclose(left, right, atol=1e-5)


def _transformed(kf, G, H=None):
    """G·kf·H: poses ``G P H``, twists and rates ``Ad_{H⁻¹}``."""
    H = jnp.eye(4) if H is None else H
    Ad = sj.lie.adjoint(sj.lie.inverse(H))
    return eqx.tree_at(
        lambda k: (
            k.poses,
            k.twist_start,
            k.twist_end,
            k.twist_rate_start,
            k.twist_rate_end,
        ),
        kf,
        (
            G @ kf.poses @ H,
            *(None if x is None else Ad @ x for x in (kf.twist_start, kf.twist_end)),
            *(
                None if x is None else Ad @ x
                for x in (kf.twist_rate_start, kf.twist_rate_end)
            ),
        ),
        is_leaf=lambda x: x is None,
    )


def test_rest_to_rest_and_left_invariance():
    base = random_keyframes(21, n=3, twists=False)
    z = jnp.zeros(6)
    kf = sj.Keyframes(
        base.poses,
        base.times,
        z,
        z,
        twist_rate_start=z,
        twist_rate_end=z,
    )
    tr = sj.min_jerk(kf)
    assert tr.result == sj.RESULTS.successful
    ends = jnp.stack([kf.times[0], kf.times[-1] - 1e-12])
    for x in tr.twist_rates(ends)[:2]:
        np.testing.assert_allclose(x, 0, atol=1e-9)
    G = sj.lie.exp(jnp.asarray([0.4, -1.0, 0.3, 2.0, -1.0, 0.5]))
    moved = sj.min_jerk(_transformed(kf, G))  # the same compiled program
    ts = jnp.linspace(kf.times[0], kf.times[-1], 57)
    np.testing.assert_allclose(moved.pose(ts), G @ tr.pose(ts), atol=1e-8)


def test_klein_is_bi_invariant_and_stationary():
    kf = random_keyframes(5, n=3)
    tr = sj.min_jerk(kf, sj.Klein())
    assert tr.result == sj.RESULTS.successful
    assert tr.method == "min_jerk-split"
    G = sj.lie.exp(jnp.asarray([0.4, -1.0, 0.3, 2.0, -1.0, 0.5]))
    H = sj.lie.exp(jnp.asarray([-0.2, 0.5, 0.7, 0.3, 1.0, -0.4]))
    # The moved set by Newton's method (the default is Gauss–Newton on the
    # rotation): the same stationary curve.
    moved = sj.min_jerk(_transformed(kf, G, H), sj.Klein(), solver="newton")
    assert moved.result == sj.RESULTS.successful
    ts = jnp.linspace(kf.times[0], kf.times[-1], 57)
    np.testing.assert_allclose(moved.pose(ts), G @ tr.pose(ts) @ H, atol=1e-8)
    # The dual solve's curve is stationary for the coupled discrete Klein energy
    # (its slope along free directions, by finite differences, against the
    # slope at a perturbed curve).
    from se3jax._solver.descent import Problem, energy

    m = 2
    t = node_times(kf.times, m)
    scheme = SepticScheme()
    nn = t.shape[0]
    key_idx = np.arange(kf.n) * m
    t_in = t.at[-1].add(-1e-12)  # the last node: the end of the last piece
    state = (tr.pose(t_in).at[key_idx].set(kf.poses), *tr.twist_rates(t_in))
    mask = scheme.free_mask(kf, nn, key_idx)
    p = Problem(scheme, sj.Klein(), scheme.element_lengths(t, kf), mask, None)
    along = jax.jit(lambda base, e, d: energy(p, scheme.retract_local(base, e * d)))
    rng = np.random.default_rng(0)
    for _ in range(3):
        d = jnp.asarray(rng.normal(size=(nn, 24))) * mask
        moved = scheme.retract_local(state, 0.05 * d[::-1])
        slope = fd5(lambda e, d=d: along(state, e, d))
        off = fd5(lambda e, d=d, moved=moved: along(moved, e, d))
        print(f"slope {float(slope):.2e} against {float(off):.2e}")
        assert abs(float(slope)) < 1e-6 * abs(float(off)), (slope, off)


@pytest.fixture(scope="module")
def gradient_problem():
    kf = random_keyframes(11, n=4)
    ts = jnp.linspace(kf.times[0], kf.times[-1], 23)

    def loss(kf):
        tr = sj.min_jerk(kf)
        P = tr.pose(ts)
        return jnp.sum(jnp.sin(P[:, :3, :]) ** 2) + 1e-4 * tr.info["energy"]

    return kf, jax.jit(jax.value_and_grad(loss))


def test_gradients_match_finite_differences(gradient_problem):
    kf, vg = gradient_problem
    grad = vg(kf)[1]
    xi = jnp.asarray([0.3, -0.2, 0.5, 1.0, -0.4, 0.2])

    def pose_moved(e):
        return eqx.tree_at(
            lambda k: k.poses, kf, kf.poses.at[1].set(kf.poses[1] @ sj.lie.exp(e * xi))
        )

    def field_moved(name, i):
        return lambda e: eqx.tree_at(
            lambda k: getattr(k, name), kf, getattr(kf, name).at[i].add(e)
        )

    checks = [
        (
            "pose[1] tangent",
            jnp.sum(grad.poses[1] * (kf.poses[1] @ sj.lie.hat(xi))),
            fd5(lambda e: vg(pose_moved(e))[0]),
        ),
        ("times[2]", grad.times[2], fd5(lambda e: vg(field_moved("times", 2)(e))[0])),
        (
            "twist_start[1]",
            grad.twist_start[1],
            fd5(lambda e: vg(field_moved("twist_start", 1)(e))[0]),
        ),
    ]
    assert_matches_fd("min_jerk", checks)


def test_ragged_batch_matches_each_set():
    short, long = random_keyframes(31, n=3), random_keyframes(32, n=4)
    batch = jax.vmap(sj.min_jerk)(sj.stack([short, long]))
    assert bool(jnp.all(batch.result == sj.RESULTS.successful))
    alone = sj.min_jerk(short)  # the paper example's program (same structure)
    ts = jnp.linspace(short.times[0], short.times[-1], 31)
    first = jax.tree.map(lambda x: x[0], batch)
    np.testing.assert_allclose(first.pose(ts), alone.pose(ts), atol=1e-9)


def test_ragged_member_of_two_keyframes_is_a_fault():
    # Two valid keyframes and no end twist: every quadratic through them has
    # zero jerk, as for a set of two (refused before tracing).
    batch = sj.stack(
        [
            random_keyframes(34, n=2, twists=False),
            random_keyframes(35, n=3, twists=False),
        ]
    )
    tr = jax.vmap(functools.partial(sj.min_jerk, checks="status"))(batch)
    np.testing.assert_array_equal(tr.info["input_ok"], [False, True])
    assert "no unique minimum-jerk motion" in sj.describe_fault(
        tr.info["input_fault"][0]
    )
    assert int(tr.info["input_fault"][1]) == 0
    np.testing.assert_array_equal(tr.result == sj.RESULTS.bad_input, [True, False])
    np.testing.assert_array_equal(tr.result == sj.RESULTS.successful, [False, True])
    member = jax.tree.map(lambda x: x[0], batch)
    with pytest.raises(ValueError, match="keyframes: two valid keyframes and no end"):
        sj.min_jerk(member)


def test_float32():
    tr = sj.min_jerk(paper_keyframes(np.float32))
    assert tr.coeffs.dtype == jnp.float32
    assert tr.result == sj.RESULTS.successful
    assert planar_error(tr) < 2e-3


# -- trace-time checks --------------------------------------------------------------


def test_bad_input_is_named():
    kf = paper_keyframes()
    with pytest.raises(ValueError, match="twist_rate_start must have shape"):
        sj.Keyframes(kf.poses, kf.times, twist_rate_start=jnp.zeros(3))
    with pytest.raises(ValueError, match="twist_rate_end: not finite"):
        sj.Keyframes(kf.poses, kf.times, twist_rate_end=jnp.full(6, jnp.nan))
    rated = eqx.tree_at(
        lambda k: k.twist_rate_start, kf, jnp.zeros(6), is_leaf=lambda x: x is None
    )
    with pytest.raises(ValueError, match=r"min_accel: kf\.twist_rate_start is given"):
        sj.min_accel(rated)
    two = sj.Keyframes(kf.poses[:2], kf.times[:2])
    with pytest.raises(ValueError, match="no unique minimum-jerk"):
        sj.min_jerk(two)
    with pytest.raises(ValueError, match="decouple=True needs a product metric"):
        sj.min_jerk(kf, PB_COUPLED, decouple=True)
    with pytest.raises(ValueError, match="min_jerk: solver='lbfgs' minimises"):
        sj.min_jerk(kf, sj.Klein(), solver="lbfgs", decouple=False)
    with pytest.raises(ValueError, match="min_jerk: scheme must be one of"):
        sj.min_jerk(kf, scheme="hermite")
    with pytest.raises(ValueError, match="stack: twist_rate_end is given for some"):
        sj.stack(
            [
                kf,
                eqx.tree_at(
                    lambda k: k.twist_rate_end,
                    kf,
                    jnp.zeros(6),
                    is_leaf=lambda x: x is None,
                ),
            ]
        )
