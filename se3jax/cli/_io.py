"""The batch input format of ``se3jax interpolate``: many keyframe sets in one file.

Input is JSON or NPZ (told apart by content: an NPZ is a zip archive) holding
any number of keyframe sets; every value is checked, and a fault is reported
as a :class:`BatchFormatError` that names the set (index and name) and the
field. docs/cli.md documents the format;
:data:`FORMAT_SUMMARY` is its short form for ``--help``. Output files are
written by :mod:`se3jax.cli._io_write`, metric files read by :mod:`se3jax.cli._io_metric`.
"""

from __future__ import annotations

import io
import json
import os
import re
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from se3jax.cli._io_write import CSV_COLUMNS

__all__ = [
    "FORMAT_SUMMARY",
    "QUATERNION_TOL",
    "ROTATION_TOL",
    "BatchFormatError",
    "KeyframeSet",
    "read_sets",
    "rotations_from_quaternions",
]

#: Largest accepted ``max |RᵀR − I|`` of a 4x4 pose's rotation block (and
#: ``max |bottom row − (0, 0, 0, 1)|``); accepted blocks are projected onto SO(3).
ROTATION_TOL = 1e-6
#: Largest accepted ``|‖q‖ − 1|`` of a quaternion; accepted ones are normalised.
QUATERNION_TOL = 1e-3

_FIELDS = (
    "name",
    "times",
    "poses",
    "quaternions",
    "translations",
    "twist_start",
    "twist_end",
)
_FLAT_NAMES = "names"

FORMAT_SUMMARY = f"""\
input (JSON or NPZ, many keyframe sets; docs/cli.md has the details):
  JSON  {{"sets": [{{"name": "arm",                 (optional, unique; default "set<i>")
                   "times": [t0, t1, ...],          (n >= 2, strictly increasing)
                   "poses": [[4x4], ...],           (n homogeneous matrices)
                   -- or "quaternions": [[w, x, y, z], ...] with "translations": [[x, y, z], ...]
                   "twist_start": [wx, wy, wz, vx, vy, vz],  (optional body twist (ω, v))
                   "twist_end": [...]}},                      (optional)
                  ...]}}
  NPZ   per set: set<i>/times (n,), set<i>/poses (n,4,4) or set<i>/quaternions (n,4) +
        set<i>/translations (n,3), optional set<i>/twist_start (6,), set<i>/twist_end (6,),
        set<i>/name (a string), for i = 0, 1, ...
        or flat (all sets of the same n): times (S,n), poses (S,n,4,4) or quaternions
        (S,n,4) + translations (S,n,3), optional twist_start (S,6), twist_end (S,6), names (S,)
  Rotation blocks must be orthonormal to {ROTATION_TOL:g} (then projected onto SO(3));
  quaternions must have norm 1 to {QUATERNION_TOL:g} (then normalised).
trajectory files (one set; docs/cli.md): TUM "t tx ty tz qx qy qz qw" (seconds),
  EuRoC CSV "t_ns,px,py,pz,qw,qx,qy,qz,..." (nanoseconds), KITTI 12 numbers of [R|p]
  per line (times from --times FILE); stamps kept exactly, as integer nanoseconds
output (by suffix of -o, or --output-format):
  .npz  set<i>/times (K,), set<i>/poses (K,4,4), set<i>/twists (K,6), set<i>/name,
        set<i>/energy, and for min-accel set<i>/converged, /iterations, /grad_norm;
        plus names (S,), method, metric
  .csv  {",".join(CSV_COLUMNS)}
        (one row per set and time; quaternion (w, x, y, z), body twist (ω, v))
  .tum / .txt, .kitti (+ <stem>_times.txt), .csv from a trajectory input: EuRoC
"""


class BatchFormatError(ValueError):
    """A malformed input file: the message names the set and the field at fault."""


@dataclass(frozen=True)
class KeyframeSet:
    """One validated keyframe set of a batch file.

    Attributes:
        index: position of the set in the file (0-based).
        name: its name (``"set<index>"`` when the file gives none).
        times: ``(n,)`` strictly increasing float64 times.
        poses: ``(n, 4, 4)`` float64 poses with rotation blocks in SO(3).
        twist_start: ``(6,)`` body twist ``(ω, v)`` at ``times[0]``, or None.
        twist_end: ``(6,)`` body twist at ``times[-1]``, or None.
    """

    index: int
    name: str
    times: np.ndarray
    poses: np.ndarray
    twist_start: np.ndarray | None = None
    twist_end: np.ndarray | None = None

    @property
    def label(self) -> str:
        """``"set 3 ('arm')"``: how messages name this set."""
        return _label(self.index, self.name)

    @property
    def n(self) -> int:
        """Number of keyframes."""
        return int(self.times.shape[0])

    @property
    def group(self) -> tuple[int, bool, bool]:
        """``(n, has twist_start, has twist_end)``: sets that batch together."""
        return (self.n, self.twist_start is not None, self.twist_end is not None)


def _label(index: int, name: str | None) -> str:
    return f"set {index}" if name is None else f"set {index} ({name!r})"


class _Checker:
    """Value checks for one set, raising errors prefixed by the set's label."""

    def __init__(self, index: int, name: str | None):
        self.index, self.name = index, name

    def fail(self, field_name: str, problem: str) -> BatchFormatError:
        return BatchFormatError(
            f"{_label(self.index, self.name)}: field {field_name!r} {problem}"
        )

    def array(
        self,
        value: Any,
        field_name: str,
        shape: Sequence[int | None],
        hint: str = "",
    ):
        """A finite float64 array of the given shape (None: any length ≥ 1)."""
        dims = ["n" if s is None else str(s) for s in shape]
        text = f"({dims[0]},)" if len(dims) == 1 else f"({', '.join(dims)})"
        text += hint
        if isinstance(value, np.ndarray):
            if value.dtype.kind not in "iuf":
                raise self.fail(
                    field_name, f"must be a numeric array, got dtype {value.dtype}"
                )
            arr = value.astype(np.float64)
        else:
            arr = np.asarray(self._nested(value, field_name, field_name, len(shape)))
        if arr.ndim != len(shape) or any(
            s is not None and s != d for s, d in zip(shape, arr.shape, strict=True)
        ):
            raise self.fail(
                field_name, f"must have shape {text}, got {tuple(arr.shape)}"
            )
        bad = np.argwhere(~np.isfinite(arr))
        if bad.size:
            where = "".join(f"[{i}]" for i in bad[0])
            raise self.fail(
                field_name,
                f"must be finite: {field_name}{where} is {arr[tuple(bad[0])]}",
            )
        return arr

    def _nested(self, value: Any, field_name: str, path: str, depth: int):
        """Nested JSON lists of numbers → floats, naming the first bad entry."""
        if depth == 0:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise self.fail(
                    field_name, f"must hold numbers: {path} is {_show(value)}"
                )
            return float(value)
        if not isinstance(value, list | tuple):
            raise self.fail(
                field_name,
                f"must be a list{' of lists' * (depth - 1)}: {path} is {_show(value)}",
            )
        rows = [
            self._nested(v, field_name, f"{path}[{i}]", depth - 1)
            for i, v in enumerate(value)
        ]
        if depth > 1 and rows:
            lengths = {len(r) for r in rows}
            if len(lengths) > 1:
                i = next(i for i, r in enumerate(rows) if len(r) != len(rows[0]))
                raise self.fail(
                    field_name,
                    f"has rows of different lengths: {path}[0] has {len(rows[0])} "
                    f"entries, {path}[{i}] has {len(rows[i])}",
                )
        return rows


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _check_times(c: _Checker, value: Any) -> np.ndarray:
    times = c.array(value, "times", (None,))
    if times.shape[0] < 2:
        raise c.fail("times", f"needs at least 2 keyframes, got {times.shape[0]}")
    dt = np.diff(times)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0)) + 1
        raise c.fail(
            "times",
            f"must be strictly increasing (times[{i}]={times[i]:g} ≤ "
            f"times[{i - 1}]={times[i - 1]:g})",
        )
    return times


def _project_rotations(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def _n_hint(n: int) -> str:
    return f" (n = {n} keyframes, as 'times')"


def _check_poses(c: _Checker, value: Any, n: int) -> np.ndarray:
    poses = c.array(value, "poses", (n, 4, 4), _n_hint(n))
    bottom = np.abs(poses[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    R = poses[:, :3, :3]
    ortho = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    for i in range(n):
        if bottom[i] > ROTATION_TOL:
            raise c.fail(
                "poses",
                f"must be homogeneous: the bottom row of poses[{i}] is "
                f"{poses[i, 3].tolist()}, not [0, 0, 0, 1]",
            )
        if ortho[i] > ROTATION_TOL or det[i] <= 0:
            raise c.fail(
                "poses",
                f"must have orthonormal rotation blocks: poses[{i}][:3, :3] has "
                f"max |RᵀR − I| = {ortho[i]:.3g} and det R = {det[i]:.6g} "
                f"(need ≤ {ROTATION_TOL:g} and det R > 0)",
            )
    out = poses.copy()
    out[:, :3, :3] = _project_rotations(R)
    out[:, 3, :] = [0.0, 0.0, 0.0, 1.0]
    return out


def rotations_from_quaternions(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)``, ``(w, x, y, z)``."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack(
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]
            ),
            np.stack(
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]
            ),
            np.stack(
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]
            ),
        ]
    ).transpose(*range(2, q.ndim + 1), 0, 1)


def _check_quaternion_poses(c: _Checker, quats: Any, trans: Any, n: int) -> np.ndarray:
    q = c.array(quats, "quaternions", (n, 4), _n_hint(n))
    p = c.array(trans, "translations", (n, 3), _n_hint(n))
    norms = np.linalg.norm(q, axis=1)
    bad = np.abs(norms - 1.0) > QUATERNION_TOL
    if np.any(bad):
        i = int(np.argmax(bad))
        raise c.fail(
            "quaternions",
            f"must be unit quaternions (w, x, y, z): |quaternions[{i}]| = "
            f"{norms[i]:.6g} (accepted within {QUATERNION_TOL:g} of 1, then normalised)",
        )
    poses = np.zeros((n, 4, 4))
    poses[:, :3, :3] = rotations_from_quaternions(q / norms[:, None])
    poses[:, :3, 3] = p
    poses[:, 3, 3] = 1.0
    return poses


def _check_name(index: int, value: Any) -> str:
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind == "U":
        value = str(value)
    if not isinstance(value, str) or not value:
        raise BatchFormatError(
            f"{_label(index, None)}: field 'name' must be a non-empty string, got "
            f"{_show(value)}"
        )
    return value


def _build_set(index: int, fields: Mapping[str, Any], npz: bool) -> KeyframeSet:
    """Validate one set's raw fields (JSON values, or arrays of a per-set NPZ)."""

    def missing(name: str) -> str:
        return f"is missing (no array 'set{index}/{name}')" if npz else "is missing"

    name = _check_name(index, fields["name"]) if "name" in fields else None
    c = _Checker(index, name)
    unknown = [k for k in fields if k not in _FIELDS]
    if unknown:
        raise c.fail(
            unknown[0], f"is not a field of a set (fields: {', '.join(_FIELDS)})"
        )
    if "times" not in fields:
        raise c.fail("times", missing("times"))
    times = _check_times(c, fields["times"])
    n = times.shape[0]
    if "poses" in fields:
        for other in ("quaternions", "translations"):
            if other in fields:
                raise c.fail(other, "cannot be given together with 'poses'")
        poses = _check_poses(c, fields["poses"], n)
    elif "quaternions" in fields or "translations" in fields:
        for need in ("quaternions", "translations"):
            if need not in fields:
                raise c.fail(need, missing(need) + " (quaternions need translations)")
        poses = _check_quaternion_poses(
            c, fields["quaternions"], fields["translations"], n
        )
    else:
        raise c.fail("poses", missing("poses") + " (or quaternions + translations)")
    twists = {}
    for key in ("twist_start", "twist_end"):
        value = fields.get(key)
        twists[key] = None if value is None else c.array(value, key, (6,))
    return KeyframeSet(
        index, name if name is not None else f"set{index}", times, poses, **twists
    )


def _unique_names(sets: list[KeyframeSet]) -> list[KeyframeSet]:
    seen: dict[str, int] = {}
    for s in sets:
        if s.name in seen:
            raise BatchFormatError(
                f"{s.label}: field 'name' repeats the name of set {seen[s.name]}; "
                "names must be unique"
            )
        seen[s.name] = s.index
    return sets


def _read_json(data: bytes, source: str) -> list[KeyframeSet]:
    try:
        doc = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise BatchFormatError(f"{source}: not UTF-8 text ({e})") from None
    except json.JSONDecodeError as e:
        raise BatchFormatError(
            f"{source}: not valid JSON: {e.msg} at line {e.lineno} column {e.colno}"
        ) from None
    if not isinstance(doc, dict) or "sets" not in doc:
        raise BatchFormatError(
            f'{source}: the top level must be an object {{"sets": [...]}}'
        )
    extra = [k for k in doc if k != "sets"]
    if extra:
        raise BatchFormatError(
            f"{source}: unknown top-level key {extra[0]!r} (only 'sets' is allowed)"
        )
    raw = doc["sets"]
    if not isinstance(raw, list) or not raw:
        raise BatchFormatError(f"{source}: 'sets' must be a non-empty list of objects")
    sets = []
    for i, entry in enumerate(raw):
        if not isinstance(entry, dict):
            raise BatchFormatError(
                f"set {i}: must be an object with fields {', '.join(_FIELDS)}, got "
                f"{_show(entry)}"
            )
        sets.append(_build_set(i, entry, npz=False))
    return _unique_names(sets)


_SET_KEY = re.compile(r"set(0|[1-9][0-9]*)/([A-Za-z_]+)")


def _read_npz(data: bytes, source: str) -> list[KeyframeSet]:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {}
            for key in z.files:
                try:
                    arrays[key] = z[key]
                except ValueError as e:
                    raise BatchFormatError(
                        f"{source}: array {key!r} cannot be read without pickle "
                        f"(object arrays are not allowed): {e}"
                    ) from None
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise BatchFormatError(f"{source}: not a readable NPZ archive ({e})") from None
    if not arrays:
        raise BatchFormatError(f"{source}: the NPZ archive holds no arrays")
    if "times" in arrays:
        return _unique_names(_read_flat(arrays, source))
    per_set: dict[int, dict[str, Any]] = {}
    for key, value in arrays.items():
        m = _SET_KEY.fullmatch(key)
        if m is None:
            raise BatchFormatError(
                f"{source}: unexpected array {key!r}: arrays are named set<i>/<field> "
                "(or use the flat layout with 'times' at the top level)"
            )
        per_set.setdefault(int(m.group(1)), {})[m.group(2)] = value
    count = len(per_set)
    missing = sorted(set(range(count)) - set(per_set))
    if missing:
        raise BatchFormatError(
            f"set {missing[0]}: missing: sets must be numbered 0 to {count - 1} "
            f"without gaps, found {', '.join(f'set{i}' for i in sorted(per_set))}"
        )
    sets = [_build_set(i, per_set[i], npz=True) for i in range(count)]
    return _unique_names(sets)


def _read_flat(arrays: Mapping[str, np.ndarray], source: str) -> list[KeyframeSet]:
    allowed = {*_FIELDS, _FLAT_NAMES} - {"name"}
    unknown = [k for k in arrays if k not in allowed]
    if unknown:
        raise BatchFormatError(
            f"{source}: unexpected array {unknown[0]!r} in the flat layout "
            f"(arrays: {', '.join(sorted(allowed))})"
        )
    times = arrays["times"]
    if times.ndim != 2:
        raise BatchFormatError(
            f"{source}: flat layout: 'times' must have shape (S, n), got {times.shape}"
        )
    count = times.shape[0]
    if count == 0:
        raise BatchFormatError(f"{source}: flat layout: 'times' holds no sets")
    for key, value in arrays.items():
        if value.ndim == 0 or value.shape[0] != count:
            raise BatchFormatError(
                f"{source}: flat layout: {key!r} must have a leading axis of length "
                f"{count} (one entry per set, as 'times'), got shape {value.shape}"
            )
    names = arrays.get(_FLAT_NAMES)
    if names is not None and names.dtype.kind != "U":
        raise BatchFormatError(
            f"{source}: flat layout: 'names' must be an array of strings, got dtype "
            f"{names.dtype}"
        )
    sets = []
    for i in range(count):
        fields = {k: v[i] for k, v in arrays.items() if k != _FLAT_NAMES}
        if names is not None:
            fields["name"] = names[i]
        sets.append(_build_set(i, fields, npz=False))
    return sets


def read_sets(path: str | os.PathLike) -> list[KeyframeSet]:
    """Read and validate every keyframe set of a JSON or NPZ batch file.

    Args:
        path: the file; an NPZ (zip archive) is recognised by its content,
            anything else is parsed as JSON.

    Returns:
        the sets in file order.

    Raises:
        BatchFormatError: the file cannot be read or parsed, or a set is
            malformed (the message names the set's index and name and the field).
    """
    source = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise BatchFormatError(f"{source}: cannot read: {e.strerror}") from None
    if data[:4] == b"PK\x03\x04":
        return _read_npz(data, source)
    return _read_json(data, source)
