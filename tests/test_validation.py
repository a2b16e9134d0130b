"""Bad input: one test per fault, eagerly, under jit and under vmap (checks="status").

Eager checks cost no compilation; the jit/vmap tests use the cheap closed-form
methods, except one vmapped min_accel batch (checks="status"). The solver's own
honesty on NaN input is in test_hard_cases.py (it reuses a compilation there).
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_keyframes

import se3jax as sj
from se3jax._model.validate import guard, tolerance

N = 3


@functools.cache
def good(dtype=np.float64):
    kf = random_keyframes(0, n=N, dtype=dtype)
    return (
        np.array(kf.poses),
        np.array(kf.times),
        np.array(kf.twist_start),
        np.array(kf.twist_end),
    )


def bad(field, idx, value, dtype=np.float64):
    """The good problem's arrays with one entry changed."""
    arrays = dict(zip(("poses", "times", "ts", "te"), good(dtype), strict=True))
    arrays = {k: v.copy() for k, v in arrays.items()}
    arrays[field][idx] = value
    return arrays["poses"], arrays["times"], arrays["ts"], arrays["te"]


def raises(match, *args, **kw):
    with pytest.raises(ValueError, match=match):
        sj.Keyframes(*args, **kw)


# -- Keyframes, eagerly -------------------------------------------------------


def test_times_equal():
    raises(
        r"times\[2\]: not strictly increasing.* equals times\[1\]",
        *bad("times", 2, good()[1][1]),
    )


def test_times_decreasing():
    raises(
        r"times\[2\]: not strictly increasing.* is before times\[1\]",
        *bad("times", 2, -5.0),
    )


def test_nan_in_poses():
    raises(
        r"poses\[1\]: not finite .*entry \[0, 2\] = nan",
        *bad("poses", (1, 0, 2), np.nan),
    )


def test_inf_in_times():
    raises(r"times\[1\]: not finite .*inf", *bad("times", 1, np.inf))


@pytest.mark.parametrize("field, name", [("ts", "twist_start"), ("te", "twist_end")])
def test_nan_in_twists(field, name):
    raises(rf"{name}: not finite", *bad(field, 4, np.nan))


def test_rotation_not_orthonormal():
    P = good()[0].copy()
    P[1, :3, :3] *= 1 + 1e-3
    raises(r"poses\[1\]: rotation block not orthonormal .*project=True", P, good()[1])


def test_orthonormality_tolerance_is_dtype_aware():
    # An error of 1e-6 is rounding in float32 and a fault in float64.
    assert tolerance(np.float32) > 1e-5 > 1e-7 > tolerance(np.float64)
    for dtype, ok in ((np.float32, True), (np.float64, False)):
        P = good()[0].astype(dtype)
        P[2, :3, :3] *= 1 + 1e-6
        t = good()[1].astype(dtype)
        if ok:
            sj.Keyframes(P, t)
        else:
            raises(r"poses\[2\]: rotation block not orthonormal", P, t)


def test_project_to_nearest_rotation():
    P0, t = good()[:2]
    rng = np.random.default_rng(3)
    P = P0.copy()
    P[:, :3, :3] += 1e-3 * rng.normal(size=(N, 3, 3))
    for kf in (sj.Keyframes(P, t, project=True), sj.Keyframes.from_matrices(P, t)):
        R = np.asarray(kf.poses[:, :3, :3])
        U, _, Vt = np.linalg.svd(P[:, :3, :3])
        np.testing.assert_allclose(R, U @ Vt, atol=1e-13)  # the polar factor
        np.testing.assert_allclose(kf.poses[:, :3, 3], P[:, :3, 3])
    # Exact rotations are a fixed point, and the projection is differentiable.
    np.testing.assert_allclose(sj.Keyframes(P0, t, project=True).poses, P0, atol=1e-14)
    g = jax.grad(lambda P: jnp.sum(sj.Keyframes(P, t, project=True).poses ** 3))(P0)
    assert np.isfinite(g).all()


def test_project_refuses_reflections_and_bottom_rows():
    P = good()[0].copy()
    P[1, :3, 0] *= -1
    raises(
        r"project=True\): poses\[1\].*cannot be projected", P, good()[1], project=True
    )
    raises(
        r"project=True\): poses\[0\]: bottom row",
        *bad("poses", (0, 3, 3), 2.0)[:2],
        project=True,
    )


def test_reflection():
    P = good()[0].copy()
    P[2, :3, 1] *= -1
    raises(r"poses\[2\]: rotation block has determinant -1", P, good()[1])


def test_bottom_row():
    raises(
        r"poses\[0\]: bottom row is not \[0, 0, 0, 1\] \(got \[0.5",
        *bad("poses", (0, 3, 0), 0.5),
    )


@pytest.mark.parametrize(
    "args, match",
    [
        ((np.zeros((3, 3, 4)), np.arange(3.0)), "poses must have shape"),
        ((np.stack([np.eye(4)] * 3), np.arange(4.0)), "times must have shape"),
        (
            (np.stack([np.eye(4)] * 3), np.arange(3.0), np.zeros(5)),
            "twist_start must have shape",
        ),
        (
            (np.stack([np.eye(4)] * 3), np.arange(3.0), None, np.zeros((1, 6))),
            "twist_end must have shape",
        ),
    ],
)
def test_wrong_shapes(args, match):
    raises(match, *args)


@pytest.mark.parametrize("which", ["poses", "times", "twist_start"])
def test_integer_dtypes(which):
    P, t, ts, _ = good()
    args = {"poses": P, "times": t, "twist_start": ts}
    args[which] = np.round(args[which]).astype(np.int32)
    raises(
        rf"{which} must be a floating array",
        args["poses"],
        args["times"],
        args["twist_start"],
    )


def test_fewer_than_two_keyframes():
    raises("at least 2 keyframes", np.eye(4)[None], np.zeros(1))


def test_batched_keyframes_name_the_member():
    P = np.stack([good()[0]] * 2)
    t = np.stack([good()[1]] * 2)
    t[1, 2] = t[1, 1]
    raises(r"times\[1, 2\]: not strictly increasing", P, t)


def test_checks_argument():
    sj.Keyframes(*bad("times", 2, -5.0), checks="status")  # deferred: no error here
    raises("checks must be 'raise' or 'status'", *good(), checks="later")
    with pytest.raises(ValueError, match="checks must be 'raise' or 'status'"):
        sj.geodesic_path(sj.Keyframes(*good()), checks="never")


@pytest.mark.parametrize("fn", ["expmap_spline", "geodesic_path", "min_accel"])
def test_functions_check_deferred_keyframes(fn):
    kf = sj.Keyframes(*bad("poses", (1, 1, 1), np.inf), checks="status")
    with pytest.raises(ValueError, match=rf"{fn}: poses\[1\]: not finite"):
        getattr(sj, fn)(kf)


# -- min_accel / expmap_spline arguments ------------------------------------------


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (
            {"samples_per_segment": 0},
            "samples_per_segment must be an integer ≥ 1, got 0",
        ),
        ({"samples_per_segment": 2.0}, "samples_per_segment must be an integer"),
        ({"samples_per_segment": True}, "samples_per_segment must be an integer"),
        ({"max_iters": -1}, "max_iters must be an integer"),
        ({"tol": float("nan")}, "tol must be a finite number"),
        ({"tol": -1e-3}, "tol must be a finite number"),
        ({"solver": "adam"}, "solver must be one of"),
        ({"scheme": "spectral"}, "scheme must be one of"),
        ({"checks": "warn"}, "checks must be 'raise' or 'status'"),
    ],
)
def test_bad_min_accel_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        sj.min_accel(sj.Keyframes(*good()), **kwargs)


def test_unknown_chart():
    with pytest.raises(
        ValueError, match="chart must be 'global' or 'local', got 'polar'"
    ):
        sj.expmap_spline(sj.Keyframes(*good()), chart="polar")


# -- metrics -------------------------------------------------------------------------


def test_non_symmetric_W():
    W = np.eye(6)
    W[0, 4] = 0.3
    with pytest.raises(ValueError, match=r"W is not symmetric \(max \|W − Wᵀ\| = 0.3"):
        sj.LeftInvariant(W)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: sj.LeftInvariant(np.diag([1.0, 1, 1, 1, 1, 0])), "W is singular"),
        (lambda: sj.LeftInvariant(np.zeros((6, 6))), "W is singular"),
        (lambda: sj.ParkBrockett(1.0, 0.0), "beta = 0.0 is zero"),
    ],
)
def test_singular_W(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_non_finite_W():
    with pytest.raises(ValueError, match="W is not finite"):
        sj.LeftInvariant(np.full((6, 6), np.nan))
    with pytest.raises(ValueError, match="alpha = inf is not finite"):
        sj.ParkBrockett(np.inf, 1.0)


@pytest.mark.parametrize("solver", ["gauss-newton", "lbfgs", "jaxopt-lm"])
@pytest.mark.parametrize(
    "metric",
    [sj.LeftInvariant(np.diag([1.0, 1, 1, 1, 1, -1])), sj.ParkBrockett(-1.0, 1.0)],
    ids=["left-invariant", "park-brockett"],
)
def test_non_spd_W_with_minimising_solver(metric, solver):
    with pytest.raises(ValueError, match=rf"positive-definite .*solver='{solver}'"):
        sj.min_accel(sj.Keyframes(*good()), metric, solver=solver)
    # Newton looks for stationary points: an indefinite W is its business.
    guard("min_accel", sj.Keyframes(*good()), metric, need_spd=False)


def test_metric_checked_under_jit():
    # A traced W is checked at run time, with the same words.
    kf = sj.Keyframes(*good())
    W = np.diag([1.0, 1, 1, 1, 1, -1])

    @eqx.filter_jit
    def f(W):
        return guard("min_accel", kf, sj.LeftInvariant(W), need_spd=True)[1].W

    f(np.eye(6))
    with pytest.raises(
        eqx.EquinoxRuntimeError, match="min_accel: metric: W is not positive-definite"
    ):
        jax.block_until_ready(f(W))


# -- under jit and vmap ------------------------------------------------------------


def stacked_with_one_bad(field, idx, value):
    good_kf = sj.Keyframes(*good())
    bad_kf = sj.Keyframes(*bad(field, idx, value), checks="status")
    return jax.tree.map(lambda *a: jnp.stack(a), good_kf, bad_kf, good_kf), good_kf


def test_jit_raises_with_the_same_words():
    kf = sj.Keyframes(*bad("times", 2, -5.0), checks="status")
    f = eqx.filter_jit(lambda k: sj.geodesic_path(k).coeffs)
    with pytest.raises(
        eqx.EquinoxRuntimeError,
        match=r"geodesic_path: times\[2\]: not strictly increasing",
    ):
        jax.block_until_ready(f(kf))
    g = jax.jit(lambda k: sj.expmap_spline(k).coeffs)
    with pytest.raises(
        jax.errors.JaxRuntimeError, match=r"expmap_spline: times\[2\]: not strictly"
    ):
        jax.block_until_ready(g(kf))
    f(sj.Keyframes(*good()))  # good input passes


def test_vmap_raise_fails_if_any_member_is_bad():
    batch, _ = stacked_with_one_bad("poses", (1, 0, 0), np.nan)
    with pytest.raises(eqx.EquinoxRuntimeError, match=r"poses\[1\]: not finite"):
        jax.block_until_ready(eqx.filter_jit(jax.vmap(sj.geodesic_path))(batch).coeffs)


@pytest.mark.parametrize("chart", ["global", "local"])
def test_vmap_status_marks_bad_members_only(chart):
    batch, good_kf = stacked_with_one_bad("times", 1, np.nan)
    f = jax.jit(jax.vmap(lambda k: sj.expmap_spline(k, chart, checks="status")))
    out = f(batch)
    np.testing.assert_array_equal(out.info["input_ok"], [True, False, True])
    np.testing.assert_array_equal(out.info["input_fault_index"], [-1, 1, -1])
    assert sj.describe_fault(out.info["input_fault"]) == [
        "ok",
        "times: not finite (nan or inf)",
        "ok",
    ]
    assert np.isfinite(out.coeffs).all() and np.isfinite(out.knots).all()
    ref = sj.expmap_spline(good_kf, chart)
    for i in (0, 2):  # equal to rounding: a vmapped program against an eager one
        np.testing.assert_allclose(out.coeffs[i], ref.coeffs, rtol=1e-13, atol=1e-13)
    if chart == "local":
        np.testing.assert_array_equal(out.info["converged"], [True, False, True])
    # The bad member contributes nothing, and no NaN, to a masked batch loss.
    ts = jnp.linspace(0.1, 0.9, 5)

    def loss(poses):
        tr = jax.vmap(lambda k: sj.expmap_spline(k, chart, checks="status"))(
            eqx.tree_at(lambda k: k.poses, batch, poses)
        )
        per = jnp.sum(jax.vmap(lambda t: t.pose(ts))(tr) ** 2, (1, 2, 3))
        return jnp.sum(jnp.where(tr.info["input_ok"], per, 0.0))

    g = jax.jit(jax.grad(loss))(batch.poses)
    assert np.isfinite(g).all() and not np.any(g[1])


def test_status_global_chart_fault():
    from helpers import spinning_keyframes

    kf = spinning_keyframes(n=8, turns=2)
    tr = sj.expmap_spline(kf, checks="status")
    assert not bool(tr.info["input_ok"])
    assert "chart='local'" in sj.describe_fault(tr.info["input_fault"])


def test_describe_fault():
    assert sj.describe_fault(0) == "ok"
    both = sj.describe_fault((1 << 1) | (1 << 5))
    assert (
        "rotation block not orthonormal" in both and "not strictly increasing" in both
    )
    assert sj.describe_fault(np.array([0, 1])) == [
        "ok",
        "poses: not finite (nan or inf)",
    ]


def test_vmap_min_accel_status():
    # One compilation: the same jitted batch solve on a batch with a bad
    # member and on the all-good batch.
    batch, good_kf = stacked_with_one_bad("poses", (2, 0, 0), 7.0)  # not a rotation
    solve = jax.jit(
        jax.vmap(
            lambda k: sj.min_accel(
                k, samples_per_segment=2, certify=False, checks="status"
            )
        )
    )
    out = solve(batch)
    np.testing.assert_array_equal(out.info["input_ok"], [True, False, True])
    np.testing.assert_array_equal(out.info["converged"], [True, False, True])
    np.testing.assert_array_equal(
        out.result == sj.RESULTS.bad_input, [False, True, False]
    )
    np.testing.assert_array_equal(
        out.result == sj.RESULTS.successful, [True, False, True]
    )
    assert "not orthonormal" in sj.describe_fault(out.info["input_fault"][1])
    assert int(out.info["input_fault_index"][1]) == 2
    assert np.isfinite(out.coeffs).all() and np.isfinite(out.info["energy"]).all()
    all_good = solve(jax.tree.map(lambda *a: jnp.stack(a), good_kf, good_kf, good_kf))
    for i in (0, 2):
        np.testing.assert_array_equal(out.coeffs[i], all_good.coeffs[i])
        np.testing.assert_array_equal(out.info["energy"][i], all_good.info["energy"][i])
