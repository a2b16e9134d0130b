"""Where a min_accel program's compile time goes, and what XLA options trade.

Usage: python scripts/benchmark_compile.py [--out BENCHMARKS.md] [--quick]

One configuration, the default one of issue 6's compile goal: a batch of 64
random spatial keyframe sets (n = 5, end twists, Park–Brockett), hermite m = 4,
Gauss–Newton, float64, 100 poses sampled per problem, under
``jax.jit(jax.vmap(...))``. Each row compiles it afresh in this process
(the command turns JAX's persistent compilation cache off) and splits the
first call into JAX's trace, its lowering to StableHLO and XLA's compile, with
the program's size before and after XLA's optimisation (StableHLO operations;
fusion instructions) and the run time of the compiled program. Rows: se3jax's
compiler options (``sj.compiler_options()``), JAX's defaults, and LLVM
optimisation levels 1 and 0 on top of se3jax's options; then the same program
with ``certify=True`` and ``info["is_minimum"]`` an output, so that XLA keeps the
exact Hessian. The ratios compare; absolute times depend on the machine.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from _bench_md import machine, median_time, write_section  # noqa: E402
from benchmark import keyframe_batch, min_accel_fn  # noqa: E402

import se3jax as sj  # noqa: E402

TITLE = "Compile time: where it goes"


def program(certify):
    # With certify, the certificate is an output (else XLA drops the Hessian).
    return jax.vmap(min_accel_fn(certify=certify))


def measure(certify, options, kf, repeats):
    """Trace, lower and compile times (s), sizes, run time (s), converged."""
    jax.clear_caches()  # a fresh trace: nothing from an earlier row
    f = jax.jit(program(certify), compiler_options=options)
    t0 = time.perf_counter()
    traced = f.trace(kf)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    n_ops = sum(
        1 for line in lowered.as_text().splitlines() if re.match(r"\s*%\S+ = ", line)
    )
    n_fusions = len(re.findall(r"\bfusion\(", compiled.as_text() or ""))
    out = jax.block_until_ready(compiled(kf))  # warm-up
    run = median_time(lambda: compiled(kf), repeats)
    conv = float(np.mean(np.asarray(out[1])))
    return t1 - t0, t2 - t1, t3 - t2, n_ops, n_fusions, run, conv


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="BENCHMARKS.md")
    ap.add_argument("--quick", action="store_true", help="B = 2, one row: a smoke test")
    args = ap.parse_args(argv)
    B = 2 if args.quick else 64
    kf, _ = keyframe_batch(B, 5, seed=900)
    base = sj.compiler_options()
    jax.jit(program(False)).trace(kf).lower()  # untimed: JAX's first-use costs
    env = []
    if jax.config.jax_enable_compilation_cache and jax.config.jax_compilation_cache_dir:
        # JAX decides once per process whether to use it: a hit is not a compile.
        env.append("a persistent compilation cache is on, XLA times may be cache reads")
    if os.environ.get("XLA_FLAGS"):
        # They apply under every row, "JAX's defaults" included.
        env.append(f"XLA_FLAGS={os.environ['XLA_FLAGS']}")
    for w in env:
        print("warning:", w, file=sys.stderr)
    rows = [("se3jax's options (`sj.compiler_options()`)", False, base)]
    if not args.quick:
        rows += [
            ("JAX's defaults (MLIR fusion emitters)", False, {}),
            (
                "se3jax's + `xla_backend_optimization_level=1`",
                False,
                {**base, "xla_backend_optimization_level": 1},
            ),
            (
                "se3jax's + `xla_backend_optimization_level=0`",
                False,
                {**base, "xla_backend_optimization_level": 0},
            ),
            ("se3jax's options, `certify=True`", True, base),
        ]
    lines = [
        f"Machine: {machine()}.",
        "Command: `python scripts/benchmark_compile.py`.",
        "",
        f"`jax.jit(jax.vmap(min_accel))` over B = {B} spatial problems (n = 5, "
        "hermite m = 4, Gauss–Newton, float64, 100 poses sampled per problem), "
        "each row compiled afresh in one process, "
        + ("; ".join(env) if env else "no persistent cache, no XLA_FLAGS")
        + ". Trace: "
        "Python to jaxpr; lower: jaxpr to StableHLO; XLA: StableHLO to machine "
        "code. Fusions: fusion instructions in XLA's optimised program. The "
        "bullets under the table in BENCHMARKS.md are written by hand from this "
        "run and the one-off runs they name; rerunning the command replaces them.",
        "",
        "| XLA options | certify | trace (s) | lower (s) | XLA compile (s) "
        "| StableHLO ops | fusions | run (ms) | converged |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, certify, options in rows:
        tr, lo, co, n_ops, n_fus, run, conv = measure(certify, options, kf, 5)
        print(name, certify, tr, lo, co, n_ops, n_fus, run, conv, flush=True)
        lines.append(
            f"| {name} | {certify} | {tr:.1f} | {lo:.1f} | {co:.1f} | {n_ops} "
            f"| {n_fus} | {run * 1e3:.1f} | {conv:.0%} |"
        )
    body = "\n".join(lines) + "\n"
    print(body)
    write_section(args.out, TITLE, body)


if __name__ == "__main__":
    # Time real compiles: JAX reads this once, at its first compile.
    jax.config.update("jax_enable_compilation_cache", False)
    main()
