"""The ``se3jax`` command line: ``se3jax demo`` and ``se3jax interpolate``.

``interpolate`` reads a batch file of keyframe sets (:mod:`se3jax.cli._io`) or
one TUM / EuRoC / KITTI trajectory (:mod:`se3jax.cli._io_traj`, stamps held as
integer nanoseconds and solved from a local time origin), groups the sets by
shape — number of keyframes and which end twists are given — and solves each
group with one ``jax.jit(jax.vmap(...))`` (one compilation per group shape,
batches of ``--batch-size`` padded to a fixed size), samples every trajectory
where asked and writes NPZ, CSV or a trajectory file, and optionally a PNG.
Output files appear only when everything succeeded.

Exit status: 0 success (also ``se3jax interpolate`` without arguments, which
explains itself); 1 a malformed input or metric file, or a set that cannot be
interpolated (the message names the set and the field); 2 a usage error (unknown
option, method or metric, options that do not fit together).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from se3jax.cli._batch import (
    DEFAULT_BATCH_SIZE,
    InterpolationError,
    Progress,
    solve_sets,
)
from se3jax.cli._io import FORMAT_SUMMARY, BatchFormatError, KeyframeSet, read_sets
from se3jax.cli._io_metric import read_metric_matrix
from se3jax.cli._io_traj import (
    FORMATS,
    format_stamp,
    guess_format,
    read_stamps,
    read_trajectory,
    write_trajectory,
)
from se3jax.cli._io_write import atomic_outputs, write_csv, write_npz

METHODS = ("expmap", "geodesic", "min-accel", "min-jerk")
SOLVED = ("min-accel", "min-jerk")  # the methods that solve a discretised problem
METRIC_NAMES = ("park-brockett", "klein")
CHARTS = ("global", "local")
SCHEMES = ("hermite", "quintic", "fd")  # min_accel's (se3jax._methods.minaccel)
DEFAULT_NUM_TIMES = 101
INPUT_FORMATS = ("json", "npz", *FORMATS)
OUTPUT_FORMATS = ("npz", "csv", *FORMATS)
_SUFFIX_FORMATS = {".npz": "npz", ".tum": "tum", ".kitti": "kitti"}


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
    ip.add_argument(
        "input",
        nargs="?",
        metavar="INPUT",
        help="a JSON or NPZ batch of keyframe sets, or one trajectory file (TUM, "
        "EuRoC CSV or KITTI)",
    )
    ip.add_argument(
        "-o",
        "--output",
        metavar="OUTPUT",
        help="result file (required): .npz, .csv, or a trajectory file .tum, .txt, "
        ".kitti",
    )
    ip.add_argument(
        "--format",
        choices=INPUT_FORMATS,
        help="INPUT's format; default: by content (NPZ, JSON) or suffix (.tum, "
        ".kitti, .csv = EuRoC), else the field count of its first line "
        "(8: TUM, 12: KITTI)",
    )
    ip.add_argument(
        "--output-format",
        choices=OUTPUT_FORMATS,
        help="OUTPUT's format; default by suffix: .npz, .tum, .kitti; .txt is "
        "TUM (KITTI for KITTI input); .csv is EuRoC for trajectory input, else "
        "se3jax's CSV",
    )
    ip.add_argument(
        "--method",
        choices=METHODS,
        default="expmap",
        help="expmap: exp-map spline (§3, C²); geodesic: Park–Brockett geodesics "
        "between keyframes (rotation at a constant rate, position on straight "
        "lines; C⁰); min-accel: minimum acceleration (§4); min-jerk: minimum "
        "covariant jerk (C³ septic elements; the output also holds the jerk "
        "energy). Default: %(default)s",
    )
    ip.add_argument(
        "--metric",
        metavar="park-brockett|klein|FILE",
        help="metric W of min-accel / min-jerk and of the reported energy: "
        "park-brockett (α = β = 1, default), klein (min-accel / min-jerk only) or "
        "a JSON/NPY file with a "
        "symmetric positive-definite 6x6 W in (ω, v) order",
    )
    ip.add_argument(
        "--samples-per-segment",
        type=int,
        metavar="M",
        help="min-accel / min-jerk: steps per keyframe interval (default 4 for "
        "hermite, 2 for quintic and min-jerk, 16 for fd)",
    )
    ip.add_argument(
        "--scheme",
        choices=SCHEMES,
        help="min-accel's discretisation: hermite (cubic Lie-group Hermite "
        "elements, C¹, fourth order; default), quintic (C², sixth order) "
        "or fd (finite differences, second order)",
    )
    ip.add_argument(
        "--coupled",
        action="store_true",
        help="min-accel / min-jerk: solve a product metric (park-brockett, or a FILE W = "
        "blockdiag(J, βI)) or the Klein form as one coupled SE(3) problem "
        "instead of split into the SO(3) rotation and the exact clamped-spline "
        "position (or, for Klein, one linear solve for the translation)",
    )
    ip.add_argument(
        "--chart",
        choices=CHARTS,
        help="expmap: the paper's global chart (default for JSON/NPZ batches) or "
        "local charts (needed when a keyframe turns by π or more away from the "
        "first; default for TUM/EuRoC/KITTI files)",
    )
    when = ip.add_mutually_exclusive_group()
    when.add_argument(
        "--at",
        nargs="+",
        metavar="T|FILE",
        help="sample at these times (each within every set's span), or at the "
        "stamps of FILE: one time in seconds per line, or a TUM or EuRoC file "
        "(its first column; comma-separated files are in ns); stamps outside a "
        "set's span are skipped",
    )
    when.add_argument(
        "--rate",
        type=float,
        metavar="HZ",
        help="sample every set at HZ from its first keyframe to its last",
    )
    when.add_argument(
        "--num-times",
        type=int,
        metavar="K",
        help=f"sample every set at K equally spaced times over its span, ends "
        f"included (default {DEFAULT_NUM_TIMES})",
    )
    ip.add_argument(
        "--times",
        nargs="+",
        metavar="T|FILE",
        help="KITTI input: the file of its keyframe times (seconds, one per "
        "line). Numbers instead: the same as --at T ...",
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
    cache_dir = enable_compilation_cache(args.no_cache)
    if args.command == "demo":
        from se3jax.cli._demo import run_demo

        return run_demo(args.output, cache_dir)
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


@dataclass(frozen=True)
class _Plan:
    """What the options ask for, resolved: formats and where to sample."""

    input_format: str
    output_format: str
    at: list[Decimal] | None = None  # sample times given as numbers (seconds)
    at_file: str | None = None  # sample at the stamps of this file
    kitti_times: str | None = None  # KITTI input: its keyframe times


def _numbers(values: list[str]) -> list[Decimal] | None:
    out = []
    for v in values:
        try:
            d = Decimal(v)
        except InvalidOperation:
            return None
        out.append(d)
    return out


def _input_format(path: str) -> str:
    fmt = guess_format(path)
    if fmt is not None:
        return fmt
    try:
        with open(path, "rb") as f:
            return "npz" if f.read(4) == b"PK\x03\x04" else "json"
    except OSError:
        return "json"  # read_sets reports the unreadable file


def _output_format(out: Path, input_format: str) -> str | None:
    suffix = out.suffix.lower()
    trajectory_in = input_format in FORMATS
    if suffix == ".txt":
        return "kitti" if input_format == "kitti" else "tum"
    if suffix == ".csv":
        return "euroc" if trajectory_in else "csv"
    return _SUFFIX_FORMATS.get(suffix)


def _check_usage(args: argparse.Namespace, ip: argparse.ArgumentParser) -> _Plan:
    """Options that do not fit together: ``ip.error`` (exit status 2)."""
    if args.output is None:
        ip.error("the following argument is required: -o/--output")
    out = Path(args.output)
    in_fmt = args.format or _input_format(args.input)
    out_fmt = args.output_format or _output_format(out, in_fmt)
    if out_fmt is None:
        ip.error(
            f"-o/--output must end in .npz, .csv, .tum, .txt or .kitti (or give "
            f"--output-format), got {args.output!r}"
        )
    if args.plot is not None:
        if Path(args.plot).suffix.lower() != ".png":
            ip.error(f"--plot must end in .png, got {args.plot!r}")
        if Path(args.plot).resolve() == out.resolve():
            ip.error("--plot and -o/--output must be different files")
    for target in (args.output, args.plot):
        if target is not None and not Path(target).resolve().parent.is_dir():
            ip.error(f"cannot write {target!r}: its directory does not exist")
    plan = _Plan(in_fmt, out_fmt)
    if args.times is not None:
        numbers = _numbers(args.times)
        if numbers is not None:
            if args.at is not None or args.rate is not None or args.num_times:
                ip.error("--times T ... is --at T ...: give one of them")
            plan = dataclasses.replace(plan, at=numbers)
        elif in_fmt != "kitti":
            ip.error(
                "--times FILE gives the keyframe times of KITTI input only; "
                "sample times are --at T ... or --at FILE"
            )
        elif len(args.times) != 1 or not Path(args.times[0]).is_file():
            ip.error(f"--times must name one existing file, got {args.times!r}")
        else:
            plan = dataclasses.replace(plan, kitti_times=args.times[0])
    if in_fmt == "kitti" and plan.kitti_times is None:
        ip.error(
            "a KITTI file holds no times: give them with --times FILE (seconds, "
            "one per line)"
        )
    if args.at is not None:
        numbers = _numbers(args.at)
        if numbers is not None:
            if not all(d.is_finite() for d in numbers):
                ip.error("--at must be finite numbers")
            plan = dataclasses.replace(plan, at=numbers)
        elif len(args.at) != 1 or not Path(args.at[0]).is_file():
            ip.error(
                f"--at takes numbers or one existing file of stamps, got {args.at!r}"
            )
        else:
            plan = dataclasses.replace(plan, at_file=args.at[0])
    if plan.at is not None and not all(d.is_finite() for d in plan.at):
        ip.error("--times must be finite numbers")
    if args.rate is not None and not (math.isfinite(args.rate) and args.rate > 0):
        ip.error("--rate must be a positive number of samples per second")
    if args.metric == "klein" and args.method not in SOLVED:
        ip.error(
            "--metric klein needs --method min-accel or min-jerk: the Klein form is "
            "indefinite and only defines their stationary curves"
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
        if args.method not in SOLVED:
            ip.error(
                "--samples-per-segment applies to --method min-accel or min-jerk only"
            )
        if args.samples_per_segment < 1:
            ip.error("--samples-per-segment must be at least 1")
    if args.scheme is not None and args.method != "min-accel":
        ip.error("--scheme applies to --method min-accel only")
    if args.coupled and args.method not in SOLVED:
        ip.error("--coupled applies to --method min-accel or min-jerk only")
    if args.chart is not None and args.method != "expmap":
        ip.error("--chart applies to --method expmap only")
    if args.num_times is not None and args.num_times < 2:
        ip.error("--num-times must be at least 2")
    if args.batch_size < 1:
        ip.error("--batch-size must be at least 1")
    return plan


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


@dataclass(frozen=True)
class _Samples:
    """Where each set is sampled: local float64 times, and the same instants
    as exact stamps in integer nanoseconds (what trajectory files write)."""

    local: list[np.ndarray]
    stamps: list[np.ndarray]


def _ns(seconds: Decimal) -> int:
    return int((seconds * 10**9).to_integral_value(ROUND_HALF_EVEN))


def _sample_times(
    sets: Sequence[KeyframeSet],
    origin: int,
    plan: _Plan,
    rate: float | None,
    num: int | None,
    notes: list[str],
) -> _Samples:
    """Sample times of every set, ``origin`` the ns stamp of local time 0.

    Numbers outside a set's span are refused; stamps of a file outside it are
    skipped (a sensor's stream usually outlasts the keyframes), with a note.
    """
    local, stamps = [], []
    given = None
    if plan.at is not None:
        given = np.asarray([_ns(d) for d in plan.at], np.int64)
    elif plan.at_file is not None:
        given = read_stamps(plan.at_file)
    for s in sets:
        t0, t1 = float(s.times[0]), float(s.times[-1])
        # The set's span in stamps (exact for a trajectory file's keyframes).
        a = origin + round(t0 * 1e9)
        b = origin + round(t1 * 1e9)
        if given is not None:
            inside = (given >= a) & (given <= b)
            if plan.at is not None and not np.all(inside):
                bad = plan.at[int(np.argmin(inside))]
                raise InterpolationError(
                    f"{s.label}: --at {bad} lies outside the set's keyframe times "
                    f"[{format_stamp(a, 'tum').rstrip('0').rstrip('.')}, "
                    f"{format_stamp(b, 'tum').rstrip('0').rstrip('.')}]"
                )
            ns = given[inside]
            if ns.shape[0] == 0:
                raise InterpolationError(
                    f"{s.label}: no stamp of {plan.at_file} lies within the set's "
                    "keyframe times"
                )
            if ns.shape[0] < given.shape[0]:
                notes.append(
                    f"{s.label}: {given.shape[0] - ns.shape[0]} of "
                    f"{given.shape[0]} stamps of {plan.at_file} lie outside its "
                    "keyframe times and were skipped"
                )
        elif rate is not None:
            count = math.floor((b - a) * 1e-9 * rate * (1 + 1e-12)) + 1
            ns = a + np.round(np.arange(count) * (1e9 / rate)).astype(np.int64)
            ns = ns[ns <= b]
        else:
            k = DEFAULT_NUM_TIMES if num is None else num
            t = np.linspace(t0, t1, k)
            local.append(t)
            stamps.append(origin + np.round(t * 1e9).astype(np.int64))
            continue
        stamps.append(ns)
        # Local seconds from the exact difference (exact below 2⁵³ ns ≈ 104 days;
        # a correctly rounded division, so 250000000 ns is 0.25 s exactly).
        local.append(np.clip((ns - origin).astype(np.float64) / 1e9, t0, t1))
    return _Samples(local, stamps)


def _read_input(path: str, plan: _Plan, notes: list[str]):
    """``(sets, origin)``: the keyframe sets and the ns stamp of local time 0."""
    if plan.input_format not in FORMATS:
        return read_sets(path), 0
    tf = read_trajectory(path, plan.input_format, plan.kitti_times)
    if tf.adjustment_note is not None:
        notes.append(tf.adjustment_note)
    origin = int(tf.stamps[0])
    # Local float64 seconds from the exact integer differences.
    times = (tf.stamps - origin).astype(np.float64) / 1e9
    name = Path(path).stem or "trajectory"
    return [KeyframeSet(0, name, times, tf.poses)], origin


def _write(plan: _Plan, args, temps, results, samples: _Samples) -> None:
    """Write the results in the output format (trajectory files: exact stamps)."""
    fmt = plan.output_format
    if fmt in FORMATS:
        (r,) = results
        write_trajectory(
            temps[0],
            fmt,
            samples.stamps[r.index],
            r.poses,
            r.twists,
            times_path=temps[1] if fmt == "kitti" else None,
        )
        return
    if plan.input_format in FORMATS:
        # Trajectory input to NPZ/CSV: times in the file's own time base.
        for r in results:
            r.times = samples.stamps[r.index].astype(np.float64) / 1e9
    if fmt == "csv":
        write_csv(temps[0], results)
    else:
        meta = {"method": args.method, "metric": _metric_label(args.metric)}
        if args.method == "expmap":
            meta["chart"] = _chart(args, plan)
        write_npz(temps[0], results, meta)


def _chart(args: argparse.Namespace, plan: _Plan) -> str:
    """The exp-map chart: the paper's global one for batches; local charts for
    a trajectory file, which usually turns by more than π over its length."""
    if args.chart is not None:
        return args.chart
    return "local" if plan.input_format in FORMATS else "global"


def kitti_times_path(output: str | os.PathLike) -> Path:
    """Where a KITTI output's times go: ``<stem>_times.txt`` beside it."""
    out = Path(output)
    return out.with_name(out.stem + "_times.txt")


def _interpolate(args: argparse.Namespace, ip: argparse.ArgumentParser) -> int:
    if args.input is None:
        ip.print_help()
        return 0
    plan = _check_usage(args, ip)
    import jax

    jax.config.update("jax_enable_x64", True)
    started = time.monotonic()
    notes: list[str] = []
    try:
        metric = _metric(args.metric)
        sets, origin = _read_input(args.input, plan, notes)
        if plan.output_format in FORMATS and len(sets) != 1:
            raise BatchFormatError(
                f"{args.input}: holds {len(sets)} sets, but a "
                f"{plan.output_format.upper()} file holds one trajectory "
                "(write .npz or .csv)"
            )
        samples = _sample_times(sets, origin, plan, args.rate, args.num_times, notes)
        if not args.quiet:
            for note in notes:
                print(f"se3jax interpolate: note: {note}", file=sys.stderr)
        progress = Progress(
            len(sets), sys.stderr.isatty() and not args.quiet, sys.stderr
        )
        try:
            results = solve_sets(
                sets,
                samples.local,
                method=args.method,
                metric=metric,
                chart=_chart(args, plan),
                samples_per_segment=args.samples_per_segment,
                decouple=False if args.coupled else None,
                scheme=args.scheme or "hermite",
                batch_size=args.batch_size,
                progress=progress,
            )
        finally:
            progress.close()
        targets = [args.output]
        if plan.output_format == "kitti":
            targets.append(kitti_times_path(args.output))
        if args.plot:
            targets.append(args.plot)
        with atomic_outputs(*targets) as temps:
            _write(plan, args, temps, results, samples)
            if args.plot:
                from se3jax.cli._plot import plot_sets

                plot_sets(temps[-1], sets, results, args.method)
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
        k = sum(r.times.shape[0] for r in results)
        extra = targets[1:]
        also = "".join(f" and {t}" for t in extra)
        print(
            f"wrote {args.output}{also}: {len(results)} "
            f"set{'s' if len(results) != 1 else ''}, {k} samples, "
            f"--method {args.method}, {time.monotonic() - started:.1f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
