"""First-call latency: what a user waits for before the first answer.

Usage: python scripts/benchmark_latency.py [--out BENCHMARKS.md] [--only NAME,...]
       [--label LABEL] [--root CHECKOUT] [--repeat N] [--append] [--ir]
       [--hot B [--hot-reps R]] [--store FILE] [--print]

Each program runs in a fresh Python process with JAX's persistent compilation
cache off and float64 on. The latency is the first call (trace, lowering, XLA
compile and one run) minus the second call (one run), so what is left is what
the compiler costs. Programs, on random spatial keyframe sets (n = 5, end
twists): ``sj.min_accel(kf)`` with its defaults, Klein (Newton), ``jax.grad``
of a loss through ``min_accel``, ``jax.jit(jax.vmap(sj.min_accel))`` at
B = 64, ``sj.expmap_spline`` in both charts, and ``se3jax demo`` (two whole
processes on an empty persistent cache: the first run and the second). The
section gets one column per ``--label`` (what is not measured again is kept:
other labels and a label's other programs, so a before/after pair measured
in one sitting sits side by side). With ``--ir`` each program also runs once more
with XLA's dumps on, and the lines of unoptimised LLVM IR it generated are
counted: a measure of the machine code XLA compiles that, unlike the
latency, does not depend on the machine's load. With ``--hot B`` the label
also gets the hot path's run time: ``jit(vmap(min_accel))`` on a batch of B,
called again and again once compiled, with its iteration counts and answers
(which compile-time work must leave unchanged).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))

TITLE = "First-call latency"

# name -> (description, budget in s, the call, timed twice), in a child where
# `kf` is one set, `kfb` a batch of 64, `ts` 100 sample times.
PROGRAMS = {
    "min_accel": ("`sj.min_accel(kf)`, defaults", 5.0, "sj.min_accel(kf).pose(ts)"),
    "vmap64": (
        "`jit(vmap(min_accel))`, B = 64",
        8.0,
        "VMAP(kfb)",
    ),
    "vmap64_opts": (
        "the same, `jit(..., compiler_options=sj.compiler_options())`",
        8.0,
        "VMAP_OPTS(kfb)",
    ),
    "klein": (
        "`sj.min_accel(kf, sj.Klein())`",
        10.0,
        "sj.min_accel(kf, sj.Klein()).pose(ts)",
    ),
    "grad": ("`jax.grad` of a loss through `min_accel`", 15.0, "GRAD(kf.poses)"),
    "grad_opts": (
        "the same, `jit(..., compiler_options=sj.compiler_options())`",
        15.0,
        "GRAD_OPTS(kf.poses)",
    ),
    "expmap": (
        "`sj.expmap_spline(kf, chart='local')` (min_accel's warm start)",
        1.5,
        "sj.expmap_spline(kf, chart='local').pose(ts)",
    ),
    "expmap_global": (
        "`sj.expmap_spline(kf)`, default (global) chart",
        1.5,
        "sj.expmap_spline(kf).pose(ts)",
    ),
    # Not a call: the command line's own process, run twice on an empty
    # persistent cache (latency column: the first run; run column: the second).
    "demo": (
        "`se3jax demo`, whole process: first run (empty cache) / second run",
        (30.0, 10.0),
        None,
    ),
}

# (Earlier checkouts kept the command line in se3jax._cli.)
DEMO = (
    "import os, sys\n"
    "import se3jax\n"
    "if os.path.isdir(os.path.join(os.path.dirname(se3jax.__file__), 'cli')):\n"
    "    from se3jax.cli import main\n"
    "else:\n"
    "    from se3jax._cli import main\n"
    "sys.exit(main(['demo', '--output', 'figure1.png']))"
)

# Every child: no persistent cache, float64, the tests' keyframe generator.
PREAMBLE = r"""
import os, sys, time, statistics
os.environ["JAX_ENABLE_COMPILATION_CACHE"] = "false"
sys.path.insert(0, {tests!r})
import jax
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_enable_compilation_cache", False)
import jax.numpy as jnp
import se3jax as sj
from helpers import random_keyframes
"""

CHILD = (
    PREAMBLE
    + r"""
kf = random_keyframes(0, n=5)
kfb = jax.tree.map(lambda *xs: jnp.stack(xs), *[random_keyframes(i, n=5) for i in range(64)])
ts = jnp.linspace(kf.times[0], kf.times[-1], 100)
jax.block_until_ready(kf.poses)
VMAP = jax.jit(jax.vmap(lambda k: sj.min_accel(k).pose(ts)))
OPTS = sj.compiler_options()
VMAP_OPTS = jax.jit(jax.vmap(lambda k: sj.min_accel(k).pose(ts)), compiler_options=OPTS)
def loss(p):
    k = sj.Keyframes(p, kf.times, kf.twist_start, kf.twist_end)
    return jnp.sum(sj.min_accel(k).pose(ts)[..., :3, 3] ** 2)
GRAD = jax.jit(jax.grad(loss))
GRAD_OPTS = jax.jit(jax.grad(loss), compiler_options=OPTS)
def jerk_loss(p):  # benchmark_minjerk.py's programs
    k = sj.Keyframes(p, kf.times, kf.twist_start, kf.twist_end)
    return jnp.sum(sj.min_jerk(k).pose(ts)[..., :3, 3] ** 2)
JERK_GRAD_OPTS = jax.jit(jax.grad(jerk_loss), compiler_options=OPTS)
JERK_VMAP_OPTS = jax.jit(jax.vmap(lambda k: sj.min_jerk(k).pose(ts)), compiler_options=OPTS)
def call():
    return {code}
out = []
for _ in range(2):
    t = time.perf_counter()
    jax.block_until_ready(call())
    out.append(time.perf_counter() - t)
print("RESULT", out[0], out[1])
"""
)


# The hot path: a batch solved again and again once compiled (run time, the
# iterations and answers that must not change).
HOT = (
    PREAMBLE
    + r"""
kfb = jax.tree.map(
    lambda *xs: jnp.stack(xs), *[random_keyframes(i, n=5) for i in range({batch})]
)
def one(k):
    t = sj.min_accel(k, samples_per_segment=4, certify=False{kw})
    ts = jnp.linspace(k.times[0], k.times[-1], 100)
    return t.pose(ts), t.info["iterations"], t.info["energy"]
F = jax.jit(jax.vmap(one), compiler_options=sj.compiler_options())
P, it, e = jax.block_until_ready(F(kfb))
times = []
for _ in range({reps}):
    t = time.perf_counter()
    jax.block_until_ready(F(kfb))
    times.append(time.perf_counter() - t)
print("HOT", statistics.median(times), int(it.sum()), int(it.max()),
      repr(float(e.sum())), repr(float(jnp.abs(P).sum())))
"""
)


def hot_path(root: str, batch: int = 64, reps: int = 25, coupled=False) -> dict:
    """Median run time in s of the hot path (``HOT``) in a fresh process, its answers.

    ``coupled``: the solve with ``decouple=False`` (the coupled SE(3) problem
    that Park–Brockett's split replaced as the default).
    """
    code = HOT.format(
        tests=os.path.join(HERE, "..", "tests"),
        batch=batch,
        reps=reps,
        kw=", decouple=False" if coupled else "",
    )
    m = _run(code, root, "HOT", 5, "hot path")
    return {
        "samples": [float(m.group(1))],
        "batch": batch,
        "reps": reps,
        "iterations": int(m.group(2)),
        "max_iterations": int(m.group(3)),
        "energy": float(m.group(4)),
        "poses": float(m.group(5)),
    }


def _child(name: str, root: str, xla_flags: str | None = None):
    return child_times(PROGRAMS[name][2], root, name, xla_flags)


def _run(code: str, root: str, tag: str, n: int, name: str, xla_flags=None):
    """Run ``code`` in a fresh process on ``root``'s se3jax; its line ``tag x1 … xn``."""
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    if xla_flags:
        env["XLA_FLAGS"] = xla_flags
    env["JAX_PLATFORMS"] = env.get("JAX_PLATFORMS", "cpu")
    env["PYTHONPATH"] = root  # the se3jax under test
    p = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=root
    )
    m = re.search(tag + r" (\S+)" * n, p.stdout)
    if p.returncode or m is None:
        raise RuntimeError(f"{name} failed:\n{p.stdout}\n{p.stderr[-3000:]}")
    return m


def child_times(call: str, root: str, name: str = "", xla_flags: str | None = None):
    """``(first, second)`` call times in s of ``call`` in a fresh process (``CHILD``)."""
    code = CHILD.format(tests=os.path.join(HERE, "..", "tests"), code=call)
    m = _run(code, root, "RESULT", 2, name, xla_flags)
    return float(m.group(1)), float(m.group(2))


def run_one(name: str, root: str) -> tuple[float, float]:
    """(first call − second call, second call) in s, in a fresh process.

    For ``demo``: the wall times of two ``se3jax demo`` processes sharing a
    fresh persistent cache (the command line's own, in ``$XDG_CACHE_HOME``).
    """
    if name == "demo":
        return demo_times(root)
    first, second = _child(name, root)
    return first - second, second


def demo_times(root: str) -> tuple[float, float]:
    """Wall times in s of ``se3jax demo`` run twice on an empty cache."""
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, PYTHONPATH=root, XDG_CACHE_HOME=d)
        env.pop("XLA_FLAGS", None)
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
        env["JAX_PLATFORMS"] = env.get("JAX_PLATFORMS", "cpu")
        out = []
        for _ in range(2):
            t = time.perf_counter()
            p = subprocess.run(
                [sys.executable, "-c", DEMO],
                capture_output=True,
                text=True,
                env=env,
                cwd=d,
            )
            out.append(time.perf_counter() - t)
            if p.returncode:
                raise RuntimeError(f"demo failed:\n{p.stdout}\n{p.stderr[-3000:]}")
    return out[0], out[1]


def ir_lines(name: str, root: str) -> int:
    """Lines of unoptimised LLVM IR that XLA generates for the program's first call."""
    with tempfile.TemporaryDirectory() as d:
        _child(name, root, f"--xla_dump_to={d}")
        total = 0
        for f in glob.glob(os.path.join(d, "*.ir-no-opt.ll")):
            with open(f) as fh:
                total += sum(1 for _ in fh)
    return total


def _pool_hot(name: str, old: dict, new: dict) -> None:
    """Check that hot-path samples can be pooled; flag answers that moved."""
    if (old["batch"], old["reps"]) != (new["batch"], new["reps"]):
        raise SystemExit(
            f"{name}: the stored samples have B = {old['batch']}, {old['reps']} calls; "
            f"these B = {new['batch']}, {new['reps']} (use another --label)"
        )
    same = old["iterations"] == new["iterations"] and all(
        abs(old[k] - new[k]) <= 1e-12 * abs(old[k]) for k in ("energy", "poses")
    )
    new["answers_differ"] = old.get("answers_differ", False) or not same


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="BENCHMARKS.md")
    ap.add_argument("--only", default=",".join(PROGRAMS))
    ap.add_argument("--label", default="this commit")
    ap.add_argument("--print", action="store_true", help="print only, write nothing")
    ap.add_argument(
        "--ir", action="store_true", help="also count each program's LLVM IR lines"
    )
    ap.add_argument(
        "--root",
        default=os.path.dirname(HERE),
        help="checkout whose se3jax is measured (default: this one), e.g. a "
        "worktree of an earlier commit for a before/after pair",
    )
    ap.add_argument(
        "--store",
        default=os.path.join(HERE, ".latency.json"),
        help="where the labels measured so far are kept (default: %(default)s)",
    )
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="fresh processes per program (default: 1); the table shows medians",
    )
    ap.add_argument(
        "--append",
        action="store_true",
        help="add the samples to the label's stored ones instead of replacing "
        "them: alternate two --root/--label pairs with it to interleave a "
        "before/after comparison",
    )
    ap.add_argument(
        "--hot",
        type=int,
        default=0,
        metavar="B",
        help="also time the hot path (jit(vmap(min_accel)), certify=False, "
        "n = 5, m = 4) on a batch of B (64 for the issue's figure)",
    )
    ap.add_argument(
        "--hot-reps", type=int, default=25, help="timed hot-path calls (median)"
    )
    ap.add_argument(
        "--hot-coupled",
        action="store_true",
        help="with --hot: also the coupled solve (decouple=False), the like for "
        "like of a checkout from before Park–Brockett's split",
    )
    args = ap.parse_args(argv)
    root = os.path.abspath(args.root)
    results = {}
    # (--only "" measures nothing: the table is written from the stored labels.)
    for name in [n for n in args.only.split(",") if n]:
        samples = [list(run_one(name, root)) for _ in range(args.repeat)]
        results[name] = {
            "samples": samples,
            "ir": ir_lines(name, root) if args.ir and name != "demo" else None,
        }
        lat = statistics.median(x[0] for x in samples)
        run = statistics.median(x[1] for x in samples)
        extra = f"   IR {results[name]['ir']:8d} lines" if args.ir else ""
        print(
            f"{name:10s} latency {lat:7.2f} s   run {run * 1e3:8.1f} ms{extra}",
            flush=True,
        )
    for key, coupled in (("hot", False), ("hot_coupled", True)):
        if not args.hot or (coupled and not args.hot_coupled):
            continue
        results[key] = h = hot_path(root, args.hot, args.hot_reps, coupled)
        print(
            f"{key:11s} run {h['samples'][0] * 1e3:8.1f} ms   iterations "
            f"{h['iterations']} (max {h['max_iterations']})   energy {h['energy']!r}",
            flush=True,
        )
    if args.print:
        return
    store = args.store
    try:
        with open(store) as f:
            table = json.load(f)
    except (OSError, ValueError):
        table = {}
    entry = table.setdefault(args.label, {}) if results else None
    for name, r in results.items():
        old = entry.get(name)
        if args.append and old:
            if name.startswith("hot"):
                _pool_hot(name, old, r)
            r["samples"] = old["samples"] + r["samples"]
            if "ir" in r:
                r["ir"] = r["ir"] if r["ir"] is not None else old.get("ir")
        entry[name] = r
    with open(store, "w") as f:
        json.dump(table, f, indent=1)
    sys.path.insert(0, HERE)
    from _bench_md import machine, write_section

    labels = list(table)

    def columns(lab):
        with_ir = any(r.get("ir") is not None for r in table[lab].values())
        return "latency / run" + (" / IR lines" if with_ir else "")

    head = "| program | budget | " + " | ".join(
        f"{lab}: {columns(lab)}" for lab in labels
    )
    lines = [head + " |", "|---|---|" + "---|" * len(labels)]
    for name, (desc, budget, _) in PROGRAMS.items():
        cells = []
        for lab in labels:
            r = table[lab].get(name)
            if r is None:
                cells.append("–")
                continue
            lat = statistics.median(x[0] for x in r["samples"])
            run = statistics.median(x[1] for x in r["samples"])
            if name == "demo":
                cell = f"{lat:.1f} s / {run:.1f} s"
            else:
                cell = f"{lat:.1f} s / {run * 1e3:.1f} ms"
            if len(r["samples"]) > 1:
                cell += f" (n = {len(r['samples'])})"
            if r.get("ir") is not None:
                cell += f" / {r['ir'] / 1000:.0f}k"
            cells.append(cell)
        limit = " / ".join(
            f"{b:g}" for b in (budget if isinstance(budget, tuple) else (budget,))
        )
        lines.append(f"| {desc} | ≤ {limit} s | " + " | ".join(cells) + " |")
    body = (
        f"Machine: {machine()}.\n\nCommand: `python scripts/benchmark_latency.py "
        "--label LABEL [--repeat N] [--append] [--ir] [--hot B [--hot-coupled]]`, "
        "one fresh process per "
        "sample, no persistent cache; the median of n samples (n = 1 where not "
        "shown). Latency = first call − second call. IR lines: unoptimised LLVM "
        "IR that XLA generated for the first call (a second process with XLA's "
        "dumps on), independent of the machine's load; a program compiled with "
        "`sj.compiler_options()` (XLA's classic CPU emitter) emits more IR and "
        "compiles it faster, so compare IR within a row. Labels measured in one "
        "sitting, their samples interleaved with `--append` (`--root` a "
        "worktree for an earlier commit).\n\n" + "\n".join(lines)
    )
    hot = [
        (lab, call, table[lab][key])
        for lab in labels
        for key, call in (("hot", "default"), ("hot_coupled", "`decouple=False`"))
        if key in table[lab]
    ]
    if hot:
        body += (
            "\n\nHot path (`--hot B`): `jax.jit(jax.vmap(f), "
            "compiler_options=sj.compiler_options())` with f the solve "
            "`sj.min_accel(k, samples_per_segment=4, certify=False)` (and with "
            "`decouple=False`, the coupled SE(3) solve) and 100 poses, on B "
            "random sets (n = 5, end twists), in a fresh process: the median "
            "of the timed calls after the first (the median over processes "
            "where n > 1), the Gauss–Newton iterations summed over the batch "
            "and their largest, and the sums of the energies and of the "
            "sampled poses' absolute entries (the answers; flagged where "
            "they differ between a label's processes).\n\n"
            "| label | solve | B / calls | run (ms) | iterations (total / max) "
            "| Σ energy | Σ abs(poses) |\n|---|---|---|---|---|---|---|\n"
            + "\n".join(
                f"| {lab} | {call} | {h['batch']} / {h['reps']} | "
                f"{statistics.median(h['samples']) * 1e3:.1f}"
                + (f" (n = {len(h['samples'])})" if len(h["samples"]) > 1 else "")
                + f" | {h['iterations']} / {h['max_iterations']} | "
                f"{h['energy']:.10g} | {h['poses']:.10g}"
                + (
                    " (answers differ between processes)"
                    if h.get("answers_differ")
                    else ""
                )
                + " |"
                for lab, call, h in hot
            )
        )
    write_section(args.out, TITLE, body)


if __name__ == "__main__":
    main()
