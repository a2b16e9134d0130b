"""se3jax benchmarks: throughput, scaling, accuracy against solve_bvp, metrics, memory.

Usage: python scripts/benchmark.py [--cases 1,2,3,4,6,7] [--quick] [--out BENCHMARKS.md]

Writes one ``BENCHMARKS.md`` section per case (the machine, the command and a
table; the gradient case 5 is ``scripts/benchmark_batching.py``):

1. Throughput: problems per second of ``expmap_spline`` (fit plus 100 pose
   evaluations) and ``min_accel`` (Gauss–Newton, both schemes) over batch
   sizes, keyframe counts and samples per segment, in float64 and float32,
   each with its max pose error against a tight reference (split m = 128,
   first members of the batch).
2. Scaling in samples (``scripts/benchmark_scaling.py``): one problem, m from
   8 to 1024, the fitted exponent of run time against the number of nodes.
3. Accuracy against time: se3jax at several m against the paper's approach,
   a collocation BVP on the Euler–Lagrange equations (scipy ``solve_bvp``, at
   several tolerances), per problem on the same problem set; a PNG plot.
4. Klein (decoupled, the default, and coupled Newton) and a coupled ``LeftInvariant``
   metric at the default m.
6. Memory of a batch of 1024 (n = 5, default m): XLA's buffers and the
   process's peak resident set.
7. Solvers on one problem: banded Gauss–Newton against the dense jaxopt
   Levenberg–Marquardt (float64 and float32, m = 4 and 16), Newton and
   L-BFGS.

Compile time (``jit(...).lower(...).compile()``) is reported apart from run
time; each run time is the median of several calls after a warm-up, and every
ratio is computed from runs in the same process.
"""

from __future__ import annotations

import argparse
import functools
import os
import resource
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
from helpers import random_keyframes  # noqa: E402
from reference import (  # noqa: E402
    RotationReference,
    so3_angle,
    translation_reference,
)

import se3jax as sj  # noqa: E402

EVALS = 100  # pose evaluations per problem
ERR_MEMBERS = 4  # batch members checked against the reference
METRIC_REF_ITERS = 500  # iteration cap of the m = 32 references in case 4


@functools.cache
def keyframe_batch(B, n, dtype=np.float64, seed=0):
    sets = [random_keyframes(seed + i, n=n) for i in range(B)]
    kf = jax.tree.map(lambda *xs: jnp.stack(xs), *sets)
    return jax.tree.map(lambda x: x.astype(dtype), kf), sets


def pose_error(Ta, Tb):
    """Max over samples of rotation angle + position distance (radians + units)."""
    Ta, Tb = np.asarray(Ta, np.float64), np.asarray(Tb, np.float64)
    ang = so3_angle(Ta[..., :3, :3], Tb[..., :3, :3])
    pos = np.linalg.norm(Ta[..., :3, 3] - Tb[..., :3, 3], axis=-1)
    return float(np.max(ang + pos))


def sample_times(kf):
    return jnp.linspace(kf.times[0], kf.times[-1], EVALS)


def expmap_fn(kf):
    # chart="local": random sets rotate beyond π from their first keyframe.
    return sj.expmap_spline(kf, chart="local").pose(sample_times(kf)), jnp.asarray(True)


def min_accel_fn(
    scheme="hermite",
    m=None,
    solver=None,
    metric=None,
    certify=False,
    max_iters=None,
    decouple=None,
):
    def fn(kf):
        tr = sj.min_accel(
            kf,
            sj.ParkBrockett() if metric is None else metric,
            scheme=scheme,
            samples_per_segment=m,
            solver=solver,
            certify=certify,
            max_iters=max_iters,
            decouple=decouple,
        )
        out = tr.pose(sample_times(kf)), tr.info["converged"]
        # The certificate as an output: a program that drops it lets XLA
        # eliminate the Hessian and times certify=False instead.
        return (*out, tr.info["is_minimum"]) if certify else out

    return fn


def measure(fn, kf, repeats, once_if_failed=False):
    """(compile s, run s, outputs) of ``jit(vmap(fn))`` on the batch ``kf``.

    ``once_if_failed``: time a batch that did not converge once, not
    ``repeats`` times (it runs to its iteration cap).
    """
    vf = jax.vmap(fn)
    t = time.perf_counter()
    c = jax.jit(vf, compiler_options=sj.compiler_options()).lower(kf).compile()
    compile_s = time.perf_counter() - t
    out = jax.block_until_ready(c(kf))  # warm-up
    if once_if_failed and not np.all(np.asarray(out[1])):
        repeats = 1
    return compile_s, median_time(lambda: c(kf), repeats), out, c


_REFS = {}
_REF_FN = jax.jit(lambda k: min_accel_fn("hermite", REF_M)(k))
SOLVERS = ("gauss-newton", "newton", "lbfgs", "jaxopt-lm")
REF_M = 128  # samples per segment of the tight reference (the split solve)


def reference_poses(sets):
    """Poses of a tight reference at each set's ``sample_times``: the split solve at m = 128.

    Its position is exact and its rotation fourth order (about 1e-8 at
    m = 128 on these sets, from the m = 32 and 64 errors); solve_bvp itself
    is not used as the reference because on some random sets its mesh grows
    until the factorisation runs out of memory.
    """
    out = []
    for k in sets:
        key = (np.asarray(k.poses).tobytes(), np.asarray(k.times).tobytes())
        if key not in _REFS:
            P, ok = _REF_FN(jax.tree.map(lambda x: jnp.asarray(x, np.float64), k))
            assert bool(ok), "reference solve did not converge"
            _REFS[key] = np.asarray(P)
        out.append(_REFS[key])
    return np.stack(out)


def row(label, fn, B, n, dtype, repeats, once_if_failed=False, **extra):
    kf, sets = keyframe_batch(B, n, dtype, seed=100 * n)
    sets = sets[:ERR_MEMBERS] if B >= ERR_MEMBERS else sets
    reps = repeats if B < 1024 else max(2, repeats // 2)
    c_s, r_s, out, _ = measure(fn, kf, reps, once_if_failed)
    ref = reference_poses(sets)
    P = np.asarray(out[0])
    # A solver that diverged to NaN (reported converged = False) has no error.
    err = max(
        pose_error(P[i], ref[i]) if np.all(np.isfinite(P[i])) else np.inf
        for i in range(len(sets))
    )
    r = dict(
        label=label,
        B=B,
        n=n,
        dtype=np.dtype(dtype).name,
        compile_s=c_s,
        run_s=r_s,
        per_s=B / r_s,
        err=err,
        converged=bool(np.all(np.asarray(out[1]))),
        **extra,
    )
    print(
        f"{label:28s} {r['dtype']} B={B:5d} n={n} compile {c_s:6.1f} s run "
        f"{1e3 * r_s:9.2f} ms {r['per_s']:9.1f}/s err {err:.2e} conv {r['converged']}",
        flush=True,
    )
    return r


def case_throughput(quick, repeats):
    """Rows of the throughput tables.

    The full grid of the issue (3 batch sizes × 3 keyframe counts × 3 m × 2
    schemes × 4 solvers × 2 dtypes) is ~400 compilations of 10–30 s each on
    two cores; the grid here varies one factor at a time around n = 5.
    """
    Bs = (1, 8) if quick else (1, 64, 1024)
    ns = (3,) if quick else (3, 5, 9)
    rows = []
    for B in Bs:
        for n in ns:
            e = row("expmap_spline", expmap_fn, B, n, np.float64, repeats)
            g = row(
                "min_accel GN hermite m=4", min_accel_fn(), B, n, np.float64, repeats
            )
            g["vs_expmap"] = g["run_s"] / e["run_s"]
            rows += [e, g]
    B, n = (8, 3) if quick else (64, 5)
    e = row("expmap_spline", expmap_fn, B, n, np.float32, repeats)
    g = row("min_accel GN hermite m=4", min_accel_fn(), B, n, np.float32, repeats)
    g["vs_expmap"] = g["run_s"] / e["run_s"]
    rows += [e, g]
    # Samples per segment and scheme, at n = 5 and a batch of 64.
    ms = {"hermite": (8,) if quick else (8, 16), "fd": (16,) if quick else (16, 32, 64)}
    for scheme, mlist in ms.items():
        for m in mlist:
            label = f"min_accel GN {scheme} m={m}"
            rows.append(row(label, min_accel_fn(scheme, m), B, n, np.float64, repeats))
    return rows


def case_solvers(quick, repeats):
    """Rows of the solver table: each solver on one problem (B = 1, n = 5).

    Banded Gauss–Newton against the dense jaxopt LM (the goal of issue 6) in
    float64 and float32 at m = 4 and 16; Newton and L-BFGS in float64.
    """
    ms = (4,) if quick else (4, 16)
    configs = [(np.float64, m, s) for m in ms for s in SOLVERS]
    configs += [(np.float32, m, s) for m in ms for s in ("gauss-newton", "jaxopt-lm")]
    rows = []
    for dtype, m, solver in configs:
        rows.append(
            row(
                f"min_accel {solver} hermite m={m}",
                min_accel_fn("hermite", m, solver),
                1,
                3 if quick else 5,
                dtype,
                repeats,
                once_if_failed=True,
                solver=solver,
                m=m,
            )
        )
    return rows


def fmt_rows(rows, extra=()):
    head = "| case | dtype | B | n | compile (s) | run (ms) | problems/s | max pose error | converged |"
    lines = [head + "".join(f" {e} |" for e in extra), "|---" * (9 + len(extra)) + "|"]
    for r in rows:
        lines.append(
            f"| {r['label']} | {r['dtype']} | {r['B']} | {r['n']} | {r['compile_s']:.1f} | "
            f"{1e3 * r['run_s']:.2f} | {r['per_s']:.1f} | {r['err']:.1e} | {r['converged']} |"
            + "".join(f" {r.get(e, float('nan')):.1f} |" for e in extra)
        )
    return lines


def bvp_solve(k, tol):
    """The paper's approach for one problem: a collocation BVP on the rotational
    Euler–Lagrange equations (ω⃛ = ω × ω̈ in body coordinates, one system over
    all segments with continuity of ω, ω̇), plus the clamped cubic spline that
    is the exact translational optimum under Park–Brockett."""
    P = np.asarray(k.poses)
    rot = RotationReference(
        P[:, :3, :3],
        np.asarray(k.times),
        np.asarray(k.twist_start)[:3],
        np.asarray(k.twist_end)[:3],
        tol=tol,
        nodes=11,
    )
    tra = translation_reference(P, k.times, k.twist_start[3:], k.twist_end[3:])
    return rot, tra


def bvp_poses(rot, tra, ts):
    T = np.zeros((len(ts), 4, 4))
    T[:, :3, :3] = rot.rotation(ts)
    T[:, :3, 3] = tra(ts)
    T[:, 3, 3] = 1
    return T


def case_accuracy(quick, repeats, png):
    n, B = 4, (4 if quick else 64)
    kf, sets = keyframe_batch(B, n, seed=7)
    refs = reference_poses(sets)
    pts = []
    for name, scheme, decouple, ms in (
        ("split", "hermite", True, (2, 4) if quick else (2, 4, 8, 16, 32, 64)),
        ("hermite", "hermite", False, (4,) if quick else (4, 8, 16, 32)),
        ("split-quintic", "quintic", True, (1,) if quick else (1, 2, 4, 8)),
        ("quintic", "quintic", False, (2,) if quick else (1, 2, 4, 8, 16)),
        ("fd", "fd", False, (8,) if quick else (8, 16, 32, 64)),
    ):
        for m in ms:
            c_s, r_s, out, _ = measure(
                min_accel_fn(scheme, m, decouple=decouple), kf, repeats
            )
            P = np.asarray(out[0])
            err = max(pose_error(P[i], refs[i]) for i in range(B))
            pts.append((f"se3jax {name} m={m}", r_s / B, err, c_s))
            print(pts[-1], flush=True)
    for tol in (1e-2, 1e-3) if quick else (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-8):
        ts_, errs = [], []
        for i, k in enumerate(sets[: 4 if quick else 16]):
            t = time.perf_counter()
            rot, tra = bvp_solve(k, tol)
            ts_.append(time.perf_counter() - t)
            errs.append(
                pose_error(bvp_poses(rot, tra, np.asarray(sample_times(k))), refs[i])
            )
        pts.append((f"solve_bvp tol={tol:g}", float(np.median(ts_)), max(errs), 0.0))
        print(pts[-1], flush=True)
    if png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for prefix, mk in (
            ("se3jax split m", "D-"),
            ("se3jax split-quintic", "P-"),
            ("se3jax hermite", "o-"),
            ("se3jax quintic", "v-"),
            ("se3jax fd", "s-"),
            ("solve_bvp", "^-"),
        ):
            sub = [p for p in pts if p[0].startswith(prefix)]
            ax.loglog([p[1] for p in sub], [p[2] for p in sub], mk, label=prefix)
        ax.set_xlabel("time per problem (s)")
        ax.set_ylabel("max pose error (rad + length)")
        ax.set_title(f"accuracy against time, n = {n}, batch of {B} (se3jax)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(png, dpi=120)
    return pts


def time_to(pts, prefix, target):
    ok = [p[1] for p in pts if p[0].startswith(prefix) and p[2] <= target]
    return min(ok) if ok else float("nan")


def coupled_metric():
    """A fixed SPD W with rotation–translation coupling (condition number ~10)."""
    rng = np.random.default_rng(5)
    A = rng.normal(size=(6, 6))
    Q, _ = np.linalg.qr(A)
    return sj.LeftInvariant(Q @ np.diag([1.0, 2.0, 3.0, 4.0, 6.0, 10.0]) @ Q.T)


def case_metrics(quick, repeats):
    rows = []
    n = 3 if quick else 5
    for label, metric, solver, cap, decouple in (
        ("Klein, decoupled (default)", sj.Klein(), None, None, None),
        ("Klein, coupled newton", sj.Klein(), "newton", None, False),
        (
            "coupled LeftInvariant, gauss-newton",
            coupled_metric(),
            "gauss-newton",
            None,
            None,
        ),
        (
            "coupled LeftInvariant, gauss-newton, max_iters 200",
            coupled_metric(),
            "gauss-newton",
            200,
            None,
        ),
        ("ParkBrockett, gauss-newton", sj.ParkBrockett(), "gauss-newton", None, None),
    ):
        fn = min_accel_fn(
            metric=metric, solver=solver, max_iters=cap, decouple=decouple
        )
        # The coupled W is Gauss–Newton's slow (large-residual) case: the
        # reference gets iterations enough to converge.
        fine = min_accel_fn(
            m=32,
            metric=metric,
            solver=solver,
            max_iters=METRIC_REF_ITERS,
            decouple=decouple,
        )
        for B in (1, 8) if quick else (1, 64):
            kf, _ = keyframe_batch(B, n, seed=500)
            c_s, r_s, out, _ = measure(fn, kf, repeats)
            k = min(B, ERR_MEMBERS)
            sub = jax.tree.map(lambda x, k=k: x[:k], kf)
            ref, ref_ok = jax.jit(jax.vmap(fine))(sub)
            ref = np.asarray(ref)
            if not np.all(np.asarray(ref_ok)):
                print(f"warning: {label}: the m = 32 reference did not converge")
            err = max(
                pose_error(np.asarray(out[0])[i], ref[i]) for i in range(ref.shape[0])
            )
            rows.append(
                dict(
                    label=label,
                    dtype="float64",
                    B=B,
                    n=n,
                    compile_s=c_s,
                    run_s=r_s,
                    per_s=B / r_s,
                    err=err,
                    converged=f"{int(np.sum(np.asarray(out[1])))}/{B}",
                )
            )
            print(rows[-1], flush=True)
    return rows


def peak_rss_mib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def case_memory(quick):
    """certify=True (the default) then certify=False, in one process."""
    B = 64 if quick else 1024
    kf, _ = keyframe_batch(B, 5, seed=900)
    rows = []
    for certify in (True, False):
        rss0 = peak_rss_mib()
        c_s, r_s, out, c = measure(min_accel_fn(certify=certify), kf, 2)
        ma = c.memory_analysis()
        rows.append(
            dict(
                B=B,
                certify=certify,
                compile_s=c_s,
                run_s=r_s,
                temp=ma.temp_size_in_bytes,
                args=ma.argument_size_in_bytes,
                outs=ma.output_size_in_bytes,
                rss0=rss0,
                rss1=peak_rss_mib(),
                converged=float(np.mean(np.asarray(out[1]))),
                minimum=float(np.mean(np.asarray(out[2]))) if certify else None,
            )
        )
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="BENCHMARKS.md")
    ap.add_argument("--cases", default="1,2,3,4,6,7")
    ap.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test")
    ap.add_argument("--png", default="scripts/accuracy_vs_time.png")
    args = ap.parse_args(argv)
    cases = {int(c) for c in args.cases.split(",")}
    repeats = 2 if args.quick else 5
    cmd = f"`python scripts/benchmark.py --cases {args.cases}`"
    head = f"Machine: {machine()}.\nCommand: {cmd}."
    out = {}

    def write(title, lines):
        text = head + "\n\n" + "\n".join(lines) + "\n"
        print(text, flush=True)
        if not args.quick:
            write_section(args.out, title, text)

    if 6 in cases:  # first: the process's peak RSS is then this case's
        rows6 = out["memory"] = case_memory(args.quick)
        B6 = rows6[0]["B"]
        lines6 = [
            f"`jax.jit(jax.vmap(min_accel))` over B = {B6} spatial problems "
            "(n = 5, hermite m = 4, Gauss–Newton, float64, 100 poses sampled per "
            "problem), with the certificate (`certify=True`, the default: the "
            "inertia of the exact Hessian at the solution, `info['is_minimum']` "
            "an output of the program) and without, in that order, one process:",
            "",
            "| certify | compile (s) | run (s) | XLA temporaries (MiB) | arguments (MiB) | "
            "outputs (MiB) | process peak RSS before / after (MiB) | converged | "
            "certified minima |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in rows6:
            cert = "—" if r["minimum"] is None else f"{100 * r['minimum']:.1f}%"
            lines6.append(
                f"| {r['certify']} | {r['compile_s']:.1f} | {r['run_s']:.2f} | "
                f"{r['temp'] / 2**20:.1f} | {r['args'] / 2**20:.2f} | "
                f"{r['outs'] / 2**20:.2f} | {r['rss0']:.0f} / {r['rss1']:.0f} | "
                f"{100 * r['converged']:.1f}% | {cert} |"
            )
        t, f = rows6
        lines6 += [
            "",
            f"The certificate costs {t['compile_s'] / f['compile_s']:.1f}× the compile "
            f"time and {t['run_s'] / f['run_s']:.1f}× the run time of the solve without "
            "it (the exact Hessian of every element, forward-over-reverse at each "
            "quadrature point, and one banded LDLᵀ). The peak RSS is the process's "
            "high-water mark, so the second row's is not its own.",
        ]
        write("Memory: a batch of 1024", lines6)
    if 1 in cases:
        rows = out["throughput"] = case_throughput(args.quick, repeats)
        lines = [
            "Random spatial keyframe sets (end twists, fixed seeds), Park–Brockett, "
            f"certify=False, {EVALS} pose evaluations per problem included. Max pose "
            "error (rotation angle + position distance over the 100 samples) against the "
            f"tight reference (split m = {REF_M}) for the first "
            f"{ERR_MEMBERS} members; for `expmap_spline` it is the distance of the "
            "spline from the optimum, not an error of its own.",
            "",
            *fmt_rows(rows, extra=("vs_expmap",)),
            "",
            "`vs_expmap`: run time of min_accel over that of expmap_spline on the same "
            "batch (goal ≤ 20).",
        ]
        write("Throughput", lines)
    if 7 in cases:
        solver_rows = out["solvers"] = case_solvers(args.quick, repeats)
        lines = [
            "Each solver on one problem (B = 1, n = 5, end twists), hermite, "
            f"Park–Brockett, certify=False, {EVALS} pose evaluations included; "
            'max pose error against the tight reference as in "Throughput". '
            "`jaxopt-lm` is jaxopt's Levenberg–Marquardt on the same residual with "
            "the dense Jacobian (forward mode) and a dense Cholesky solve, "
            "stopped by the banded solvers' test (the Gauss–Newton decrement, from "
            "its dense JᵀJ). A configuration that "
            "did not converge is timed once (it ran to the iteration cap, 200, or to a NaN).",
            "",
            *fmt_rows(solver_rows),
            "",
        ]
        for dt in sorted({r["dtype"] for r in solver_rows}):
            for m in sorted({r["m"] for r in solver_rows}):
                sub = {
                    r["solver"]: r
                    for r in solver_rows
                    if r["m"] == m and r["dtype"] == dt
                }
                if not {"gauss-newton", "jaxopt-lm"} <= set(sub):
                    continue
                gn = sub["gauss-newton"]["run_s"]
                lm = sub["jaxopt-lm"]
                if lm["converged"]:
                    text = (
                        f"- {dt} m = {m}: jaxopt-lm / gauss-newton time "
                        f"{lm['run_s'] / gn:.1f}×" + (" (goal ≥ 10)" if m == 16 else "")
                    )
                else:  # no time ratio against a solve that failed
                    text = (
                        f"- {dt} m = {m}: jaxopt-lm did not converge (one call "
                        f"{lm['run_s']:.1f} s); gauss-newton {1e3 * gn:.1f} ms, "
                        f"converged {sub['gauss-newton']['converged']}"
                    )
                for other in ("newton", "lbfgs"):
                    if other in sub and sub[other]["converged"]:
                        text += (
                            f", {other} / gauss-newton {sub[other]['run_s'] / gn:.1f}×"
                        )
                    elif other in sub:
                        text += f", {other} did not converge"
                lines.append(text + ".")
        write("Solvers on one problem", lines)
    if 2 in cases:
        import benchmark_scaling

        ms = (8, 16) if args.quick else (8, 16, 32, 64, 128, 256, 512, 1024)
        srows = benchmark_scaling.run(ms=ms)
        lines = [
            "One spatial problem (n = 4, end twists), Park–Brockett, Gauss–Newton, "
            "float64.",
            "",
            "| scheme | m | nodes | compile (s) | run (ms) | GN iterations | converged |",
            "|---|---|---|---|---|---|---|",
        ]
        for s_, m, nodes, c_, r_, it, ok in srows:
            lines.append(
                f"| {s_} | {m} | {nodes} | {c_:.1f} | {1e3 * r_:.1f} | {it} | {ok} |"
            )
        lines.append("")
        for scheme in ("hermite", "fd"):
            sub = [r for r in srows if r[0] == scheme]
            for lo in (sub[0][1], 64):
                part = [r for r in sub if r[1] >= lo]
                if len(part) < 2:
                    continue
                slope = np.polyfit(
                    np.log([r[2] for r in part]), np.log([r[4] for r in part]), 1
                )[0]
                lines.append(f"- {scheme}, m ≥ {lo}: time ∝ nodes^{slope:.2f}.")
        write("Scaling in samples", lines)
    if 3 in cases:
        pts = case_accuracy(args.quick, repeats, None if args.quick else args.png)
        lines = [
            "The same 64 random spatial problems (n = 4, end twists), Park–Brockett. "
            "se3jax: one `jit(vmap(min_accel))` call over the 64, Gauss–Newton, time "
            "per problem = batch time / 64; split: the default (exact clamped-spline "
            "position, SO(3) Hermite rotation), split-quintic: the same with SO(3) quintic "
            "elements, hermite, quintic and fd: the coupled SE(3) problem "
            "(`decouple=False`). solve_bvp: the paper's approach, a "
            "collocation BVP on the rotational Euler–Lagrange equation for all segments "
            "at once (with the exact translational optimum, a cubic spline, added for "
            "free), one problem at a time, median over 16 problems (a failed solve, mesh "
            "exhausted, counts its time and no error). Error: max pose error against the "
            f"tight reference (split m = {REF_M}), worst problem. Plot: "
            f"`{args.png}`.",
            "",
            "| method | time per problem (ms) | max pose error | compile (s) |",
            "|---|---|---|---|",
        ]
        for name, t, e, c_ in pts:
            lines.append(f"| {name} | {1e3 * t:.3f} | {e:.1e} | {c_:.1f} |")
        lines.append("")
        for target in (1e-3, 1e-4, 1e-5, 1e-6):
            a = min(
                time_to(pts, f"se3jax {name}", target)
                for name in ("split m", "split-quintic", "hermite", "quintic", "fd")
            )
            b = time_to(pts, "solve_bvp", target)
            lines.append(
                f"- to reach {target:g}: se3jax {1e3 * a:.3f} ms, solve_bvp "
                f"{1e3 * b:.3f} ms per problem: {b / a:.2g}× the throughput."
            )

        def ms(t):
            return "not reached" if np.isnan(t) else f"{1e3 * t:.3f} ms"

        for target in (1e-4, 1e-6):
            for label, q_, c_ in (
                ("split", "split-quintic", "split m"),
                ("coupled", "quintic", "hermite"),
            ):
                q, c = (time_to(pts, f"se3jax {n_}", target) for n_ in (q_, c_))
                lines.append(
                    f"- {label}, to reach {target:g}: quintic {ms(q)}, hermite "
                    f"{ms(c)} per problem."
                )
        write("Accuracy against time: se3jax and solve_bvp", lines)
    if 4 in cases:
        rows = case_metrics(args.quick, repeats)
        lines = [
            "Spatial problems (n = 5, end twists), hermite m = 4, float64. Error: max "
            f"pose error against the same solver at m = 32 (first {ERR_MEMBERS} "
            f"members; iteration cap {METRIC_REF_ITERS}). Converged: members that "
            "passed the stopping test within the iteration cap (default 50).",
            "",
            *fmt_rows(rows),
        ]
        write("Metrics: Klein and a coupled left-invariant W", lines)
    return out


if __name__ == "__main__":
    main()
