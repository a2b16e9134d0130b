"""RESULTS: the status enumeration, its code in info, and Trajectory.result."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import se3jax as sj
from se3jax._solver.results import result_code, result_item

R = sj.RESULTS
T, F = jnp.asarray(True), jnp.asarray(False)


@pytest.mark.parametrize(
    "info, minimum, expected",
    [
        ({}, False, R.successful),  # a closed form, inputs checked eagerly
        ({"input_ok": F}, False, R.bad_input),
        ({"converged": T, "stalled": F}, False, R.successful),
        ({"converged": F, "stalled": F}, False, R.max_steps_reached),
        ({"converged": F, "stalled": T}, False, R.stalled),
        ({"converged": T, "is_minimum": F}, True, R.not_a_minimum),
        # A saddle asked for (Klein): not a fault.
        ({"converged": T, "is_minimum": F}, False, R.successful),
        # Bad input comes first: its solve ran on a placeholder.
        ({"converged": F, "stalled": T, "input_ok": F}, True, R.bad_input),
        ({"converged": F, "is_minimum": F}, True, R.max_steps_reached),
    ],
)
def test_result_code_precedence(info, minimum, expected):
    item = result_item(result_code(info, minimum))
    assert bool(item == expected)
    assert R[item] == R[expected]


def test_batched_results_compare_elementwise():
    codes = jnp.stack(
        [
            result_code({"converged": c, "stalled": s})
            for c, s in ((T, F), (F, T), (F, F))
        ]
    )
    item = result_item(codes.reshape(3, 1))
    np.testing.assert_array_equal(item == R.stalled, [[False], [True], [False]])
    traj = jax.vmap(
        lambda c: sj.Trajectory(
            jnp.zeros(2), jnp.zeros((1, 4, 4)), jnp.zeros((1, 4, 6)), {"result": c}
        )
    )(codes)
    np.testing.assert_array_equal(traj.result == R.successful, [True, False, False])
    with pytest.raises(ValueError, match="one concrete trajectory"):
        _ = traj.message
    assert (
        sj.Trajectory(jnp.zeros(2), jnp.zeros((1, 4, 4)), jnp.zeros((1, 4, 6))).message
        == ""
    )


def test_every_method_reports_its_result():
    from helpers import paper_keyframes

    kf = paper_keyframes()
    for tr in (sj.expmap_spline(kf), sj.geodesic_path(kf)):
        assert bool(tr.result == R.successful) and tr.message == ""
        assert tr.info["result"].dtype == jnp.int32


def test_statistics_are_the_info_typed():
    from helpers import paper_keyframes

    kf = paper_keyframes()
    tr = sj.min_accel(kf, samples_per_segment=2)
    st = tr.stats
    assert isinstance(st, sj.Statistics)
    for name in ("iterations", "converged", "energy", "evaluations", "input_ok"):
        np.testing.assert_array_equal(getattr(st, name), tr.info[name])
    assert st.residual is None and st.chart_ok is None
    assert int(st.result) == int(tr.info["result"])
    # A closed form reports its checks only; the local chart its Newton steps.
    ex = sj.expmap_spline(kf).stats
    assert ex.iterations is None and bool(ex.chart_ok) and bool(ex.input_ok)
    loc = sj.expmap_spline(kf, chart="local").stats
    assert bool(loc.converged) and float(loc.residual) < 1e-9
    # A pytree: batched like the trajectory.
    batch = jax.vmap(lambda k: sj.expmap_spline(k, chart="local"))(sj.stack([kf, kf]))
    assert batch.stats.residual.shape == (2,) and batch.stats.energy is None
