"""Batched solving for ``se3jax interpolate``: group sets by shape, vmap each group.

Sets are grouped by ``(n, has twist_start, has twist_end)``; each group is
solved by one ``jax.jit(jax.vmap(...))`` per batch, so it compiles once. A
failing batch is re-run set by set to name the set at fault.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TextIO

import numpy as np

from se3jax.cli._io import KeyframeSet
from se3jax.cli._io_write import SetResult

__all__ = [
    "DEFAULT_BATCH_SIZE",
    "INFO_KEYS",
    "InterpolationError",
    "Progress",
    "solve_sets",
]

DEFAULT_BATCH_SIZE = 64
#: Diagnostics copied from ``Trajectory.info`` into the output, when present.
INFO_KEYS = ("converged", "iterations", "grad_norm")


class InterpolationError(RuntimeError):
    """A set that could not be interpolated (the message names the set)."""


@functools.cache
def _solvers(
    method: str,
    chart: str,
    m: int | None,
    decouple: bool | None = None,
    scheme: str = "hermite",
) -> tuple[Callable, Callable]:
    """``(one, batched)``: the per-set function and its jit(vmap), cached per config."""
    import jax

    import se3jax as sj

    def one(kf: sj.Keyframes, t, metric) -> dict[str, Any]:
        if method == "expmap":
            traj = sj.expmap_spline(kf, chart=chart)
        elif method == "geodesic":
            traj = sj.geodesic_path(kf)
        elif method == "min-jerk":
            traj = sj.min_jerk(
                kf, metric, samples_per_segment=m, certify=False, decouple=decouple
            )
        else:
            traj = sj.min_accel(
                kf,
                metric,
                scheme=scheme,
                samples_per_segment=m,
                certify=False,
                decouple=decouple,
            )
        out = {
            "poses": traj.pose(t),
            "twists": traj.twist(t),
            "energy": traj.energy(metric),
        }
        if method == "min-jerk":
            out["jerk_energy"] = traj.jerk_energy(metric)
        out.update({k: traj.info[k] for k in INFO_KEYS if k in traj.info})
        return out

    return one, jax.jit(
        jax.vmap(one, in_axes=(0, 0, None)), compiler_options=sj.compiler_options()
    )


def _pad(t: np.ndarray, width: int) -> np.ndarray:
    return np.concatenate([t, np.full(width - t.shape[0], t[-1])])


def _stack(members: Sequence[KeyframeSet]):
    import jax.numpy as jnp

    import se3jax as sj

    def stacked(name: str):
        values = [getattr(s, name) for s in members]
        return None if values[0] is None else jnp.asarray(np.stack(values))

    return sj.Keyframes(
        stacked("poses"), stacked("times"), stacked("twist_start"), stacked("twist_end")
    )


def _first_line(error: BaseException) -> str:
    text = str(error).strip() or type(error).__name__
    return text.splitlines()[0]


def _locate_failure(
    one: Callable, members: Sequence[KeyframeSet], times, metric, method: str
) -> InterpolationError | None:
    """Re-run a failed batch set by set, eagerly, to find the one at fault."""
    import jax.numpy as jnp

    import se3jax as sj

    def conv(x):
        return None if x is None else jnp.asarray(x)

    for s, t in zip(members, times, strict=True):
        kf = sj.Keyframes(
            conv(s.poses), conv(s.times), conv(s.twist_start), conv(s.twist_end)
        )
        try:
            np.asarray(one(kf, t, metric)["poses"])
        except Exception as e:
            text = _first_line(e)
            if method == "expmap" and "chart='local'" in text:
                text += " (--chart local)"
            return InterpolationError(f"{s.label}: --method {method}: {text}")
    return None


@contextlib.contextmanager
def _quiet_callback_errors() -> Iterator[None]:
    """Silence JAX's log of a failing host callback (a run-time value check).

    A check that fails inside the batched call (``equinox.error_if``, e.g. the
    global exp-map chart) is logged with a long traceback before it raises; the
    error is then located and reported set by set instead.
    """
    logger = logging.getLogger("jax._src.callback")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(level)


class Progress:
    """A one-line progress bar on a terminal (silent when disabled).

    While enabled, a background thread redraws the line twice a second, so the
    elapsed time keeps moving during one long compilation or solve (a single
    set of thousands of keyframes).
    """

    def __init__(self, total: int, enabled: bool, stream: TextIO):
        self.total, self.done, self.enabled, self.stream = total, 0, enabled, stream
        self.start = time.monotonic()
        self.note = ""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        if enabled:
            self._thread = threading.Thread(target=self._tick, daemon=True)
            self._thread.start()

    def _tick(self) -> None:
        while not self._stop.wait(0.5):
            self.show()

    def show(self, note: str | None = None) -> None:
        if note is not None:
            self.note = note
        if not self.enabled:
            return
        width = 28
        filled = round(width * self.done / max(self.total, 1))
        elapsed = int(time.monotonic() - self.start)
        with self._lock:
            self.stream.write(
                f"\rinterpolate [{'#' * filled}{'.' * (width - filled)}] "
                f"{self.done}/{self.total} sets {elapsed // 60}:{elapsed % 60:02d} "
                f"{self.note:<34}"
            )
            self.stream.flush()

    def advance(self, count: int) -> None:
        self.done += count
        self.show()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self.enabled:
            self.show()
            with self._lock:
                self.stream.write("\n")
                self.stream.flush()


def solve_sets(
    sets: Sequence[KeyframeSet],
    sample_times: Sequence[np.ndarray],
    *,
    method: str,
    metric,
    chart: str = "global",
    samples_per_segment: int | None = None,
    decouple: bool | None = None,
    scheme: str = "hermite",
    batch_size: int = DEFAULT_BATCH_SIZE,
    progress: Progress | None = None,
) -> list[SetResult]:
    """Interpolate every set, batched by shape, and sample it.

    Sets are grouped by ``(n, has twist_start, has twist_end)``; each group is
    cut into batches of ``min(batch_size, group size)`` sets (the last one
    padded by repeating a member) and solved by one ``jax.jit(jax.vmap(...))``
    call per batch, so each group compiles once.

    Args:
        sets: validated keyframe sets.
        sample_times: one ``(K,)`` array of sample times per set (K may differ).
        method: ``"expmap"``, ``"geodesic"``, ``"min-accel"`` or ``"min-jerk"``.
        metric: the se3jax metric (min-accel's W, and the reported energy's).
        chart: exp-map chart.
        samples_per_segment: min-accel / min-jerk steps per keyframe interval
            (None: default).
        decouple: their ``decouple`` (None: split wherever the metric allows).
        scheme: min-accel's discretisation (``"hermite"``, ``"quintic"``, ``"fd"``).
        batch_size: most sets per vectorised call.
        progress: a progress display to advance, or None.

    Returns:
        one :class:`SetResult` per set, in input order.

    Raises:
        InterpolationError: a set could not be interpolated or gave non-finite
            values (the message names it).
    """
    import jax
    import jax.numpy as jnp

    one, batched = _solvers(method, chart, samples_per_segment, decouple, scheme)
    groups: dict[tuple[int, bool, bool], list[int]] = {}
    for i, s in enumerate(sets):
        groups.setdefault(s.group, []).append(i)
    results: list[SetResult] = []
    for (n, has_start, has_end), idx in groups.items():
        size = min(batch_size, len(idx))
        ends = "+".join(
            name for name, has in (("start", has_start), ("end", has_end)) if has
        )
        for pos in range(0, len(idx), size):
            chunk = idx[pos : pos + size]
            padded = chunk + [chunk[-1]] * (size - len(chunk))
            members = [sets[i] for i in padded]
            # Sets may have different sample counts: pad each to the chunk's
            # largest by repeating its last time, trimmed again below.
            width = max(sample_times[i].shape[0] for i in padded)
            times = jnp.asarray(
                np.stack([_pad(sample_times[i], width) for i in padded])
            )
            if progress is not None:
                progress.show(f"n={n} twists={ends or 'none'}")
            try:
                with _quiet_callback_errors():
                    out = batched(_stack(members), times, metric)
                    out = jax.tree.map(np.asarray, out)
            except Exception as e:
                located = _locate_failure(
                    one,
                    [sets[i] for i in chunk],
                    [jnp.asarray(sample_times[i]) for i in chunk],
                    metric,
                    method,
                )
                if located is None:
                    raise
                raise located from e
            for j, i in enumerate(chunk):
                s = sets[i]
                k = sample_times[i].shape[0]
                poses, twists = out["poses"][j][:k], out["twists"][j][:k]
                if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(twists))):
                    raise InterpolationError(
                        f"{s.label}: --method {method} gave non-finite poses or "
                        "twists (the keyframes may be too far apart to interpolate)"
                    )
                keys = ("energy", "jerk_energy", *INFO_KEYS)
                info = {k: out[k][j].item() for k in keys if k in out}
                results.append(
                    SetResult(s.index, s.name, sample_times[i], poses, twists, info)
                )
            if progress is not None:
                progress.advance(len(chunk))
    results.sort(key=lambda r: r.index)
    return results
