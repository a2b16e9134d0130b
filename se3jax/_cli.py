"""The ``se3jax`` command line."""

from __future__ import annotations

import argparse
import sys


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="se3jax",
        description=(
            "Interpolate and optimise rigid-body motions on SE(3) "
            "(Žefran & Kumar's exponential-map spline and minimum-acceleration motions)."
        ),
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    demo = sub.add_parser(
        "demo",
        help="run the paper's planar example: energy table and Figure-1 picture",
        description="Run the paper's planar example (§5) with every method available.",
    )
    demo.add_argument(
        "-o",
        "--output",
        default="figure1.png",
        help="where to write the PNG (default: %(default)s)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``se3jax`` console script."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    if args.command == "demo":
        from se3jax._demo import run_demo

        return run_demo(args.output)
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
