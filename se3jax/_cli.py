"""The ``se3jax`` command line: ``se3jax demo`` and ``se3jax interpolate``.

``interpolate`` reads a batch file of keyframe sets (:mod:`se3jax._io`),
groups the sets by shape — number of keyframes and which end twists are given —
and solves each group with one ``jax.jit(jax.vmap(...))`` (one compilation per
group shape, batches of ``--batch-size`` padded to a fixed size), samples every
trajectory at the requested times and writes NPZ or CSV, and optionally a PNG.
Output files appear only when everything succeeded.

Exit status: 0 success (also ``se3jax interpolate`` without arguments, which
explains itself); 1 a malformed input or metric file, or a set that cannot be
interpolated (the message names the set and the field); 2 a usage error (unknown
option, method or metric, options that do not fit together).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from se3jax._cli_batch import (
    DEFAULT_BATCH_SIZE,
    InterpolationError,
    Progress,
    solve_sets,
)
from se3jax._io import FORMAT_SUMMARY, BatchFormatError, KeyframeSet, read_sets
from se3jax._io_metric import read_metric_matrix
from se3jax._io_write import atomic_outputs, write_csv, write_npz

METHODS = ("expmap", "geodesic", "min-accel")
METRIC_NAMES = ("park-brockett", "klein")
CHARTS = ("global", "local")
DEFAULT_NUM_TIMES = 101
_OUTPUT_SUFFIXES = (".npz", ".csv")


def _build_parser() -> tuple[argparse.ArgumentParser, argparse.ArgumentParser]:
    p = argparse.ArgumentParser(
        prog="se3jax",
        description=(
            "Interpolate and optimise rigid-body motions on SE(3) "
            "(Žefran & Kumar's exponential-map spline and minimum-acceleration motions)."
        ),
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    # Shared by the subcommands.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--no-cache",
        action="store_true",
        help="do not use the persistent compilation cache (also: "
        f"{NO_CACHE_ENV}=1); by default compiled programs are kept in "
        "$XDG_CACHE_HOME/se3jax (~/.cache/se3jax) so that later runs start fast",
    )
    demo = sub.add_parser(
        "demo",
        parents=[common],
        help="run the paper's planar example: energy table and Figure-1 picture",
        description="Run the paper's planar example (§5) with every method available.",
    )
    demo.add_argument(
        "-o",
        "--output",
        default="figure1.png",
        help="where to write the PNG (default: %(default)s)",
    )
    ip = sub.add_parser(
        "interpolate",
        parents=[common],
        help="interpolate many keyframe sets from a JSON/NPZ file, write NPZ/CSV",
        description=(
            "Interpolate every keyframe set of INPUT and write samples of each "
            "trajectory to OUTPUT. Sets of equal shape are solved together in "
            "batches (one compilation per shape). Exit status: 0 success (also "
            "when run without arguments), 1 malformed input or a set that cannot "
            "be interpolated, 2 usage error. Nothing is written unless all sets "
            "succeed."
        ),
        epilog=FORMAT_SUMMARY,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ip.add_argument("input", nargs="?", metavar="INPUT", help="JSON or NPZ batch file")
    ip.add_argument(
        "-o", "--output", metavar="OUTPUT", help="result file, .npz or .csv (required)"
    )
    ip.add_argument(
        "--method",
        choices=METHODS,
        default="expmap",
        help="expmap: exp-map spline (§3, C²); geodesic: Park–Brockett geodesics "
        "between keyframes (rotation at a constant rate, position on straight "
        "lines; C⁰); min-accel: minimum acceleration (§4). Default: %(default)s",
    )
    ip.add_argument(
        "--metric",
        metavar="park-brockett|klein|FILE",
        help="metric W of min-accel and of the reported energy: park-brockett "
        "(α = β = 1, default), klein (min-accel only) or a JSON/NPY file with a "
        "symmetric positive-definite 6x6 W in (ω, v) order",
    )
    ip.add_argument(
        "--samples-per-segment",
        type=int,
        metavar="M",
        help="min-accel: Hermite steps per keyframe interval (default 4)",
    )
    ip.add_argument(
        "--coupled",
        action="store_true",
        help="min-accel: solve a product metric (park-brockett, or a FILE W = "
        "blockdiag(J, βI)) as one coupled SE(3) problem instead of split into "
        "the exact clamped-spline position and the SO(3) rotation",
    )
    ip.add_argument(
        "--chart",
        choices=CHARTS,
        help="expmap: the paper's global chart (default) or local charts "
        "(needed when a keyframe turns by π or more away from the first)",
    )
    when = ip.add_mutually_exclusive_group()
    when.add_argument(
        "--times",
        type=float,
        nargs="+",
        metavar="T",
        help="sample every set at these times (each within every set's time span)",
    )
    when.add_argument(
        "--num-times",
        type=int,
        metavar="K",
        help=f"sample every set at K equally spaced times over its span, ends "
        f"included (default {DEFAULT_NUM_TIMES})",
    )
    ip.add_argument(
        "--plot", metavar="PNG", help="also draw the frames of each set to a PNG"
    )
    ip.add_argument(
        "--batch-size",
        type=int,
        default=DEFAULT_BATCH_SIZE,
        metavar="B",
        help="sets solved per vectorised call (default %(default)s)",
    )
    ip.add_argument(
        "-q", "--quiet", action="store_true", help="no progress bar, no summary line"
    )
    return p, ip


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``se3jax`` console script.

    Args:
        argv: the arguments after the program name (default ``sys.argv[1:]``).

    Returns:
        the exit status of a run (0 success, 1 bad input or a failed set).

    Raises:
        SystemExit: from argparse, for ``--help`` (status 0) and usage errors
            (status 2), as a console script expects.
    """
    parser, ip = _build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    enable_compilation_cache(args.no_cache)
    if args.command == "demo":
        from se3jax._demo import run_demo

        return run_demo(args.output)
    return _interpolate(args, ip)


NO_CACHE_ENV = "SE3JAX_NO_CACHE"


def compilation_cache_dir() -> str:
    """Where the command line keeps compiled programs: ``$XDG_CACHE_HOME/se3jax/jax``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(
        os.path.expanduser("~"), ".cache"
    )
    return os.path.join(base, "se3jax", "jax")


def enable_compilation_cache(disabled: bool = False) -> str | None:
    """Turn on JAX's persistent compilation cache for this process, unless opted out.

    A cache the user configured already (``JAX_COMPILATION_CACHE_DIR`` or
    ``jax.config``) is kept as it is. Opting out: ``disabled`` (``--no-cache``)
    or ``SE3JAX_NO_CACHE`` set to anything but ``""`` or ``"0"``.

    Returns:
        the cache directory in use, or None when the cache stays off.
    """
    if disabled or os.environ.get(NO_CACHE_ENV, "") not in ("", "0"):
        return None
    import jax

    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    path = compilation_cache_dir()
    jax.config.update("jax_compilation_cache_dir", path)
    # Every program of a run is worth keeping: a second run compiles nothing.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path


def _metric_label(choice: str | None) -> str:
    return "park-brockett" if choice is None else choice


def _check_usage(args: argparse.Namespace, ip: argparse.ArgumentParser) -> None:
    """Options that do not fit together: ``ip.error`` (exit status 2)."""
    if args.output is None:
        ip.error("the following argument is required: -o/--output")
    out = Path(args.output)
    if out.suffix.lower() not in _OUTPUT_SUFFIXES:
        ip.error(f"-o/--output must end in .npz or .csv, got {args.output!r}")
    if args.plot is not None:
        if Path(args.plot).suffix.lower() != ".png":
            ip.error(f"--plot must end in .png, got {args.plot!r}")
        if Path(args.plot).resolve() == out.resolve():
            ip.error("--plot and -o/--output must be different files")
    for target in (args.output, args.plot):
        if target is not None and not Path(target).resolve().parent.is_dir():
            ip.error(f"cannot write {target!r}: its directory does not exist")
    if args.metric == "klein" and args.method != "min-accel":
        ip.error(
            "--metric klein needs --method min-accel: the Klein form is indefinite "
            "and only defines the stationary curves of min-accel"
        )
    if (
        args.metric is not None
        and args.metric not in METRIC_NAMES
        and not Path(args.metric).is_file()
    ):
        ip.error(
            f"--metric must be one of {', '.join(METRIC_NAMES)} or an existing "
            f"JSON/NPY file, got {args.metric!r}"
        )
    if args.samples_per_segment is not None:
        if args.method != "min-accel":
            ip.error("--samples-per-segment applies to --method min-accel only")
        if args.samples_per_segment < 1:
            ip.error("--samples-per-segment must be at least 1")
    if args.coupled and args.method != "min-accel":
        ip.error("--coupled applies to --method min-accel only")
    if args.chart is not None and args.method != "expmap":
        ip.error("--chart applies to --method expmap only")
    if args.num_times is not None and args.num_times < 2:
        ip.error("--num-times must be at least 2")
    if args.times is not None and not all(math.isfinite(t) for t in args.times):
        ip.error("--times must be finite numbers")
    if args.batch_size < 1:
        ip.error("--batch-size must be at least 1")


def _metric(choice: str | None):
    import se3jax as sj

    if choice is None or choice == "park-brockett":
        return sj.ParkBrockett(1.0, 1.0)
    if choice == "klein":
        return sj.Klein()
    W = read_metric_matrix(choice)
    # A file W = blockdiag(J, βI) exactly is a product metric: solved split.
    beta = W[3, 3]
    if (
        not np.any(W[:3, 3:])
        and not np.any(W[3:, :3])
        and np.array_equal(W[3:, 3:], beta * np.eye(3))
    ):
        return sj.LeftInvariant.product(W[:3, :3], beta)
    return sj.LeftInvariant(W)


def _sample_times(
    sets: Sequence[KeyframeSet], times: list[float] | None, num: int | None
) -> list[np.ndarray]:
    if times is None:
        k = DEFAULT_NUM_TIMES if num is None else num
        return [np.linspace(s.times[0], s.times[-1], k) for s in sets]
    t = np.asarray(times, np.float64)
    for s in sets:
        t0, t1 = float(s.times[0]), float(s.times[-1])
        slack = 1e-12 * max(1.0, abs(t0), abs(t1))
        outside = (t < t0 - slack) | (t > t1 + slack)
        if np.any(outside):
            bad = float(t[np.argmax(outside)])
            raise InterpolationError(
                f"{s.label}: --times {bad:g} lies outside the set's keyframe times "
                f"[{t0:g}, {t1:g}]"
            )
    return [np.clip(t, s.times[0], s.times[-1]) for s in sets]


def _interpolate(args: argparse.Namespace, ip: argparse.ArgumentParser) -> int:
    if args.input is None:
        ip.print_help()
        return 0
    _check_usage(args, ip)
    import jax

    jax.config.update("jax_enable_x64", True)
    started = time.monotonic()
    try:
        metric = _metric(args.metric)
        sets = read_sets(args.input)
        sample_times = _sample_times(sets, args.times, args.num_times)
        progress = Progress(
            len(sets), sys.stderr.isatty() and not args.quiet, sys.stderr
        )
        try:
            results = solve_sets(
                sets,
                sample_times,
                method=args.method,
                metric=metric,
                chart=args.chart or "global",
                samples_per_segment=args.samples_per_segment,
                decouple=False if args.coupled else None,
                batch_size=args.batch_size,
                progress=progress,
            )
        finally:
            progress.close()
        targets = [args.output] + ([args.plot] if args.plot else [])
        with atomic_outputs(*targets) as temps:
            if Path(args.output).suffix.lower() == ".csv":
                write_csv(temps[0], results)
            else:
                meta = {"method": args.method, "metric": _metric_label(args.metric)}
                if args.method == "expmap":
                    meta["chart"] = args.chart or "global"
                write_npz(temps[0], results, meta)
            if args.plot:
                from se3jax._cli_plot import plot_sets

                plot_sets(temps[1], sets, results, args.method)
    except (BatchFormatError, InterpolationError) as e:
        print(f"se3jax interpolate: error: {e}", file=sys.stderr)
        return 1
    for r in results:
        if "converged" in r.info and not r.info["converged"]:
            print(
                f"se3jax interpolate: warning: {sets[r.index].label}: the solver did "
                f"not converge in {r.info.get('iterations', '?')} iterations "
                "(written with converged = False)",
                file=sys.stderr,
            )
    if not args.quiet:
        k = results[0].times.shape[0]
        plot = f" and {args.plot}" if args.plot else ""
        print(
            f"wrote {args.output}{plot}: {len(results)} sets × {k} times, "
            f"--method {args.method}, {time.monotonic() - started:.1f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
