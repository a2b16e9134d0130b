"""One long keyframe set: run time and memory against the number of keyframes.

Usage: python scripts/benchmark_long.py [--out BENCHMARKS.md] [--ns 200,2000]

A SLAM-like random walk (10 keyframes per second, about 0.2 rad and 0.3 m
between keyframes, no end twists), float64, one set per call, as
``se3jax interpolate`` solves a TUM/EuRoC/KITTI file. For every method: the
first call (compile), the median run time, and the memory XLA plans for the
program (arguments, outputs and temporaries, from ``memory_analysis``). The
ratios n = 2000 / n = 200 are the O(N) check.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

jax.config.update("jax_enable_x64", True)

import se3jax as sj  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from _bench_md import machine, median_time, write_section  # noqa: E402

METHODS = {
    "expmap_spline (local chart)": lambda kf: sj.expmap_spline(kf, chart="local"),
    "geodesic_path": sj.geodesic_path,
    "min_accel (split, default)": lambda kf: sj.min_accel(kf, certify=False),
    "min_accel (coupled SE(3))": lambda kf: sj.min_accel(
        kf, certify=False, decouple=False
    ),
}


def random_walk(n: int, seed: int = 0) -> sj.Keyframes:
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(np.cumsum(0.2 * rng.normal(size=(n, 3)), 0)).as_matrix()
    poses = np.zeros((n, 4, 4))
    poses[:, :3, :3] = R
    poses[:, :3, 3] = np.cumsum(0.3 * rng.normal(size=(n, 3)), 0)
    poses[:, 3, 3] = 1.0
    return sj.Keyframes(jnp.asarray(poses), jnp.asarray(0.1 * np.arange(n)))


def measure(name: str, n: int, repeats: int) -> dict:
    kf = random_walk(n)
    fn = METHODS[name]

    def solve(kf):
        tr = fn(kf)
        ts = jnp.linspace(tr.t0, tr.t1, 10 * n)  # 100 Hz samples
        return tr.pose(ts), tr.info.get("iterations", jnp.zeros((), jnp.int32))

    t = time.perf_counter()
    compiled = jax.jit(solve).lower(kf).compile()
    jax.block_until_ready(compiled(kf))
    first = time.perf_counter() - t
    mem = compiled.memory_analysis()
    total = (
        mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes
    )
    run = median_time(lambda: compiled(kf), repeats)
    iters = int(compiled(kf)[1])
    return {"first": first, "run": run, "mem": total, "iters": iters}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="write a section of this Markdown file")
    ap.add_argument("--ns", default="200,2000", help="keyframe counts, smallest first")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--methods", default=None, help="comma-separated substrings of method names"
    )
    args = ap.parse_args(argv)
    names = [
        m
        for m in METHODS
        if args.methods is None or any(x in m for x in args.methods.split(","))
    ]
    ns = [int(x) for x in args.ns.split(",")]
    where = machine()
    rows = []
    for name in names:
        res = {n: measure(name, n, args.repeats) for n in ns}
        for n in ns:
            r = res[n]
            print(name, n, r, flush=True)
        lo, hi = res[ns[0]], res[ns[-1]]
        rows.append((name, res, hi["run"] / lo["run"], hi["mem"] / lo["mem"]))
    head = (
        "| method | n | first call s | run ms | GN iterations | memory MB |\n"
        "|---|---|---|---|---|---|\n"
    )
    body = ""
    for name, res, _, _ in rows:
        for n in ns:
            r = res[n]
            it = str(r["iters"]) if "min_accel" in name else "–"
            body += (
                f"| {name} | {n} | {r['first']:.1f} | {1e3 * r['run']:.2f} | {it} "
                f"| {r['mem'] / 2**20:.1f} |\n"
            )
    ratios = "\n".join(
        f"- {name}: run time ×{t:.1f}, memory ×{m:.1f} for {ns[-1] // ns[0]}× the "
        "keyframes"
        for name, _, t, m in rows
    )
    text = (
        f"Machine: {where}.\n\nCommand: `python scripts/benchmark_long.py "
        f"{' '.join(sys.argv[1:] if argv is None else argv)}` (one run).\n\n"
        "One set of n keyframes, a SLAM-like random walk at 10 keyframes per "
        "second (about 0.2 rad and 0.3 m apart, no end twists), float64, sampled "
        "at 100 Hz (10 n samples), as `se3jax interpolate` solves one TUM / EuRoC "
        "/ KITTI file. First call = trace + compile + one run; run = median of "
        f"{args.repeats}; memory = what XLA plans for the program (arguments, "
        "outputs, temporaries).\n\n" + head + body + "\n" + ratios + "\n"
    )
    print(text)
    out = {name: (t, m) for name, _, t, m in rows}
    if args.out:
        write_section(
            args.out, "Long sequences: one set of thousands of keyframes", text
        )
    return out


if __name__ == "__main__":
    main()
