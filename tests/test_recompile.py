"""Repeated calls with the same shapes never recompile (counted, not timed).

A listener on JAX's backend-compile event counts XLA compilations (the event
also wraps loads from the persistent cache that tests/conftest.py sets up, so a
cache hit counts too); after one call per configuration, calls with new values
of the same shapes and dtypes (poses, times, twists, metric parameters,
tolerance, iteration cap) must add none.
"""

import contextlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_keyframes

import se3jax as sj

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


@contextlib.contextmanager
def compile_counter():
    count = [0]

    def listener(event, duration, **kwargs):
        if event == COMPILE_EVENT:
            count[0] += 1

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield count
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def other_values(seed, n, dtype):
    kf = random_keyframes(seed, n=n, dtype=dtype)
    # Different times too (same shape): keyframe times stretched.
    return sj.Keyframes(
        kf.poses, kf.times * (1 + 0.1 * seed), kf.twist_start, kf.twist_end
    )


CALLS = {
    "expmap_spline": lambda kf, a: sj.expmap_spline(kf).pose(
        jnp.linspace(kf.times[0], kf.times[-1], 7)
    ),
    "geodesic_path": lambda kf, a: sj.geodesic_path(kf).pose(kf.times[0] + 0.1),
    "min_accel": lambda kf, a: (
        sj.min_accel(
            kf, sj.ParkBrockett(a, 2 * a), tol=a * 1e-9, max_iters=int(20 + 5 * a)
        )
        .pose(kf.times[1])
        .sum()
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CALLS))
def test_same_shapes_do_not_recompile(name, dtype):
    fn = CALLS[name]
    with compile_counter() as count:
        jax.block_until_ready(fn(other_values(1, 4, dtype), 1.0))
        first = count[0]
        assert first > 0  # the counter sees compilations at all
        for seed in (2, 3):
            jax.block_until_ready(fn(other_values(seed, 4, dtype), 0.5 + seed))
        assert count[0] == first, f"{name}: {count[0] - first} recompilations"


@pytest.mark.slow
def test_user_jit_vmap_does_not_recompile():
    def batch(seed):
        sets = [other_values(seed + i, 3, np.float64) for i in range(4)]
        return jax.tree.map(lambda *xs: jnp.stack(xs), *sets)

    solve = jax.jit(jax.vmap(lambda k: sj.min_accel(k, certify=False).pose(k.times[1])))
    with compile_counter() as count:
        jax.block_until_ready(solve(batch(10)))
        first = count[0]
        jax.block_until_ready(solve(batch(20)))
        jax.block_until_ready(solve(batch(30)))
        assert first > 0 and count[0] == first
        # A new shape compiles, as it must (the counter is not blind).
        sets = [other_values(40 + i, 3, np.float64) for i in range(5)]
        jax.block_until_ready(solve(jax.tree.map(lambda *xs: jnp.stack(xs), *sets)))
        assert count[0] > first


def test_compiler_options_and_their_fallback(monkeypatch):
    from se3jax._util import compile as _compile

    opts = sj.compiler_options()
    # Those of se3jax's options this jaxlib accepts (all of them on jaxlib 0.10).
    assert opts.items() <= _compile._OPTIONS.items()
    assert opts.get("xla_cpu_use_fusion_emitters", False) is False
    # Accepted by a top-level jit (what the README tells users to do).
    f = jax.jit(lambda x: 2 * x, compiler_options=opts)
    assert float(f(3.0)) == 6.0
    # Only outside every trace may se3jax pass them to its own jit.
    assert _compile.at_top_level()
    seen = []
    jax.jit(lambda x: seen.append(_compile.at_top_level()) or x)(1.0)
    jax.vmap(lambda x: seen.append(_compile.at_top_level()) or x)(jnp.ones(2))
    assert seen == [False, False]
    # A jaxlib that does not know an option: the others, not an error.
    monkeypatch.setattr(
        _compile,
        "_OPTIONS",
        {"xla_se3jax_no_such_option": True, "xla_cpu_use_fusion_emitters": False},
    )
    _compile._supported.cache_clear()
    try:
        assert sj.compiler_options() == {"xla_cpu_use_fusion_emitters": False}
    finally:
        _compile._supported.cache_clear()


def test_eager_calls_compile_by_size(monkeypatch):
    from se3jax._util import compile as _compile

    full, quick = sj.compiler_options(), sj.compiler_options(optimize=False)
    assert full.items() <= quick.items()
    if "xla_backend_optimization_level" in _compile._supported():
        assert quick["xla_backend_optimization_level"] == 0
    assert _compile.eager_tier(_compile.QUICK_SIZE) == "quick"
    assert _compile.eager_tier(_compile.QUICK_SIZE + 1) == "full"
    seen = []
    jax.jit(lambda x: seen.append(_compile.eager_tier(1)) or x)(1.0)
    assert seen == [None] and _compile.tier_options(None) is None
    # An entry point picks its jit by the elements of its array arguments.
    tiers = []
    real = _compile.tier_options
    monkeypatch.setattr(_compile, "tier_options", lambda t: tiers.append(t) or real(t))
    f = _compile.entry_jit(lambda x: 2 * x)
    assert float(f(jnp.ones(8))[0]) == 2.0
    assert float(f(jnp.ones(_compile.QUICK_SIZE + 1))[0]) == 2.0
    assert float(jax.jit(f)(jnp.ones(8))[0]) == 2.0
    assert tiers == ["quick", "full", None]


EAGER = {
    "expmap_spline(local)": lambda kf: sj.expmap_spline(kf, chart="local"),
    "expmap_spline(global)": lambda kf: sj.expmap_spline(kf),
    "min_accel": lambda kf: sj.min_accel(kf),
    "min_accel(status)": lambda kf: sj.min_accel(kf, checks="status"),
    "geodesic_path": lambda kf: sj.geodesic_path(kf),
}


@pytest.mark.parametrize("name", list(EAGER))
def test_an_eager_call_compiles_one_program(name):
    # The call's own program and nothing else: input checks and conversions
    # of Python arguments run on the host, the input status is merged inside
    # the program; evaluating the result compiles one more.
    kf = random_keyframes(7, n=4)
    jax.block_until_ready(kf.poses)
    sj.compiler_options()  # the options probe (once per process) aside
    jax.clear_caches()
    with compile_counter() as count:
        traj = jax.block_until_ready(EAGER[name](kf))
        assert count[0] == 1
        assert traj.message == ""  # successful
        jax.block_until_ready(traj.pose(np.linspace(0.0, 1.0, 5)))
        assert count[0] == 2
