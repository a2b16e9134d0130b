"""Reproduce Figure 1 of Žefran & Kumar (the planar example of §5).

Usage::

    python scripts/figure1.py [-o figure1.png]

Prints the energy table and the rotation check, and writes the PNG; the same
as ``se3jax demo`` (both run :func:`se3jax.cli._demo.run_demo`).
"""

from __future__ import annotations

import argparse
import sys

from se3jax.cli._demo import run_demo


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Reproduce Figure 1 of Žefran & Kumar (the planar example of §5)."
    )
    parser.add_argument(
        "-o",
        "--output",
        default="figure1.png",
        help="where to write the PNG (default: %(default)s)",
    )
    args = parser.parse_args(argv)
    return run_demo(args.output)


if __name__ == "__main__":
    sys.exit(main())
