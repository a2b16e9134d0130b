"""Gradient cost, gradient memory and batched throughput of min_accel.

Usage: python scripts/benchmark_batching.py [--out BENCHMARKS.md] [--quick]

1. Reverse-mode gradient of a scalar loss of sampled poses through
   ``min_accel`` (implicit differentiation: one banded Hessian solve), with
   respect to keyframe poses, times, end twists and the metric, against the
   forward solve and sampling alone; one problem and a vmapped batch of 64.
2. Memory of the compiled gradient at iteration caps 10, 50, 200: XLA's
   temporary buffer size (``compiled.memory_analysis()``). Back-propagating
   through the iterations would store every iterate; the implicit gradient
   stores none, so the figure must not grow with the cap.
3. Throughput: a vmapped batch of B ∈ {1, …, 1024} problems, time per
   problem, XLA's FLOP count per problem and the Gauss–Newton iteration
   counts; against it, the same problems solved one at a time (the first 64
   of the set, each its own call).

Problems differ in how many Gauss–Newton iterations they need (2 to 9 here),
so a single problem is not a fair baseline: the gradient ratio is also given
over 16 problems one at a time, and batches are compared with solving their
own problems one at a time.

Random spatial keyframe sets (n = 4, end twists, fixed seeds), Park–Brockett
(α, β) = (1, 0.5), hermite m = 4, Gauss–Newton, float64. Every time is the
median of several runs after compilation; compile times are reported apart.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
sys.path.insert(0, os.path.dirname(__file__))
from _bench_md import machine, median_time, write_section  # noqa: E402
from helpers import random_keyframes  # noqa: E402

import se3jax as sj  # noqa: E402
from se3jax._util.chunks import _split  # noqa: E402

N_KEY = 4
CHUNK = 256  # min_accel(batch_chunk=...): batches above it are solved in chunks
METRIC = sj.ParkBrockett(1.0, 0.5)


def batch(B, seed=0):
    sets = [random_keyframes(seed + i, n=N_KEY) for i in range(B)]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *sets)


def make_loss(max_iters=None):
    def loss(kf, metric):
        tr = sj.min_accel(kf, metric, certify=False, max_iters=max_iters)
        ts = jnp.linspace(tr.t0, tr.t1, 25)
        P = tr.pose(ts)
        return jnp.sum(jnp.sin(P[:, :3, :]) ** 2), tr.info["converged"]

    return loss


def compiled(fn, *args):
    t = time.perf_counter()
    c = jax.jit(fn, compiler_options=sj.compiler_options()).lower(*args).compile()
    return c, time.perf_counter() - t


def gradient_cost(repeats):
    rows = []
    loss = make_loss()
    grad = jax.value_and_grad(loss, argnums=(0, 1), has_aux=True)
    for B in (1, 64):
        if B == 1:
            kf = jax.tree.map(lambda x: x[0], batch(1))
            fwd, vg = loss, grad
        else:
            kf = batch(B)
            fwd = jax.vmap(loss, in_axes=(0, None))
            vg = jax.vmap(grad, in_axes=(0, None))
        cf, tcf = compiled(fwd, kf, METRIC)
        cg, tcg = compiled(vg, kf, METRIC)
        (_, conv), _ = cg(kf, METRIC)
        tf = median_time(lambda cf=cf, kf=kf: cf(kf, METRIC), repeats)
        tg = median_time(lambda cg=cg, kf=kf: cg(kf, METRIC), repeats)
        rows.append((str(B), tcf, tcg, tf, tg, bool(jnp.all(conv)), None))
        print("gradient", rows[-1], flush=True)
        if B == 1:
            rows.append(one_at_a_time_gradient(cf, cg, repeats))
    return rows


def one_at_a_time_gradient(cf, cg, repeats, count=16):
    """Forward and gradient of ``count`` problems, each its own call (same programs)."""
    kfs = batch(count, seed=100)
    tf, tg, ok = [], [], True
    for i in range(count):
        kf = jax.tree.map(lambda x, i=i: x[i], kfs)
        tf.append(median_time(lambda kf=kf: cf(kf, METRIC), repeats))
        tg.append(median_time(lambda kf=kf: cg(kf, METRIC), repeats))
        ok &= bool(cg(kf, METRIC)[0][1])
    ratios = [g / f for f, g in zip(tf, tg, strict=True)]
    row = (
        f"1, mean of {count} problems",
        float("nan"),
        float("nan"),
        sum(tf) / count,
        sum(tg) / count,
        ok,
        (min(ratios), max(ratios)),
    )
    print("gradient", row, flush=True)
    return row


def gradient_memory():
    kf = jax.tree.map(lambda x: x[0], batch(1))
    rows = []
    for cap in (10, 50, 200):
        loss = make_loss(cap)
        grad = jax.grad(lambda k, m, loss=loss: loss(k, m)[0], argnums=(0, 1))
        cg, _ = compiled(grad, kf, METRIC)
        cf, _ = compiled(loss, kf, METRIC)
        mg, mf = cg.memory_analysis(), cf.memory_analysis()
        rows.append((cap, mf.temp_size_in_bytes, mg.temp_size_in_bytes))
        print("memory", rows[-1], flush=True)
    return rows


def _solve_one(k):
    tr = sj.min_accel(k, METRIC, certify=False, batch_chunk=CHUNK)
    return tr.pose(jnp.linspace(0.0, 1.0, 5)), tr.info["iterations"]


def throughput(sizes, repeats, single=64):
    rows = []
    solve = jax.vmap(_solve_one)
    for B in sizes:
        kf = batch(B, seed=10_000)
        c, tc = compiled(solve, kf)
        flops = (c.cost_analysis() or {}).get("flops", float("nan"))
        t = median_time(lambda c=c, kf=kf: c(kf), repeats if B < 1024 else 3)
        its = c(kf)[1]
        # XLA counts a loop body once: above batch_chunk the program is a
        # lax.map over chunks, so its count is one chunk's.
        per = _split(B, CHUNK)[1] if B > CHUNK else B
        rows.append(
            (B, tc, t, t / B, flops / per, float(jnp.mean(its)), int(its.max()))
        )
        print("throughput", rows[-1], flush=True)
    # The same problems one at a time (the first `single` of the set, each its
    # own call of the B = 1 program): the alternative that batching replaces.
    kf = batch(single, seed=10_000)
    c, _ = compiled(solve, jax.tree.map(lambda x: x[:1], kf))
    ts, its = [], []
    for i in range(single):
        k1 = jax.tree.map(lambda x, i=i: x[i : i + 1], kf)
        ts.append(median_time(lambda k1=k1: c(k1), repeats))
        its.append(int(c(k1)[1][0]))
    one = (single, sum(ts) / single, sum(its) / single, max(its))
    print("one at a time", one, flush=True)
    return rows, one


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="BENCHMARKS.md")
    ap.add_argument(
        "--quick", action="store_true", help="small sizes, for a smoke test"
    )
    args = ap.parse_args(argv)
    repeats = 2 if args.quick else 5
    sizes = (1, 8) if args.quick else (1, 4, 16, 64, 256, 1024)
    g = gradient_cost(repeats)
    mem = [] if args.quick else gradient_memory()
    thr, one = throughput(sizes, repeats, 8 if args.quick else 64)

    lines = [
        f"Machine: {machine()}.",
        "Command: `python scripts/benchmark_batching.py`. Random spatial keyframe sets "
        f"(n = {N_KEY}, end twists), Park–Brockett (1, 0.5), hermite m = 4, "
        "Gauss–Newton, float64; times are medians after compilation, ratios from "
        "the same run.",
        "",
        "Reverse-mode gradient of a loss of 25 sampled poses with respect to poses, "
        "times, end twists and metric (implicit differentiation), against the "
        "forward solve with the same sampling:",
        "",
        "| batch | compile forward (s) | compile gradient (s) | forward (ms) | "
        "value and gradient (ms) | ratio | converged |",
        "|---|---|---|---|---|---|---|",
    ]
    for B, tcf, tcg, tf, tg, ok, spread in g:
        ratio = f"{tg / tf:.2f}"
        if spread is not None:
            ratio += f" (per problem {spread[0]:.2f}–{spread[1]:.2f})"
        c = "—" if tcf != tcf else f"{tcf:.1f}"
        cg = "—" if tcg != tcg else f"{tcg:.1f}"
        lines.append(
            f"| {B} | {c} | {cg} | {1e3 * tf:.1f} | {1e3 * tg:.1f} | {ratio} | {ok} |"
        )
    if mem:
        lines += [
            "",
            "XLA temporary memory of the compiled computation against the iteration "
            "cap (`compiled.memory_analysis().temp_size_in_bytes`):",
            "",
            "| max_iters | forward (KiB) | gradient (KiB) |",
            "|---|---|---|",
        ]
        for cap, mf, mg in mem:
            lines.append(f"| {cap} | {mf / 1024:.1f} | {mg / 1024:.1f} |")
    lines += [
        "",
        "Batched throughput, `jax.jit(jax.vmap(min_accel))` (the batch iterates "
        f"until its slowest member converges; above {CHUNK} members, in chunks of "
        f"at most {CHUNK}, each until its own slowest member converges):",
        "",
        "| batch B | compile (s) | batch time (ms) | per problem (ms) | "
        "XLA FLOPs per problem | GN iterations mean / max |",
        "|---|---|---|---|---|---|",
    ]
    for B, tc, t, tp, fp, im, ix in thr:
        lines.append(
            f"| {B} | {tc:.1f} | {1e3 * t:.1f} | {1e3 * tp:.2f} | {fp:.3g} | "
            f"{im:.2f} / {ix} |"
        )
    n1, t1, im1, ix1 = one
    lines += [
        "",
        f"The first {n1} of these problems solved one at a time (the B = 1 program, "
        f"one call each): {1e3 * t1:.2f} ms per problem on average, "
        f"{im1:.2f} / {ix1} iterations (mean / max).",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.quick:
        write_section(args.out, "min_accel: gradients and batches", text)


if __name__ == "__main__":
    main()
