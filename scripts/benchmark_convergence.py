"""Iterations of the default solver against the mesh and the metric.

Usage: python scripts/benchmark_convergence.py [--out BENCHMARKS.md] [--sets 16]
       [--coupled-ms 4,32,64] [--pb-ms 32,128,512] [--klein-ms 4,32]
       [--ratio 32,512] [--repeats 7]

Random spatial keyframe sets (n = 5, end twists; seeds 0 … sets-1), float64,
hermite elements, ``certify=False``, default tolerance and cap (50):

- a coupled spatial inertia (mass 2, principal inertia diag(0.5, 1, 1.5),
  centre of mass (0.3, −0.2, 0.4) off the body origin): the coupled SE(3)
  problem, at each m of ``--coupled-ms``;
- Park–Brockett (the default, solved split) at each m of ``--pb-ms``;
- a coupled ``LeftInvariant`` W with an arbitrary rotation–translation
  coupling (``benchmark.coupled_metric``, condition number 10), at m = 4;
- the Klein form solved coupled (``decouple=False``, Newton) at each m of
  ``--klein-ms`` (decoupled, the default, its iterations are those of
  Newton on the Park–Brockett rotation).

For each: the largest and mean iteration count over the sets (one
``jit(vmap)`` batch), the mean number of linearisations, and how many
converged. Then, for Park–Brockett, the run time of each set on its own
(``jit``, B = 1, median of ``--repeats``) at the two m of ``--ratio`` and the
ratio of the two, per set: the mesh-independence check (16× the samples, so
equal iteration counts give about 16×).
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

import se3jax as sj  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))
sys.path.insert(0, HERE)
from _bench_md import machine, median_time, write_section  # noqa: E402
from benchmark import coupled_metric  # noqa: E402
from helpers import random_keyframes  # noqa: E402

TITLE = "Convergence: iterations against the mesh"


def inertia():
    return sj.LeftInvariant.spatial_inertia(
        2.0, np.diag([0.5, 1.0, 1.5]), [0.3, -0.2, 0.4]
    )


def keyframes(sets: int):
    kfs = [random_keyframes(s, n=5) for s in range(sets)]
    return kfs, jax.tree.map(lambda *a: jnp.stack(a), *kfs)


def info_fn(metric, m, decouple=None):
    def fn(kf):
        info = sj.min_accel(
            kf, metric, samples_per_segment=m, certify=False, decouple=decouple
        ).info
        return info["iterations"], info["evaluations"], info["converged"]

    return fn


def iterations(metric, m, batch, decouple=None):
    its, evals, conv = (
        np.asarray(x) for x in jax.jit(jax.vmap(info_fn(metric, m, decouple)))(batch)
    )
    return {
        "max": int(its.max()),
        "mean": float(its.mean()),
        "evals": float(evals.mean()),
        "converged": int(conv.sum()),
        "its": its,
    }


def per_set_times(m, kfs, repeats):
    f = jax.jit(info_fn(sj.ParkBrockett(), m))
    jax.block_until_ready(f(kfs[0]))
    return np.array([median_time(lambda k=k: f(k), repeats) for k in kfs])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="BENCHMARKS.md to update")
    ap.add_argument("--sets", type=int, default=16)
    ap.add_argument("--coupled-ms", default="4,32,64")
    ap.add_argument("--pb-ms", default="32,128,512")
    ap.add_argument("--klein-ms", default="4,32")
    ap.add_argument("--ratio", default="32,512", help="two m for the time ratio")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--no-hard", action="store_true", help="skip the arbitrary W")
    a = ap.parse_args(argv)
    ms = lambda s: [int(x) for x in s.split(",") if x]  # noqa: E731
    mach = machine()
    t_start = time.perf_counter()
    kfs, batch = keyframes(a.sets)

    rows = []
    for m in ms(a.coupled_ms):
        rows.append(
            ("spatial inertia, c off the origin", m, iterations(inertia(), m, batch))
        )
    for m in ms(a.pb_ms):
        rows.append(
            ("Park–Brockett (split)", m, iterations(sj.ParkBrockett(), m, batch))
        )
    for m in ms(a.klein_ms):
        rows.append(
            ("Klein (coupled Newton)", m, iterations(sj.Klein(), m, batch, False))
        )
    if not a.no_hard:
        rows.append(
            ("arbitrary coupled W (cond 10)", 4, iterations(coupled_metric(), 4, batch))
        )

    lo, hi = ms(a.ratio)
    t_lo, t_hi = per_set_times(lo, kfs, a.repeats), per_set_times(hi, kfs, a.repeats)
    ratio = t_hi / t_lo

    lines = [
        f"Machine: {mach}.",
        "Command: `python scripts/benchmark_convergence.py"
        + (f" --sets {a.sets}" if a.sets != 16 else "")
        + "`.",
        "",
        f"{a.sets} random spatial sets (n = 5, end twists), float64, hermite, "
        "default solver (Gauss–Newton; Newton for Klein), tolerance and cap (50). Iterations: "
        "accepted steps; linearisations: evaluations of the element kernel "
        "(trials included).",
        "",
        "| metric | m | max iterations | mean | mean linearisations | converged |",
        "|---|---|---|---|---|---|",
    ]
    for name, m, r in rows:
        lines.append(
            f"| {name} | {m} | {r['max']} | {r['mean']:.2f} | {r['evals']:.2f} "
            f"| {r['converged']}/{a.sets} |"
        )
    lines += [
        "",
        f"Park–Brockett, each set alone (B = 1, median of {a.repeats}): time at "
        f"m = {hi} against m = {lo} ({hi // lo}× the samples): "
        f"max {ratio.max():.1f}×, median {np.median(ratio):.1f}×, min {ratio.min():.1f}× "
        f"(m = {lo}: {1e3 * np.median(t_lo):.1f} ms median; m = {hi}: "
        f"{1e3 * np.median(t_hi):.1f} ms).",
        "",
        "| set | " + " | ".join(str(i) for i in range(a.sets)) + " |",
        "|---|" + "---|" * a.sets,
    ]
    by_m = {m: r["its"] for name, m, r in rows if name.startswith("Park")}
    for m in (lo, hi):
        if m in by_m:
            lines.append(
                f"| iterations, m = {m} | "
                + " | ".join(str(int(i)) for i in by_m[m])
                + " |"
            )
    lines.append("| time ratio | " + " | ".join(f"{x:.1f}" for x in ratio) + " |")
    text = "\n".join(lines)
    print(text)
    print(f"({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)
    if a.out:
        write_section(a.out, TITLE, text)
    return {name + f" m={m}": r for name, m, r in rows}, ratio


if __name__ == "__main__":
    main()
