"""Output files of ``se3jax interpolate``: NPZ or CSV, written atomically.

Every output is first written to a temporary file beside its target and
renamed into place only when everything succeeded (:func:`atomic_outputs`), so
a failed run leaves no partial file behind.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CSV_COLUMNS",
    "SetResult",
    "atomic_outputs",
    "quaternions_from_rotations",
    "write_csv",
    "write_npz",
]

#: Columns of the CSV output, in order.
CSV_COLUMNS = (
    "set",
    "t",
    "qw",
    "qx",
    "qy",
    "qz",
    "x",
    "y",
    "z",
    "wx",
    "wy",
    "wz",
    "vx",
    "vy",
    "vz",
)


@dataclass
class SetResult:
    """Samples of one interpolated set, ready to write.

    Attributes:
        index: the set's index in the input file.
        name: the set's name.
        times: ``(K,)`` sample times.
        poses: ``(K, 4, 4)`` poses at those times.
        twists: ``(K, 6)`` body twists ``(ω, v)`` at those times.
        info: scalars about the solve (``energy``; ``jerk_energy`` for
            min-jerk; for min-accel and min-jerk ``converged``,
            ``iterations``, ``grad_norm``).
    """

    index: int
    name: str
    times: np.ndarray
    poses: np.ndarray
    twists: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


def quaternions_from_rotations(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(w, x, y, z)`` of ``(K, 3, 3)`` rotations, continuous in sign.

    The first has ``w ≥ 0``; each next one takes the sign nearer its
    predecessor (``q`` and ``−q`` are the same rotation), so a sampled motion
    gives a continuous quaternion curve.
    """
    R = np.asarray(R, np.float64)
    tr = np.trace(R, axis1=-2, axis2=-1)
    # Shepperd's method: use the largest of 4w², 4x², 4y², 4z² as the pivot.
    piv = np.stack(
        [
            1 + tr,
            1 + 2 * R[:, 0, 0] - tr,
            1 + 2 * R[:, 1, 1] - tr,
            1 + 2 * R[:, 2, 2] - tr,
        ],
        -1,
    )
    d21, d02, d10 = (
        R[:, 2, 1] - R[:, 1, 2],
        R[:, 0, 2] - R[:, 2, 0],
        R[:, 1, 0] - R[:, 0, 1],
    )
    s10, s02, s21 = (
        R[:, 1, 0] + R[:, 0, 1],
        R[:, 0, 2] + R[:, 2, 0],
        R[:, 2, 1] + R[:, 1, 2],
    )
    cand = np.stack(
        [
            np.stack([piv[:, 0], d21, d02, d10], -1),
            np.stack([d21, piv[:, 1], s10, s02], -1),
            np.stack([d02, s10, piv[:, 2], s21], -1),
            np.stack([d10, s02, s21, piv[:, 3]], -1),
        ],
        1,
    )
    k = np.argmax(piv, axis=-1)
    rows = np.arange(R.shape[0])
    q = cand[rows, k] / (2 * np.sqrt(piv[rows, k]))[:, None]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    if q.shape[0]:
        sign = np.ones(q.shape[0])
        sign[0] = 1.0 if q[0, 0] >= 0 else -1.0
        flips = np.sign(np.sum(q[1:] * q[:-1], -1))
        flips[flips == 0] = 1.0
        sign[1:] = sign[0] * np.cumprod(flips)
        q *= sign[:, None]
    return q


@contextlib.contextmanager
def atomic_outputs(*paths: str | os.PathLike) -> Iterator[list[Path]]:
    """Temporary files beside each target, renamed onto the targets on success.

    Yields one temporary path per target (in the target's directory, so the
    final rename is atomic). When the block raises, every temporary file is
    removed and no target is touched; otherwise all are renamed into place.
    """
    targets = [Path(p) for p in paths]
    temps: list[Path] = []
    try:
        umask = os.umask(0)
        os.umask(umask)
        for target in targets:
            fd, tmp = tempfile.mkstemp(
                dir=target.parent, prefix=f".{target.name}.", suffix=".tmp"
            )
            os.close(fd)
            os.chmod(tmp, 0o666 & ~umask)
            temps.append(Path(tmp))
        yield temps
        for tmp, target in zip(temps, targets, strict=True):
            os.replace(tmp, target)
    finally:
        for tmp in temps:
            tmp.unlink(missing_ok=True)


def write_npz(
    path: str | os.PathLike, results: Sequence[SetResult], meta: Mapping[str, str]
) -> None:
    """Write results as NPZ: ``set<i>/<field>`` arrays plus ``names`` and ``meta``.

    Args:
        path: the file to write (written as given, no suffix added).
        results: one entry per set.
        meta: string entries stored at the top level (``method``, ``metric``).
    """
    arrays: dict[str, np.ndarray] = {
        "names": np.array([r.name for r in results], dtype=str),
        **{k: np.array(v, dtype=str) for k, v in meta.items()},
    }
    for r in results:
        pre = f"set{r.index}/"
        arrays[pre + "name"] = np.array(r.name, dtype=str)
        arrays[pre + "times"] = np.asarray(r.times, np.float64)
        arrays[pre + "poses"] = np.asarray(r.poses, np.float64)
        arrays[pre + "twists"] = np.asarray(r.twists, np.float64)
        for key, value in r.info.items():
            arrays[pre + key] = np.asarray(value)
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def write_csv(path: str | os.PathLike, results: Sequence[SetResult]) -> None:
    """Write results as CSV, columns :data:`CSV_COLUMNS`, full float64 precision."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for r in results:
            q = quaternions_from_rotations(r.poses[:, :3, :3])
            p = r.poses[:, :3, 3]
            for k, t in enumerate(r.times):
                values = (t, *q[k], *p[k], *r.twists[k])
                w.writerow([r.name, *(_fmt(float(v)) for v in values)])


def _fmt(x: float) -> str:
    return repr(x) if math.isfinite(x) else str(x)
