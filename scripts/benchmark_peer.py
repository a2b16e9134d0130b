"""Peers: optimistix Gauss–Newton and Levenberg–Marquardt on se3jax's residual.

Usage: python scripts/benchmark_peer.py [--out BENCHMARKS.md] [--quick] [--print]

The default min_accel problem (hermite, Park–Brockett, m = 4, n = 5 random
spatial keyframes with end twists, float64), posed for optimistix as
``solver="jaxopt-lm"`` poses it for jaxopt (``se3jax/_solver/external.py``): a flat
vector of the free variables in tangent coordinates around the same warm
start, the residual the concatenation of the hermite element residuals. For
se3jax's banded Gauss–Newton (``sj.min_accel``), ``optimistix.GaussNewton``,
``optimistix.LevenbergMarquardt`` (both with their default dense linear
solves: optimistix does not know the banded structure) and se3jax's
``solver="jaxopt-lm"``, at B = 1 (``jit``) and B = 64 (``jit(vmap)``): compile
time (``jit(...).lower(...).compile()`` with ``sj.compiler_options()`` for
all), median run time, iterations, the converged flag, and the largest node
pose and energy differences from ``sj.min_accel``. All in one process, so the
ratios compare like with like. ``--quick``: B = 1 only, fewer repeats;
``--print``: print the section, write nothing. A full run takes about an
hour on a busy 2-core machine, most of it timing optimistix at B = 64.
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
import optimistix as optx  # noqa: E402
from _bench_md import machine, median_time, write_section  # noqa: E402
from benchmark import keyframe_batch, pose_error  # noqa: E402

import se3jax as sj  # noqa: E402
from se3jax._methods import minaccel as MA  # noqa: E402
from se3jax._methods.hermite import HermiteScheme  # noqa: E402
from se3jax._solver.descent import Problem, energy, windows  # noqa: E402

N_KEYS = 5
M = 4  # hermite's default samples per segment
# optimistix stops when both the step and the change of every residual are
# below atol + rtol·|value| (max norm). 1e-7: on problem 0 both then match
# sj.min_accel to ~1e-9 in the node poses and to rounding in the energy, as
# at 1e-8 and 1e-12; at 1e-8 LevenbergMarquardt spends 23 rejected trials at
# rounding level (34 steps, 11 accepted), at 1e-6 the poses differ by 1e-8.
RTOL = ATOL = 1e-7
MAX_STEPS = 256  # optimistix's default cap


def flat_problem(kf):
    """The flat least-squares problem of ``se3jax._solver.external.solve_external`` for kf.

    Same problem and warm start as ``minaccel._solve_impl`` (exp-map spline,
    local chart, 8 Newton steps); returns ``(residual, z0, to_state, p,
    t_nodes)``, ``residual(z, args)`` in optimistix's signature.
    """
    scheme = HermiteScheme()
    key_idx = np.arange(kf.n) * M
    t_nodes = MA.node_times(kf.times, M)
    nn = scheme.num_nodes(t_nodes)
    state0 = scheme.initial_state(kf, MA.local_chart_spline(kf, 8), t_nodes, key_idx)
    metric = sj.ParkBrockett()
    U = MA.residual_factor(metric.matrix().astype(kf.dtype))
    p = Problem(
        scheme,
        metric,
        scheme.element_lengths(t_nodes, kf),
        scheme.free_mask(kf, nn, key_idx),
        U,
    )
    b = scheme.nvar
    mask = p.mask.reshape(-1)
    # Fixed-size vector of the free variables (the mask is traced): padded
    # slots beyond nfree are residuals of their own, as in solve_external,
    # so the Jacobian keeps full column rank.
    free = jnp.flatnonzero(mask, size=mask.shape[0], fill_value=mask.shape[0])
    valid = jnp.arange(mask.shape[0]) < jnp.sum(mask)
    z0 = jnp.zeros(mask.shape[0], kf.dtype)

    def to_state(z):
        x = jnp.zeros(mask.shape[0] + 1, z.dtype).at[free].set(z)[:-1]
        return scheme.retract(state0, x.reshape(nn, b))

    def residual(z, args=None):
        del args
        local = windows(p, to_state(z))
        r = jax.vmap(lambda loc, h: scheme.element_residual(loc, h, p.metric, p.U))(
            local, p.h
        )
        return jnp.concatenate([r.reshape(-1), jnp.where(valid, 0, z)])

    return residual, z0, to_state, p, t_nodes


def optx_fn(solver):
    def fn(kf):
        residual, z0, to_state, p, t_nodes = flat_problem(kf)
        # throw=False: a member that hits the cap reports it, not an error.
        sol = optx.least_squares(residual, solver, z0, max_steps=MAX_STEPS, throw=False)
        state = to_state(sol.value)
        # A trajectory and its node poses, as for sj.min_accel below.
        tr = p.scheme.trajectory(state, t_nodes, {}, kf)
        # Accepted steps, and all steps (each evaluates residual and Jacobian).
        accepted = sol.state.num_accepted_steps
        conv = sol.result == optx.RESULTS.successful
        return (
            tr.pose(t_nodes),
            energy(p, state),
            accepted,
            sol.stats["num_steps"],
            conv,
        )

    return fn


def se3jax_fn(solver=None):
    def fn(kf):
        tr = sj.min_accel(kf, solver=solver)
        t_nodes = MA.node_times(kf.times, M)
        i = tr.info
        # jaxopt-lm linearises once per iteration; Gauss–Newton counts its own
        # (warm start, rejected trials, polishing step included).
        lins = i.get("evaluations", i["iterations"])
        return tr.pose(t_nodes), i["energy"], i["iterations"], lins, i["converged"]

    return fn


CASES = {
    "se3jax gauss-newton (banded)": se3jax_fn(),
    "optimistix GaussNewton (dense QR)": optx_fn(optx.GaussNewton(RTOL, ATOL)),
    "optimistix LevenbergMarquardt (dense QR)": optx_fn(
        optx.LevenbergMarquardt(RTOL, ATOL)
    ),
    "se3jax jaxopt-lm (dense Cholesky)": se3jax_fn("jaxopt-lm"),
}


def measure(fn, kf, batched, repeats):
    f = jax.vmap(fn) if batched else fn
    t0 = time.perf_counter()
    c = jax.jit(f, compiler_options=sj.compiler_options()).lower(kf).compile()
    tc = time.perf_counter() - t0
    out = jax.block_until_ready(c(kf))  # warm-up
    return tc, median_time(lambda: c(kf), repeats), out


def run_all(sizes, repeats):
    """``{(case, B): (compile s, run s, iterations, linearisations, converged
    fraction, pose diff, energy diff, relative energy diff)}``."""
    res = {}
    for B in sizes:
        kfb = keyframe_batch(B, N_KEYS)[0]
        kf = kfb if B > 1 else jax.tree.map(lambda x: x[0], kfb)
        ref = None
        for name, fn in CASES.items():
            tc, t, (poses, E, it, lins, conv) = measure(fn, kf, B > 1, repeats)
            if ref is None:
                ref = poses, np.asarray(E)  # sj.min_accel comes first
            E = np.asarray(E)
            res[name, B] = (
                tc,
                t,
                int(np.max(it)),
                int(np.max(lins)),
                float(np.mean(np.asarray(conv))),
                pose_error(poses, ref[0]),
                float(np.max(np.abs(E - ref[1]))),
                float(np.max(np.abs(E / ref[1] - 1))),
            )
            print(name, B, res[name, B], flush=True)
    return res


def report(res, head, quick, busy):
    """The BENCHMARKS.md section from run_all's results (kept apart from the
    measurement, so the text can be regenerated from a logged run)."""
    sizes = sorted({B for _, B in res})
    rows = [
        f"| {name} | {B} | {tc:.1f} | {1e3 * t:.2f} | {1e3 * t / B:.2f} | {it} | "
        f"{lins} | {conv:.0%} | {dp:.1e} | {dE:.1e} ({rE:.0e}) |"
        for (name, B), (tc, t, it, lins, conv, dp, dE, rE) in res.items()
    ]
    GN, OGN, OLM, JLM = CASES
    Bmax = sizes[-1]
    kf1 = jax.tree.map(lambda x: x[0], keyframe_batch(1, N_KEYS)[0])
    # The Jacobian's shape, for the reading (abstract evaluation, no compile).
    r_len, z_len = jax.eval_shape(
        lambda k: (lambda f: (f[0](f[1]), f[1]))(flat_problem(k)), kf1
    )

    def ratio(name, B, i):
        return res[name, B][i] / res[GN, B][i]

    def per_problem(name, B):
        return f"{1e3 * res[name, B][1] / B:.0f}"

    def agree(names):
        dp = max(res[k][5] for k in res if k[0] in names)
        return dp, max(res[k][7] for k in res if k[0] in names)

    all_conv = all(res[k][4] == 1 for k in res)
    at1 = (
        f" (at B = 1: {ratio(OGN, 1, 1):.0f}×, {ratio(OLM, 1, 1):.0f}×, "
        f"{ratio(JLM, 1, 1):.0f}×)"
        if Bmax > 1
        else ""
    )
    (dpo, dEo), (dpj, dEj) = agree((OGN, OLM)), agree((JLM,))

    def per_lin(name):  # run time per linearisation of the slowest member
        return res[name, Bmax][1] / res[name, Bmax][3]

    batching = ""
    if Bmax > 1:
        batching = (
            f" Batching pays for se3jax ({per_problem(GN, 1)} → "
            f"{per_problem(GN, Bmax)} ms per problem from B = 1 to {Bmax}, "
            f"rounded) and jaxopt-lm ({per_problem(JLM, 1)} → "
            f"{per_problem(JLM, Bmax)}), not for optimistix (GaussNewton "
            f"{per_problem(OGN, 1)} → {per_problem(OGN, Bmax)}, "
            f"LevenbergMarquardt {per_problem(OLM, 1)} → {per_problem(OLM, Bmax)}): "
            f"its cost per step grows under vmap (GaussNewton: {res[OGN, 1][3]} "
            f"and {res[OGN, Bmax][3]} steps), and the vmapped loop runs every "
            "member until the slowest stops (LevenbergMarquardt: "
            f"{res[OLM, 1][3]} and {res[OLM, Bmax][3]}, rejected trials "
            "included)."
        )
    reading = [
        f"At B = {Bmax} optimistix's GaussNewton takes {ratio(OGN, Bmax, 1):.0f}× "
        f"and its LevenbergMarquardt {ratio(OLM, Bmax, 1):.0f}× the run time of "
        f"se3jax's banded Gauss–Newton, jaxopt-lm {ratio(JLM, Bmax, 1):.0f}×{at1}; "
        f"they compile in {ratio(OGN, Bmax, 0):.1f}×, {ratio(OLM, Bmax, 0):.1f}× "
        f"and {ratio(JLM, Bmax, 0):.1f}× its time.",
        (
            "Every member of every run converged"
            if all_conv
            else "Not every member converged (see the table)"
        )
        + f"; optimistix's optima agree with `sj.min_accel`'s to {dpo:.0e} in the "
        f"node poses and {dEo:.0e} relative in the energy, jaxopt-lm's "
        f"to {dpj:.0e} and {dEj:.0e}"
        + (
            ', all far below the discretisation error at m = 4 ("Solvers on one '
            'problem").'
            if max(dpo, dpj) < 1e-6
            else "."
        ),
        f"Per linearisation (run time over the slowest member's count, "
        f"{res[OGN, Bmax][3]} and {res[OLM, Bmax][3]} against {res[GN, Bmax][3]}) "
        f"optimistix's steps cost {per_lin(OGN) / per_lin(GN):.0f}× and "
        f"{per_lin(OLM) / per_lin(GN):.0f}× se3jax's: each materialises the "
        f"{r_len.shape[0]} × {z_len.shape[0]} Jacobian (the free variables padded "
        "to a fixed size, as in `solve_external`) from `jax.linearize`'s linear "
        "function, lineax applying it to every basis vector, and factorises it by "
        "dense QR (LevenbergMarquardt the damped stack [J; √λ I]), where se3jax "
        "assembles the banded normal equations from closed-form element "
        "Jacobians." + batching,
    ]
    lines = [
        head,
        "Command: `python scripts/benchmark_peer.py"
        + (" --quick" if quick else "")
        + "`.",
        "",
        f"se3jax's default min_accel problem (hermite, Park–Brockett, m = {M}, "
        f"n = {N_KEYS} random spatial keyframes with end twists, float64, "
        "default tolerance) and the same flat residual handed to optimistix "
        f"{optx.__version__} as `solver='jaxopt-lm'` poses it for jaxopt: the "
        "free variables in tangent coordinates around the same warm start, the "
        "residual the concatenation of the element residuals. optimistix runs "
        "with its default dense linear solves (QR; it does not know the banded "
        f"structure), rtol = atol = {RTOL:g} (its Cauchy test on the step and on "
        f"every residual), max_steps {MAX_STEPS}. Compile is "
        "`jit(...).lower(...).compile()` with `sj.compiler_options()` for all; "
        "B = 1 is `jit`, B = 64 `jit(vmap)`; run times are medians after a "
        "warm-up. Iterations are accepted steps (jaxopt-lm: all its updates); "
        "linearisations count every residual-and-Jacobian evaluation (rejected "
        "trials, and for se3jax the warm start and polishing step, included). "
        "Differences are against `sj.min_accel` in the same run, largest over "
        "the batch: node poses (rotation angle + position distance) and energy "
        "(absolute, relative in brackets)."
        + (
            " The machine was busy (load average above its core count): absolute "
            "times are inflated and the ratios noisier than usual."
            if busy
            else ""
        ),
        "",
        "| solver | B | compile (s) | run (ms) | per problem (ms) | iterations "
        "(max) | linearisations (max) | converged | pose diff | energy diff |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        " ".join(reading),
    ]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="BENCHMARKS.md")
    ap.add_argument("--quick", action="store_true", help="B = 1 only, fewer repeats")
    ap.add_argument("--print", action="store_true", help="print only, write nothing")
    a = ap.parse_args(argv)
    head = f"Machine: {machine()}."
    busy = os.getloadavg()[0] > (os.cpu_count() or 1)
    res = run_all((1,) if a.quick else (1, 64), 2 if a.quick else 5)
    body = report(res, head, a.quick, busy)
    print(body)
    if not a.print:
        write_section(
            a.out, "Peers: optimistix Gauss–Newton and Levenberg–Marquardt", body
        )


if __name__ == "__main__":
    main()
