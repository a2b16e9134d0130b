"""The ``--plot`` picture of ``se3jax interpolate``: each set's frames in 3-D."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from se3jax.cli._io import KeyframeSet
from se3jax.cli._io_write import SetResult

__all__ = ["MAX_PLOT_PANELS", "plot_sets"]

#: Sets drawn by ``--plot`` (the first ones, in file order).
MAX_PLOT_PANELS = 12


def _triads(ax, poses: np.ndarray, length: float, **kw) -> None:
    for T in poses:
        o = T[:3, 3]
        for axis, color in zip(
            range(3), ("tab:red", "tab:green", "tab:blue"), strict=True
        ):
            e = o + length * T[:3, axis]
            ax.plot([o[0], e[0]], [o[1], e[1]], [o[2], e[2]], color=color, **kw)


def plot_sets(
    path, sets: Sequence[KeyframeSet], results: Sequence[SetResult], method: str
) -> None:
    """Draw each set's motion in 3-D: origin path, sampled frames, keyframe frames.

    One panel per set (the first :data:`MAX_PLOT_PANELS`), equal axis scales;
    frames are drawn as red/green/blue body x/y/z axes, keyframes bold.

    Args:
        path: where to write the PNG.
        sets: the keyframe sets.
        results: their samples, in the same order.
        method: the method's name, for the title.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    shown = list(zip(sets, results, strict=True))[:MAX_PLOT_PANELS]
    cols = min(len(shown), 3)
    rows = math.ceil(len(shown) / cols)
    fig = Figure(figsize=(4.8 * cols, 4.4 * rows + 0.6), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    for k, (s, r) in enumerate(shown):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        path_xyz = r.poses[:, :3, 3]
        pts = np.concatenate([path_xyz, s.poses[:, :3, 3]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        extent = float(np.max(hi - lo))
        extent = extent if extent > 0 else 1.0
        frame = 0.12 * extent
        ax.plot(*path_xyz.T, color="0.35", lw=1.2)
        sampled = np.unique(np.linspace(0, len(r.times) - 1, 12).round().astype(int))
        _triads(ax, r.poses[sampled], 0.7 * frame, lw=0.8, alpha=0.7)
        _triads(ax, s.poses, frame, lw=2.4)
        ax.scatter(*s.poses[:, :3, 3].T, color="k", s=14, depthshade=False)
        mid, half = 0.5 * (lo + hi), 0.5 * extent + frame
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_zlim(mid[2] - half, mid[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
        ax.tick_params(labelsize=7)
        ax.set_title(f"set {s.index}: {s.name} (n = {s.n})", fontsize=10)
    more = (
        f"; the first {MAX_PLOT_PANELS} of {len(sets)} sets"
        if len(sets) > MAX_PLOT_PANELS
        else ""
    )
    fig.suptitle(
        f"se3jax interpolate --method {method}: path of the body origin (grey), "
        f"body axes x/y/z (red/green/blue), keyframes bold{more}",
        fontsize=10,
    )
    fig.savefig(path, format="png")
