"""Minimum jerk (``sj.min_jerk``): accuracy, first-call latency and run time.

Usage: python scripts/benchmark_minjerk.py [--out BENCHMARKS.md] [--print]

Accuracy on the paper's planar example under Park–Brockett, against the
Euclidean minimum-jerk splines of the positions and of the rotation angle
(the exact optimum; a dense numpy solve of their C⁴ conditions): the split
solve (the default) and the coupled SE(3) solve (``decouple=False``) at
m = 2, 4, 8. Latency as in ``benchmark_latency.py``: each program in a fresh
process without the persistent cache, first call minus second call, on the
random spatial keyframe set n = 5 with end twists.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "..", "tests"))

TITLE = "Minimum jerk"

# name -> (description, the budget of min_accel's counterpart in s, the call)
PROGRAMS = {
    "min_jerk": (
        "`sj.min_jerk(kf)`, defaults (split)",
        5.0,
        "sj.min_jerk(kf).pose(ts)",
    ),
    "coupled": (
        "`sj.min_jerk(kf, decouple=False)` (coupled SE(3), Gauss–Newton)",
        None,
        "sj.min_jerk(kf, decouple=False).pose(ts)",
    ),
    "klein": (
        "`sj.min_jerk(kf, sj.Klein())` (split, Gauss–Newton)",
        10.0,
        "sj.min_jerk(kf, sj.Klein()).pose(ts)",
    ),
    "grad_opts": (
        "`jax.grad` of a loss through `min_jerk`, `jit(..., compiler_options=sj.compiler_options())`",
        15.0,
        "JERK_GRAD_OPTS(kf.poses)",
    ),
    "vmap64_opts": (
        "`jit(vmap(min_jerk))`, B = 64, with `sj.compiler_options()`",
        8.0,
        "JERK_VMAP_OPTS(kfb)",
    ),
}


def accuracy():
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    from test_minjerk import planar_error

    import se3jax as sj
    from se3jax.cli._demo import paper_keyframes

    kf = paper_keyframes()
    rows = []
    for label, kw, ms in (
        ("split (default)", {}, (2,)),
        ("coupled (`decouple=False`)", {"decouple": False}, (2, 4, 8)),
    ):
        prev = None
        for m in ms:
            t0 = time.perf_counter()
            tr = sj.min_jerk(kf, samples_per_segment=m, **kw)
            jax.block_until_ready(tr.coeffs)
            first = time.perf_counter() - t0
            t0 = time.perf_counter()
            for _ in range(5):
                jax.block_until_ready(
                    sj.min_jerk(kf, samples_per_segment=m, **kw).coeffs
                )
            run = (time.perf_counter() - t0) / 5
            err = planar_error(tr)
            order = "" if prev is None else f"{np.log2(prev / err):.1f}"
            prev = err
            rows.append(
                f"| {label} | {m} | {err:.1e} | {order} | {int(tr.info['iterations'])} "
                f"| {first:.1f} | {run * 1e3:.1f} |"
            )
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="BENCHMARKS.md")
    ap.add_argument("--print", action="store_true", help="print only, write nothing")
    args = ap.parse_args(argv)
    from benchmark_latency import child_times

    root = os.path.dirname(HERE)
    lat_rows = []
    for name, (desc, budget, call) in PROGRAMS.items():
        first, second = child_times(call, root, name)
        print(
            f"{name:12s} latency {first - second:6.1f} s   run {second * 1e3:7.1f} ms",
            flush=True,
        )
        b = "–" if budget is None else f"≤ {budget:g} s"
        lat_rows.append(
            f"| {desc} | {b} | {first - second:.1f} s | {second * 1e3:.1f} ms |"
        )
    acc = accuracy()
    print("\n".join(acc))
    if args.print:
        return
    from _bench_md import machine, write_section

    body = "\n".join(
        [
            f"Machine: {machine()}.",
            "",
            "Command: `python scripts/benchmark_minjerk.py`.",
            "",
            "The paper's planar example under Park–Brockett: largest pose error "
            "(position, rotation angle) on 401 times against the exact optimum "
            "(the Euclidean minimum-jerk splines), Gauss–Newton iterations, the "
            "first call in this process (compile included) and the run time after it:",
            "",
            "| solve | m | error | order | iterations | first call (s) | run (ms) |",
            "|---|---|---|---|---|---|---|",
            *acc,
            "",
            "First-call latency, a fresh process per program without the persistent "
            "cache (first call − second call), random spatial keyframes n = 5 with end "
            "twists; the budget is that of min_accel's counterpart:",
            "",
            "| program | budget | latency | run |",
            "|---|---|---|---|",
            *lat_rows,
        ]
    )
    write_section(args.out, TITLE, body)


if __name__ == "__main__":
    main()
