"""Metric files of ``se3jax interpolate --metric FILE``: a left-invariant W."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np

from se3jax.cli._io import BatchFormatError

__all__ = ["read_metric_matrix"]


def read_metric_matrix(path: str | os.PathLike) -> np.ndarray:
    """Read a left-invariant metric W from JSON or NPY.

    JSON: a 6x6 nested list, ``{"W": 6x6}``, or a rigid body
    ``{"mass": m, "inertia_com": 3x3, "com": [x, y, z]}`` (see
    :meth:`se3jax.LeftInvariant.spatial_inertia`). NPY: a ``(6, 6)`` array.
    Either way ``(ω, v)`` order; W must be symmetric and positive definite.

    Returns:
        the ``(6, 6)`` float64 matrix W.

    Raises:
        BatchFormatError: unreadable file, wrong shape, non-finite, asymmetric
            or not positive definite.
    """
    source = f"metric file {str(path)!r}"
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise BatchFormatError(f"{source}: cannot read: {e.strerror}") from None

    def fail(problem: str) -> BatchFormatError:
        return BatchFormatError(f"{source}: {problem}")

    if data[:6] == b"\x93NUMPY":
        try:
            W = np.load(io.BytesIO(data), allow_pickle=False)
        except ValueError as e:
            raise fail(f"not a readable NPY array ({e})") from None
    else:
        try:
            doc = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise fail(f"neither an NPY array nor valid JSON ({e})") from None
        if isinstance(doc, dict) and "mass" in doc:
            W = _spatial_inertia_json(doc, fail)
        else:
            W = doc.get("W") if isinstance(doc, dict) else doc
            try:
                W = np.asarray(W, dtype=np.float64)
            except (TypeError, ValueError):
                raise fail("W must be a 6x6 array of numbers") from None
    if not isinstance(W, np.ndarray) or W.dtype.kind not in "iuf":
        raise fail("W must be a 6x6 array of numbers")
    W = W.astype(np.float64)
    if W.shape != (6, 6):
        raise fail(f"W must have shape (6, 6), got {W.shape}")
    if not np.all(np.isfinite(W)):
        raise fail("W must be finite")
    scale = max(float(np.abs(W).max()), np.finfo(np.float64).tiny)
    if np.abs(W - W.T).max() > 1e-9 * scale:
        raise fail(f"W must be symmetric (max |W − Wᵀ| = {np.abs(W - W.T).max():.3g})")
    lam = float(np.linalg.eigvalsh(W).min())
    if lam <= 0:
        raise fail(
            f"W must be positive definite (smallest eigenvalue {lam:.6g}); the only "
            "indefinite form supported is --metric klein"
        )
    return 0.5 * (W + W.T)


def _spatial_inertia_json(doc: dict, fail) -> np.ndarray:
    from se3jax import LeftInvariant

    extra = [k for k in doc if k not in ("mass", "inertia_com", "com")]
    if extra:
        raise fail(
            f"unknown key {extra[0]!r} (a rigid body has mass, inertia_com, com)"
        )
    try:
        mass = float(doc["mass"])
        inertia = np.asarray(doc["inertia_com"], dtype=np.float64)
        com = np.asarray(doc["com"], dtype=np.float64)
    except KeyError as e:
        raise fail(f"a rigid body needs {e.args[0]!r}") from None
    except (TypeError, ValueError):
        raise fail("mass, inertia_com and com must be numbers") from None
    if inertia.shape != (3, 3) or com.shape != (3,):
        raise fail(
            f"inertia_com must be 3x3 and com of length 3, got {inertia.shape} and "
            f"{com.shape}"
        )
    return np.asarray(LeftInvariant.spatial_inertia(mass, inertia, com).matrix())
