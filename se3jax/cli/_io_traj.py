"""Trajectory files of SLAM and motion capture: TUM, EuRoC CSV and KITTI.

One file holds one trajectory (one keyframe set):

- TUM: ``timestamp tx ty tz qx qy qz qw`` per line, whitespace separated, the
  timestamp in seconds, the quaternion scalar last.
- EuRoC ground truth CSV: ``timestamp, px, py, pz, qw, qx, qy, qz[, ...]``, the
  timestamp in integer nanoseconds, the quaternion scalar first; further
  columns (velocities, biases) are ignored on input.
- KITTI: the 12 numbers of a 3x4 pose matrix, row-major, per line; no times
  (they come from a separate file, one time in seconds per line).

Lines starting with ``#`` and blank lines are skipped, and so is a header on
the first remaining line (a line whose first field is not a number). Times are
held as integer nanoseconds (``int64``), so epoch stamps (≈ 1.4e9 s, or ns)
lose nothing: the command line subtracts the first keyframe's stamp before
converting to float64 seconds.

A malformed line raises :class:`~se3jax.cli._io.BatchFormatError` naming the file,
the line number and what is wrong. Rotations stored with a few digits are
accepted within :data:`ROTATION_TOL` (quaternion norms within
:data:`QUATERNION_TOL` of 1) and projected onto SO(3); the result records how
many were adjusted so that the caller can say so once.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from se3jax.cli._io import BatchFormatError, rotations_from_quaternions
from se3jax.cli._io_write import quaternions_from_rotations

__all__ = [
    "FORMATS",
    "QUATERNION_TOL",
    "ROTATION_TOL",
    "TrajectoryFile",
    "format_stamp",
    "guess_format",
    "read_stamps",
    "read_trajectory",
    "write_trajectory",
]

#: The trajectory formats, by their ``--format`` names.
FORMATS = ("tum", "euroc", "kitti")
#: Largest accepted ``max |RᵀR − I|`` of a KITTI rotation block (files store
#: 6–9 digits); accepted blocks are projected onto SO(3).
ROTATION_TOL = 1e-3
#: Largest accepted ``|‖q‖ − 1|`` of a TUM or EuRoC quaternion (then normalised).
QUATERNION_TOL = 1e-3
#: Deviations below this are rounding of float64 itself: not reported.
_ROUNDING = 1e-12

_FIELDS = {
    "tum": "timestamp tx ty tz qx qy qz qw",
    "euroc": "timestamp [ns], px, py, pz, qw, qx, qy, qz",
    "kitti": "r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz",
}
_EUROC_HEADER = (
    "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],"
    "q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z [],"
    "v_RS_R_x [m s^-1],v_RS_R_y [m s^-1],v_RS_R_z [m s^-1]"
)
_NS = 10**9


@dataclass(frozen=True)
class TrajectoryFile:
    """One trajectory read from a file.

    Attributes:
        source: the file's name, as messages give it.
        format: ``"tum"``, ``"euroc"`` or ``"kitti"``.
        stamps: ``(n,)`` int64 strictly increasing times in nanoseconds.
        poses: ``(n, 4, 4)`` float64 body-to-world poses, rotations in SO(3).
        adjusted: how many keyframes had their quaternion normalised or their
            rotation block projected onto SO(3) (beyond float64 rounding).
        deviation: the largest ``|‖q‖ − 1|`` or ``max |RᵀR − I|`` among them.
    """

    source: str
    format: str
    stamps: np.ndarray
    poses: np.ndarray
    adjusted: int = 0
    deviation: float = 0.0

    @property
    def adjustment_note(self) -> str | None:
        """A one-line note when rotations were adjusted, else None."""
        if not self.adjusted:
            return None
        what = (
            "rotation blocks were not orthonormal"
            if self.format == "kitti"
            else "quaternions were not of unit norm"
        )
        done = "projected onto SO(3)" if self.format == "kitti" else "normalised"
        return (
            f"{self.source}: {self.adjusted} of {self.stamps.shape[0]} {what} "
            f"(largest deviation {self.deviation:.2g}) and were {done}"
        )


def guess_format(path: str | os.PathLike) -> str | None:
    """The trajectory format a file name or its first data line suggests.

    ``.tum`` is TUM, ``.kitti`` KITTI, ``.csv`` EuRoC; any other text file is
    TUM when its first data line has 8 whitespace-separated fields, KITTI
    when it has 12, EuRoC when it has 8 or more comma-separated ones. None
    means not a trajectory file (a JSON or NPZ batch).
    """
    suffix = Path(path).suffix.lower()
    if suffix in (".json", ".npz"):
        return None
    if suffix == ".tum":
        return "tum"
    if suffix == ".kitti":
        return "kitti"
    if suffix == ".csv":
        return "euroc"
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return None
    if head[:4] == b"PK\x03\x04" or head.lstrip()[:1] in (b"{", b"["):
        return None
    for raw in head.decode("utf-8", "replace").splitlines():
        line = raw.strip()
        if line and not line.startswith("#"):
            if "," in line:
                return "euroc" if len(line.split(",")) >= 8 else None
            return {8: "tum", 12: "kitti"}.get(len(line.split()))
    return None


def _lines(path: str | os.PathLike) -> Iterator[tuple[int, str]]:
    """``(line number, stripped text)`` of the data lines, header skipped."""
    source = str(path)
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except OSError as e:
        raise BatchFormatError(f"{source}: cannot read: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise BatchFormatError(f"{source}: not UTF-8 text ({e})") from None
    first = True
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if first:
            first = False
            head = line.replace(",", " ").split()[0]
            if _decimal(head) is None:
                continue  # a header line without '#'
        yield number, line


def _decimal(text: str) -> Decimal | None:
    try:
        value = Decimal(text)
    except InvalidOperation:
        return None
    return value if value.is_finite() else None


def _ns(value: Decimal, scale: int) -> int:
    return int((value * scale).to_integral_value(ROUND_HALF_EVEN))


class _Line:
    """One data line's fields, with errors naming the file and the line."""

    def __init__(self, source: str, number: int, fields: list[str]):
        self.source, self.number, self.fields = source, number, fields

    def fail(self, problem: str) -> BatchFormatError:
        return BatchFormatError(f"{self.source}:{self.number}: {problem}")

    def stamp(self, scale: int) -> int:
        value = _decimal(self.fields[0])
        if value is None:
            raise self.fail(f"the timestamp {self.fields[0]!r} is not a finite number")
        return _ns(value, scale)

    def numbers(self, start: int, stop: int) -> list[float]:
        out = []
        for i in range(start, stop):
            text = self.fields[i]
            try:
                x = float(text)
            except ValueError:
                raise self.fail(f"field {i + 1} ({text!r}) is not a number") from None
            if not np.isfinite(x):
                raise self.fail(f"field {i + 1} ({text!r}) is not finite")
            out.append(x)
        return out


def _split(fmt: str, line: str) -> list[str]:
    if fmt == "euroc":
        return [f.strip() for f in line.split(",")]
    return line.split()


def _check_count(fmt: str, ln: _Line) -> None:
    count = len(ln.fields)
    need = 12 if fmt == "kitti" else 8
    ok = count >= need if fmt == "euroc" else count == need
    if not ok:
        many = "at least " if fmt == "euroc" else ""
        raise ln.fail(
            f"has {count} fields; {fmt.upper() if fmt != 'euroc' else 'EuRoC'} "
            f"lines have {many}{need} ({_FIELDS[fmt]})"
        )


def read_trajectory(
    path: str | os.PathLike,
    fmt: str,
    times: str | os.PathLike | None = None,
) -> TrajectoryFile:
    """Read and validate one TUM, EuRoC or KITTI trajectory file.

    Args:
        path: the file.
        fmt: ``"tum"``, ``"euroc"`` or ``"kitti"``.
        times: KITTI only (required there): a file of one time in seconds per
            line (:func:`read_stamps`), as many as the poses.

    Returns:
        the trajectory, times in nanoseconds.

    Raises:
        BatchFormatError: the file cannot be read, a line is malformed (the
            message gives ``file:line``), times are not strictly increasing,
            fewer than 2 keyframes, or the KITTI times do not match the poses.
        ValueError: ``fmt`` is not a trajectory format, or KITTI without times.
    """
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {FORMATS}, got {fmt!r}")
    if fmt == "kitti" and times is None:
        raise ValueError("a KITTI file holds no times: pass times (a file)")
    source = str(path)
    stamps: list[int] = []
    lines: list[int] = []
    values: list[list[float]] = []
    for number, text in _lines(path):
        ln = _Line(source, number, _split(fmt, text))
        _check_count(fmt, ln)
        if fmt == "kitti":
            values.append(ln.numbers(0, 12))
        else:
            stamp = ln.stamp(_NS if fmt == "tum" else 1)
            if stamps and stamp <= stamps[-1]:
                raise ln.fail(
                    f"the time {ln.fields[0]} is not after the previous line's "
                    f"({format_stamp(stamps[-1], fmt)}, line {lines[-1]}): times "
                    "must be strictly increasing"
                )
            stamps.append(stamp)
            values.append(ln.numbers(1, 8))
        lines.append(number)
    if len(values) < 2:
        raise BatchFormatError(
            f"{source}: needs at least 2 keyframes, found {len(values)} data lines"
        )
    v = np.asarray(values)

    def fail(i: int, problem: str) -> BatchFormatError:
        return BatchFormatError(f"{source}:{lines[i]}: {problem}")

    if fmt == "kitti":
        m = v.reshape(-1, 3, 4)
        R, p = m[:, :, :3], m[:, :, 3]
        dev = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(R)
        bad = (dev > ROTATION_TOL) | (det <= 0)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise fail(
                i,
                f"the rotation block is not a rotation: max |RᵀR − I| = "
                f"{dev[i]:.3g}, det R = {det[i]:.6g} (need ≤ {ROTATION_TOL:g} "
                "and det R > 0)",
            )
        U, _, Vt = np.linalg.svd(R)
        R = U @ Vt
        stamp_arr = read_stamps(times, seconds_only=True)
        if stamp_arr.shape[0] != R.shape[0]:
            raise BatchFormatError(
                f"{times}: holds {stamp_arr.shape[0]} times, but {source} holds "
                f"{R.shape[0]} poses (one time per pose is needed)"
            )
    else:
        p = v[:, :3]
        q = v[:, [6, 3, 4, 5]] if fmt == "tum" else v[:, 3:7]  # (w, x, y, z)
        norm = np.linalg.norm(q, axis=1)
        dev = np.abs(norm - 1.0)
        if np.any(norm == 0.0):
            raise fail(int(np.argmax(norm == 0.0)), "the quaternion is zero")
        if np.any(dev > QUATERNION_TOL):
            i = int(np.argmax(dev > QUATERNION_TOL))
            raise fail(
                i,
                f"the quaternion has norm {norm[i]:.6g}; a unit quaternion is "
                f"needed (accepted within {QUATERNION_TOL:g} of 1, then normalised)",
            )
        R = rotations_from_quaternions(q / norm[:, None])
        stamp_arr = np.asarray(stamps, np.int64)
    adjusted = dev > _ROUNDING
    poses = np.zeros((R.shape[0], 4, 4))
    poses[:, :3, :3] = R
    poses[:, :3, 3] = p
    poses[:, 3, 3] = 1.0
    worst = float(dev[adjusted].max()) if np.any(adjusted) else 0.0
    return TrajectoryFile(source, fmt, stamp_arr, poses, int(adjusted.sum()), worst)


def read_stamps(path: str | os.PathLike, seconds_only: bool = False) -> np.ndarray:
    """Timestamps from a file, as ``(K,)`` int64 nanoseconds, strictly increasing.

    Whitespace-separated lines (a plain list of times, KITTI ``times.txt``,
    a TUM file) give their first field in seconds; comma-separated lines (a
    EuRoC ``data.csv`` of a camera or IMU, or EuRoC ground truth) give their
    first field in nanoseconds. Comments, blank lines and a header are skipped.

    Args:
        path: the file.
        seconds_only: refuse comma-separated (nanosecond) files.

    Raises:
        BatchFormatError: unreadable, no times, a field that is not a number, or
            times not strictly increasing (the message gives ``file:line``).
    """
    source = str(path)
    out: list[int] = []
    prev_line = 0
    for number, text in _lines(path):
        comma = "," in text
        if comma and seconds_only:
            raise BatchFormatError(
                f"{source}:{number}: expected one time in seconds per line, "
                "got comma-separated fields"
            )
        fields = [f.strip() for f in text.split(",")] if comma else text.split()
        ln = _Line(source, number, fields)
        stamp = ln.stamp(1 if comma else _NS)
        if out and stamp <= out[-1]:
            raise ln.fail(
                f"the time {fields[0]} is not after the previous line's "
                f"(line {prev_line}): times must be strictly increasing"
            )
        out.append(stamp)
        prev_line = number
    if not out:
        raise BatchFormatError(f"{source}: holds no times")
    return np.asarray(out, np.int64)


def format_stamp(ns: int, fmt: str) -> str:
    """A stamp as a file of ``fmt`` writes it: exact integer ns for EuRoC,
    seconds with 9 decimals otherwise."""
    ns = int(ns)
    if fmt == "euroc":
        return str(ns)
    sign = "-" if ns < 0 else ""
    whole, frac = divmod(abs(ns), _NS)
    return f"{sign}{whole}.{frac:09d}"


def write_trajectory(
    path: str | os.PathLike,
    fmt: str,
    stamps: np.ndarray,
    poses: np.ndarray,
    twists: np.ndarray | None = None,
    times_path: str | os.PathLike | None = None,
) -> None:
    """Write one trajectory as TUM, EuRoC CSV or KITTI, in full float64 precision.

    Args:
        path: the file to write.
        fmt: ``"tum"``, ``"euroc"`` or ``"kitti"``.
        stamps: ``(K,)`` int64 nanoseconds.
        poses: ``(K, 4, 4)`` body-to-world poses.
        twists: ``(K, 6)`` body twists ``(ω, v)``; EuRoC writes the world-frame
            velocity ``R v`` after the quaternion (EuRoC's ``v_RS_R``).
        times_path: KITTI only: where to write the times (seconds, one per line).
    """
    poses = np.asarray(poses, np.float64)
    R, p = poses[:, :3, :3], poses[:, :3, 3]
    rows: list[str] = []
    if fmt == "kitti":
        for m in poses[:, :3, :]:
            rows.append(" ".join(repr(float(x)) for x in m.reshape(12)))
        if times_path is not None:
            with open(times_path, "w", encoding="utf-8") as f:
                f.writelines(format_stamp(s, fmt) + "\n" for s in stamps)
    else:
        q = quaternions_from_rotations(R)
        if fmt == "euroc":
            rows.append(_EUROC_HEADER)
            vel = (
                np.einsum("kij,kj->ki", R, np.asarray(twists)[:, 3:])
                if twists is not None
                else None
            )
        for k, s in enumerate(stamps):
            if fmt == "tum":
                values = (*p[k], *q[k, 1:], q[k, 0])
                rows.append(
                    " ".join([format_stamp(s, fmt), *(repr(float(x)) for x in values)])
                )
            else:
                values = (*p[k], *q[k]) + (() if vel is None else tuple(vel[k]))
                rows.append(
                    ",".join([format_stamp(s, fmt), *(repr(float(x)) for x in values)])
                )
    with open(path, "w", encoding="utf-8") as f:
        f.writelines(r + "\n" for r in rows)
