"""XLA's compile-time preset: se3jax's compiler options with and without it.

Usage: python scripts/benchmark_preset.py [--out BENCHMARKS.md] [--repeat N]
       [--only NAME,...] [--print]

``sj.compiler_options()`` holds XLA's classic CPU emitter and
``xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_COMPILE``. Each program is compiled
``--repeat`` times with each option set, alternating the order (ABBA...) in one
process, so that the machine's drift falls on both alike; a fresh ``jax.jit``
each time, so nothing is reused. XLA compile is ``.lower(...).compile()``; the
run time is the median of five calls. Programs on random spatial keyframe sets
(n = 5, end twists, float64): what a user compiles with these options.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import se3jax as sj

HERE = os.path.dirname(os.path.abspath(__file__))
TITLE = "Compile time: XLA's compile-time preset"
CLASSIC = {"xla_cpu_use_fusion_emitters": False}
PRESET = dict(CLASSIC, xla_cpu_opt_preset="CPU_OPT_PRESET_FAST_COMPILE")


def _keyframes(seed: int, n: int = 5) -> sj.Keyframes:
    rng = np.random.default_rng(seed)
    poses = jnp.stack([sj.lie.exp(jnp.asarray(x)) for x in rng.normal(size=(n, 6))])
    return sj.Keyframes(
        poses,
        jnp.arange(n, dtype=float),
        jnp.asarray(rng.normal(size=6)),
        jnp.asarray(rng.normal(size=6)),
    )


def programs():
    """name -> (description, function maker, argument)."""
    kf = _keyframes(0)
    kfb = sj.stack([_keyframes(i) for i in range(64)])
    ts = jnp.linspace(0.0, 4.0, 100)

    def loss(poses):
        k = sj.Keyframes(poses, kf.times, kf.twist_start, kf.twist_end)
        return jnp.sum(sj.min_accel(k).pose(ts)[:, :3, 3] ** 2)

    return {
        "min_accel": (
            "`sj.min_accel(kf)`, defaults",
            lambda: lambda k: sj.min_accel(k).pose(ts),
            kf,
        ),
        "klein": (
            "`sj.min_accel(kf, sj.Klein())`",
            lambda: lambda k: sj.min_accel(k, sj.Klein()).pose(ts),
            kf,
        ),
        "grad": (
            "`jax.grad` of a loss through `min_accel`",
            lambda: jax.grad(loss),
            kf.poses,
        ),
        "vmap64": (
            "`vmap(min_accel)`, B = 64, certify=False",
            lambda: jax.vmap(lambda k: sj.min_accel(k, certify=False).pose(ts)),
            kfb,
        ),
        "expmap": (
            "`sj.expmap_spline(kf, chart='local')`",
            lambda: lambda k: sj.expmap_spline(k, chart="local").pose(ts),
            kf,
        ),
        "min_jerk": (
            "`sj.min_jerk(kf)`, defaults",
            lambda: lambda k: sj.min_jerk(k).pose(ts),
            kf,
        ),
    }


def measure(make, x, repeat: int):
    """Median XLA compile (s) and run (s) per option set, ``{"classic": ..., "preset": ...}``."""
    comp = {"classic": [], "preset": []}
    run = {"classic": [], "preset": []}
    order = [("classic", CLASSIC), ("preset", PRESET)]
    for r in range(repeat):
        for label, opts in order if r % 2 == 0 else order[::-1]:
            lowered = jax.jit(make(), compiler_options=opts).lower(x)
            t = time.perf_counter()
            compiled = lowered.compile()
            comp[label].append(time.perf_counter() - t)
            jax.block_until_ready(compiled(x))
            samples = []
            for _ in range(5):
                t = time.perf_counter()
                jax.block_until_ready(compiled(x))
                samples.append(time.perf_counter() - t)
            run[label].append(statistics.median(samples))
    return {k: (statistics.median(comp[k]), statistics.median(run[k])) for k in comp}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="BENCHMARKS.md")
    ap.add_argument("--repeat", type=int, default=4)
    ap.add_argument("--only", default="")
    ap.add_argument("--print", action="store_true", help="print only, write nothing")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, HERE)
    from _bench_md import machine, write_section

    head = machine()
    progs = programs()
    names = [n for n in args.only.split(",") if n] or list(progs)
    rows = [
        "| program | XLA compile, classic (s) | + preset (s) | ratio "
        "| run, classic (ms) | + preset (ms) |",
        "|---|---|---|---|---|---|",
    ]
    for name in names:
        desc, make, x = progs[name]
        m = measure(make, x, args.repeat)
        (ca, ra), (cb, rb) = m["classic"], m["preset"]
        line = (
            f"| {desc} | {ca:.2f} | {cb:.2f} | {cb / ca:.2f} "
            f"| {ra * 1e3:.1f} | {rb * 1e3:.1f} |"
        )
        print(line, flush=True)
        rows.append(line)
    if args.print:
        return
    body = (
        f"Machine: {head}.\n\nCommand: `python scripts/benchmark_preset.py "
        f"--repeat {args.repeat}`. XLA's compile of each program with XLA's "
        "classic CPU emitter alone and with XLA's compile-time preset "
        "(`xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_COMPILE`; both are in "
        "`sj.compiler_options()`), alternating in one process; medians of "
        f"{args.repeat} compiles each and of five runs.\n\n" + "\n".join(rows)
    )
    write_section(args.out, TITLE, body)


if __name__ == "__main__":
    main()
