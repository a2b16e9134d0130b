"""The Gauss–Newton hot path: min_accel against expmap_spline, and where the time goes.

Usage: python scripts/benchmark_hotpath.py [--out BENCHMARKS.md] [--quick]

For random spatial keyframe sets (n = 5, end twists, Park–Brockett) at
B = 1 and 64, hermite m = 4 (the default) and 16, float64 and float32:
compile time, run time per problem, XLA temporaries of ``jit(vmap(min_accel))``, and the same for
``expmap_spline`` (local chart, fit plus 100 pose evaluations), with their
ratio (issue 6 asks for ≤ 20x). Then, for one batch, the cost of one
Gauss–Newton linearisation (structured element Jacobian) against one residual
evaluation. Everything in one process, so the ratios compare like with like.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))
sys.path.insert(0, HERE)
from _bench_md import machine, median_time, write_section  # noqa: E402
from benchmark import expmap_fn, keyframe_batch  # noqa: E402

import se3jax as sj  # noqa: E402
from se3jax._methods import minaccel as MA  # noqa: E402
from se3jax._solver import descent as S  # noqa: E402

EVALS = 100


def batch(B, n, dtype=np.float64):
    return keyframe_batch(B, n, dtype)[0]


def measure(fn, args, repeats):
    t0 = time.perf_counter()
    c = jax.jit(jax.vmap(fn), compiler_options=sj.compiler_options())
    c = c.lower(*args).compile()
    tc = time.perf_counter() - t0
    out = jax.block_until_ready(c(*args))  # warm-up
    t = median_time(lambda: c(*args), repeats)
    return tc, t, c.memory_analysis().temp_size_in_bytes / 2**20, out


def min_accel_fn(m):
    def fn(kf):
        tr = sj.min_accel(kf, samples_per_segment=m, certify=False)
        ts = jnp.linspace(kf.times[0], kf.times[-1], EVALS)
        return tr.pose(ts), tr.info["converged"], tr.info["iterations"]

    return fn


def problem(kf, m):
    """The discretised problem min_accel builds (same set-up, private API)."""
    scheme = MA.HermiteScheme()
    key_idx = np.arange(kf.n) * m
    t_nodes = MA.node_times(kf.times, m)
    nn = scheme.num_nodes(t_nodes)
    warm = sj.expmap_spline(kf, chart="local")
    state0 = scheme.initial_state(kf, warm, t_nodes, key_idx)
    metric = sj.ParkBrockett()
    U = MA.residual_factor(metric.matrix())
    p = S.Problem(
        scheme,
        metric,
        scheme.element_lengths(t_nodes, kf),
        scheme.free_mask(kf, nn, key_idx),
        U,
    )
    return p, state0, nn


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="BENCHMARKS.md")
    ap.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test")
    a = ap.parse_args(argv)
    n = 3 if a.quick else 5
    f32, f64 = np.float32, np.float64
    grid = (
        [(1, 4, f64), (1, 4, f32)]
        if a.quick
        else [
            (1, 4, f64),
            (64, 4, f64),
            (1, 16, f64),
            (64, 16, f64),
            (1, 4, f32),
            (64, 4, f32),
            (64, 16, f32),
        ]
    )
    repeats = 2 if a.quick else 5
    rows = []
    for B, m, dtype in grid:
        kf = batch(B, n, dtype)
        cm, tm, mm, out = measure(min_accel_fn(m), (kf,), repeats)
        ce, te, _, _ = measure(expmap_fn, (kf,), repeats)
        conv = float(np.mean(np.asarray(out[1])))
        rows.append(
            f"| {np.dtype(dtype).name} | {B} | {m} | {cm:.1f} | {1e3 * tm / B:.2f} | {mm:.1f} | {ce:.1f} | "
            f"{1e3 * te / B:.3f} | {tm / te:.0f} | {int(np.max(out[2]))} | {conv:.0%} |"
        )
        print(rows[-1], flush=True)

    # One linearisation against one residual evaluation, at a fixed state.
    B, m = (2, 4) if a.quick else (64, 16)
    kf = batch(B, n)
    states = jax.jit(jax.vmap(lambda k: problem(k, m)[1]))(kf)

    def lin(k, s):
        p, _, nn = problem(k, m)
        return S.gn_linearize(p, s, nn)  # all of it, or XLA drops the Jacobian

    def res(k, s):
        p = problem(k, m)[0]
        loc = S.windows(p, s)
        r = jax.vmap(lambda lo, h: p.scheme.element_residual(lo, h, p.metric, p.U))(
            loc, p.h
        )
        return jnp.sum(r * r)

    def setup(k, s):
        return jax.tree.leaves(problem(k, m)[1])[0]

    split = {}
    for name, fn in (("set-up", setup), ("residual", res), ("linearisation", lin)):
        tc, t, mem, _ = measure(fn, (kf, states), repeats)
        split[name] = (tc, t / B, mem)
    lines = [
        f"Machine: {machine()}.",
        "Command: `python scripts/benchmark_hotpath.py`.",
        "",
        f"Random spatial keyframe sets (n = {n}, end twists), Park–Brockett, "
        "hermite, Gauss–Newton, certify=False, float64 and float32 (each "
        "with its default tolerance); "
        f"{EVALS} pose evaluations per problem included on both sides. "
        "Run times are medians after compilation; the ratio is min_accel / "
        "expmap_spline from the same process.",
        "",
        "| dtype | B | m | min_accel compile (s) | min_accel per problem (ms) | "
        "XLA temporaries (MiB) | expmap compile (s) | expmap per problem (ms) | "
        "ratio | GN iterations (max) | converged |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"One Gauss–Newton linearisation (structured element Jacobian, assembly "
        f"of the banded normal equations) against one residual evaluation, "
        f"B = {B}, m = {m}, float64, per problem; each includes the shared set-up "
        "(warm start, problem data), shown on its own in the first row:",
        "",
        "| computation | compile (s) | per problem (ms) | XLA temporaries (MiB) |",
        "|---|---|---|---|",
    ]
    for name, (tc, t, mem) in split.items():
        lines.append(f"| {name} | {tc:.1f} | {1e3 * t:.3f} | {mem:.1f} |")
    write_section(a.out, "Gauss–Newton hot path", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
