"""Cost of one min_accel solve against samples per segment (O(N) check).

Usage: python scripts/benchmark_scaling.py [--out BENCHMARKS.md]

One spatial problem (4 keyframes, end twists), Park–Brockett, Gauss–Newton,
float64. For each m the solve is compiled once (reported separately) and then
timed as the median of several runs. The fitted exponent of run time against
the number of nodes, and the time ratio m = 512 / m = 32, are printed and
written to the output file.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from helpers import random_keyframes  # noqa: E402

import se3jax as sj  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from _bench_md import machine, median_time, write_section  # noqa: E402


def run(schemes=("hermite", "fd"), ms=(32, 64, 128, 256, 512)):
    kf = random_keyframes(11, n=4)
    rows = []
    for scheme in schemes:
        for m in ms:

            def solve(m=m, scheme=scheme):
                return sj.min_accel(
                    kf, scheme=scheme, samples_per_segment=m, certify=False
                ).coeffs

            t = time.perf_counter()
            tr = sj.min_accel(kf, scheme=scheme, samples_per_segment=m, certify=False)
            jax.block_until_ready(tr.coeffs)
            compile_s = time.perf_counter() - t
            run_s = median_time(solve)
            rows.append(
                (
                    scheme,
                    m,
                    3 * m + 1,
                    compile_s,
                    run_s,
                    int(tr.info["iterations"]),
                    bool(tr.info["converged"]),
                )
            )
            print(rows[-1], flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="BENCHMARKS.md")
    args = ap.parse_args(argv)
    rows = run()
    lines = [
        "## Scaling in samples",
        "",
        f"Machine: {machine()}.",
        "Command: `python scripts/benchmark_scaling.py`. One spatial problem (n = 4, end "
        "twists), Park–Brockett, Gauss–Newton, float64; run time is the median of 5 "
        "solves after compilation.",
        "",
        "| scheme | m | nodes | compile (s) | run (ms) | GN iterations | converged |",
        "|---|---|---|---|---|---|---|",
    ]
    for s, m, nodes, c, r, it, ok in rows:
        lines.append(f"| {s} | {m} | {nodes} | {c:.1f} | {1e3 * r:.1f} | {it} | {ok} |")
    lines.append("")
    for scheme in sorted({r[0] for r in rows}):
        sub = [r for r in rows if r[0] == scheme]
        x = np.log([r[2] for r in sub])
        y = np.log([r[4] for r in sub])
        slope = np.polyfit(x, y, 1)[0]
        ratio = sub[-1][4] / sub[0][4]
        lines.append(
            f"- {scheme}: time ∝ nodes^{slope:.2f}; m = {sub[-1][1]} / m = {sub[0][1]} "
            f"time ratio {ratio:.1f} (16x the nodes)."
        )
    text = "\n".join(lines[2:]) + "\n"
    print(text)
    write_section(args.out, "Scaling in samples", text)


if __name__ == "__main__":
    main()
