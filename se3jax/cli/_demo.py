"""The paper's planar example (Žefran & Kumar §5) and its Figure 1.

A rectangle moves in the plane z = 0 through three keyframes with prescribed
body twists at the ends. Each available method interpolates the motion; the
demo prints the energy of every trajectory under the Park–Brockett metric and
the Klein form, checks the paper's claim that all schemes share the planar
rotation θ(t) (the clamped cubic spline through the keyframe angles), and draws
Figure 1: (a) piecewise geodesics of the Park–Brockett metric (the paper's
metric (8): between consecutive keyframes the rotation turns at a constant rate
and the body origin moves on the straight line at constant speed), (b) minimum
acceleration under Park–Brockett, (c) the exp-map spline, (d) minimum
acceleration under the Klein form.

Used by ``se3jax demo`` and ``scripts/figure1.py``.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
from collections.abc import Mapping
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import se3jax as sj

__all__ = [
    "PANELS",
    "compute_trajectories",
    "demo_numbers",
    "figure1",
    "paper_keyframes",
    "rotation_angle",
    "rotation_spline",
    "run_demo",
    "sample_poses",
]

#: The paper's keyframes (§5): planar poses ``{θ, x, y}`` at times 0, ½, 1.
PAPER_POSES = ((0.0, 2.0, 8.0), (-1.0, 12.0, 4.0), (math.pi / 3, 23.0, 10.0))
PAPER_TIMES = (0.0, 0.5, 1.0)
#: Planar body twists ``{ω_z, v_x, v_y}`` at the first and last keyframe.
PAPER_TWIST_START = (-1.0, 3.0, 10.0)
PAPER_TWIST_END = (2.0, 2.0, 5.0)

#: The rectangle drawn at the body origin, along the body axes (paper units).
RECT_SIZE = (4.0, 2.0)
#: How many instants of each motion are drawn.
N_INSTANTS = 25
_SUBSTEPS = 16

#: Figure-1 panels in the paper's order: (key of ``trajectories``, title).
PANELS = (
    ("geodesic", "(a) piecewise geodesics, Park–Brockett metric (8)"),
    ("min_accel_pb", "(b) minimum acceleration, Park–Brockett"),
    ("expmap", "(c) exponential-map spline"),
    ("min_accel_klein", "(d) minimum acceleration, Klein form"),
)
_LABELS = {
    "geodesic": "piecewise geodesics, Park–Brockett",
    "min_accel_pb": "min. accel., Park–Brockett",
    "expmap": "exp-map spline",
    "min_accel_klein": "min. accel., Klein form",
}
_UNAVAILABLE = "not yet available\n(se3jax.min_accel)"


def _default_dtype():
    return jnp.float64 if jax.config.read("jax_enable_x64") else jnp.float32


def _planar_pose(theta: float, x: float, y: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array(
        [[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    )


def _planar_twist(wz: float, vx: float, vy: float) -> np.ndarray:
    return np.array([0.0, 0.0, wz, vx, vy, 0.0])


def paper_keyframes(dtype=None) -> sj.Keyframes:
    """The keyframes of the paper's example (§5).

    Poses are rotations about z by θ with translation ``(x, y, 0)``; the end
    twists are the body twists ``(0, 0, ω_z, v_x, v_y, 0)``.

    Args:
        dtype: float dtype of the arrays; default float64 when JAX has x64
            enabled, float32 otherwise.

    Returns:
        a :class:`se3jax.Keyframes` with n = 3.
    """
    dtype = _default_dtype() if dtype is None else dtype
    poses = np.stack([_planar_pose(*p) for p in PAPER_POSES])
    return sj.Keyframes(
        jnp.asarray(poses, dtype),
        jnp.asarray(PAPER_TIMES, dtype),
        jnp.asarray(_planar_twist(*PAPER_TWIST_START), dtype),
        jnp.asarray(_planar_twist(*PAPER_TWIST_END), dtype),
    )


def compute_trajectories(
    kf: sj.Keyframes, checks: str = "raise"
) -> dict[str, sj.Trajectory]:
    """The four methods of Figure 1 on ``kf``, keyed as in :data:`PANELS`.

    The piecewise geodesics are those of Park–Brockett (``sj.geodesic_path``'s
    default), as in the paper's Figure 1a, not the screw motions (Klein).
    Minimum acceleration uses Hermite elements with 8 steps per keyframe
    interval: Park–Brockett (α = β = 1) by Gauss–Newton, the Klein form's
    stationary curve decoupled (the same rotation by Newton, and one linear
    solve). ``checks`` as for each method (``"status"`` inside a trace).
    """
    pb, st = sj.ParkBrockett(1.0, 1.0), {"checks": checks}
    trajs = {
        "geodesic": sj.geodesic_path(kf, **st),
        "expmap": sj.expmap_spline(kf, chart="global", **st),
        "min_accel_pb": sj.min_accel(kf, pb, samples_per_segment=8, **st),
        "min_accel_klein": sj.min_accel(kf, sj.Klein(), samples_per_segment=8, **st),
    }
    return {key: trajs[key] for key, _ in PANELS}


def _energy_pair(traj: sj.Trajectory):
    """Energy under Park–Brockett (α = β = 1) and under the Klein form."""
    return jnp.stack([traj.energy(sj.ParkBrockett(1.0, 1.0)), traj.energy(sj.Klein())])


def _grid_poses(traj: sj.Trajectory, t0, t1, n: int):
    return traj.pose(jnp.linspace(t0, t1, n, dtype=traj.knots.dtype))


@functools.cache
def _compiled(fn, static_argnums=()):
    # With se3jax's XLA options for a program run once, like its own eager
    # entry points; built on first use (probing the options starts a backend).
    return jax.jit(
        fn,
        static_argnums=static_argnums,
        compiler_options=sj.compiler_options(optimize=False),
    )


def _poses_on_grid(traj: sj.Trajectory, t0, t1, n: int):
    return _compiled(_grid_poses, 3)(traj, t0, t1, n)


def demo_numbers(poses, times, twist_start, twist_end):
    """Everything ``se3jax demo`` prints and draws, for keyframes given as arrays.

    One program of plain arrays (what ``jax.export`` stores): the four motions
    of :func:`compute_trajectories` and the Klein form's geodesics, with
    ``checks="status"`` (no host callback).

    Returns:
        ``(energies, grid, ok)``: ``{key: (Park–Brockett, Klein)}`` for each
        panel key, and ``"screw"``: the Klein geodesics' Park–Brockett energy
        ``(1,)``; ``{key: poses (m, 4, 4)}`` on the grid of
        :func:`sample_poses`; ``{key: bool}``, valid input and (for a solver)
        converged.
    """
    kf = sj.Keyframes(poses, times, twist_start, twist_end)
    pb, st = sj.ParkBrockett(1.0, 1.0), {"checks": "status"}
    trajs = compute_trajectories(kf, **st)
    energies = {key: _energy_pair(tr) for key, tr in trajs.items()}
    energies["screw"] = sj.geodesic_path(kf, sj.Klein(), **st).energy(pb)[None]
    n = _grid_size(N_INSTANTS)
    grid = {key: _grid_poses(tr, times[0], times[-1], n) for key, tr in trajs.items()}
    ok = {
        key: tr.info["input_ok"] & jnp.all(tr.info.get("converged", True))
        for key, tr in trajs.items()
    }
    return energies, grid, ok


def _source_key(args) -> str:
    # What an exported program depends on: se3jax's source, JAX's versions,
    # the backend and the arguments' shapes and dtypes.
    import jaxlib

    h = hashlib.sha256()
    root = Path(sj.__file__).parent
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode() + f.read_bytes())
    for part in (jax.__version__, jaxlib.__version__, jax.default_backend()):
        h.update(part.encode())
    for a in args:
        h.update(f"{a.shape}{a.dtype}".encode())
    return h.hexdigest()[:24]


def _exported(cache_dir: str, args):
    """``demo_numbers`` exported (``jax.export``), from ``cache_dir`` if it is there.

    A later run calls the stored program: it neither traces nor lowers
    se3jax, and its compile is a hit in JAX's persistent cache. Where the
    program cannot be exported, serialised or stored (a read-only or full
    cache directory, a JAX that refuses it), the demo goes on without it:
    the returned function is then ``demo_numbers`` itself. Programs stored
    for other sources or JAX versions are removed when a new one is written.
    """
    from jax import export

    folder = Path(cache_dir) / "se3jax-exported"
    path = folder / f"demo-{_source_key(args)}.bin"
    if path.is_file():
        try:
            return export.deserialize(bytearray(path.read_bytes())).call
        except Exception:  # corrupt or truncated: export again
            pass
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    try:
        exp = export.export(jax.jit(demo_numbers))(*args)
        blob = exp.serialize()
        folder.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(blob)
        os.replace(tmp, path)  # atomic: a concurrent run reads all or nothing
    except Exception:  # not exportable or not writable: run without storing
        tmp.unlink(missing_ok=True)
        return demo_numbers
    for old in folder.glob("demo-*.bin"):
        if old != path:
            old.unlink(missing_ok=True)
    return exp.call


def _numbers(kf: sj.Keyframes, cache_dir: str | None):
    args = (kf.poses, kf.times, kf.twist_start, kf.twist_end)
    fn = demo_numbers if cache_dir is None else _exported(cache_dir, args)
    options = sj.compiler_options(optimize=False)
    return jax.tree.map(np.asarray, jax.jit(fn, compiler_options=options)(*args))


def _grid_size(n_instants: int) -> int:
    # A fine grid on which every drawn instant is a grid point.
    return (n_instants - 1) * _SUBSTEPS + 1


def sample_poses(traj: sj.Trajectory, kf: sj.Keyframes, n_instants: int = N_INSTANTS):
    """Times and poses of ``traj`` on a fine grid over the keyframe span.

    The grid has ``(n_instants − 1)·16 + 1`` points, so every 16th is one of
    the ``n_instants`` equally spaced instants the figure draws (one jitted
    evaluation serves the figure and the rotation check).

    Returns:
        ``(t, poses)`` as NumPy arrays, shapes ``(m,)`` and ``(m, 4, 4)``.
    """
    t0, t1 = kf.times[0], kf.times[-1]
    n = _grid_size(n_instants)
    poses = np.asarray(_poses_on_grid(traj, t0, t1, n))
    return np.linspace(float(t0), float(t1), n), poses


def rotation_angle(poses) -> np.ndarray:
    """Planar rotation angle θ of ``(m, 4, 4)`` poses, unwrapped along the axis."""
    poses = np.asarray(poses)
    return np.unwrap(np.arctan2(poses[..., 1, 0], poses[..., 0, 0]))


def rotation_spline(kf: sj.Keyframes, t) -> np.ndarray:
    """The clamped cubic spline through the keyframe angles θᵢ at tᵢ, end slopes ω_z.

    The paper's claim (§5) is that in the planar case every scheme's rotation
    is this curve. Keyframe angles are unwrapped; the end slopes are the z
    components of the end body twists (zero where an end twist is None).
    """
    tk = np.asarray(kf.times, dtype=np.float64)
    y = rotation_angle(kf.poses)
    m_start = 0.0 if kf.twist_start is None else float(kf.twist_start[2])
    m_end = 0.0 if kf.twist_end is None else float(kf.twist_end[2])
    h = np.diff(tk)
    d = np.diff(y) / h
    n = tk.shape[0]
    # Slopes m_i from C² continuity at interior knots (clamped ends).
    A = np.zeros((n, n))
    b = np.zeros(n)
    A[0, 0], b[0] = 1.0, m_start
    A[-1, -1], b[-1] = 1.0, m_end
    for i in range(1, n - 1):
        A[i, i - 1] = 1.0 / h[i - 1]
        A[i, i] = 2.0 * (1.0 / h[i - 1] + 1.0 / h[i])
        A[i, i + 1] = 1.0 / h[i]
        b[i] = 3.0 * (d[i - 1] / h[i - 1] + d[i] / h[i])
    m = np.linalg.solve(A, b)
    t = np.asarray(t, dtype=np.float64)
    k = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, n - 2)
    s = (t - tk[k]) / h[k]
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    return h00 * y[k] + h10 * h[k] * m[k] + h01 * y[k + 1] + h11 * h[k] * m[k + 1]


def _rectangle(poses) -> np.ndarray:
    """Corners ``(m, 5, 2)`` (closed) of the rectangle at each pose, in the plane."""
    a, b = RECT_SIZE[0] / 2, RECT_SIZE[1] / 2
    corners = np.array([[a, b], [-a, b], [-a, -b], [a, -b], [a, b]])
    poses = np.asarray(poses)
    R, p = poses[..., :2, :2], poses[..., :2, 3]
    return np.einsum("mij,kj->mki", R, corners) + p[:, None, :]


def figure1(
    path,
    trajectories: Mapping[str, sj.Trajectory],
    keyframes: sj.Keyframes,
    n_instants: int = N_INSTANTS,
) -> Path:
    """Draw the paper's Figure 1 to a PNG.

    One panel per entry of :data:`PANELS`, in the paper's order; a panel whose
    key is missing from ``trajectories`` shows a "not yet available" note. Each
    panel draws the rectangle (``RECT_SIZE``, centred at the body origin, along
    the body axes) at ``n_instants`` equally spaced times, the keyframe
    rectangles shaded, with equal aspect and the same limits on every panel.

    Args:
        path: where to write the PNG.
        trajectories: ``{panel key: Trajectory}``, keys from :data:`PANELS`.
        keyframes: the keyframes the trajectories interpolate.
        n_instants: rectangles drawn per motion.

    Returns:
        the path written.
    """
    if n_instants < 2:
        raise ValueError(f"figure1: n_instants must be at least 2, got {n_instants}")
    known = {key for key, _ in PANELS}
    unknown = set(trajectories) - known
    if unknown:
        raise ValueError(
            f"figure1: unknown trajectory keys {sorted(unknown)}; expected some of "
            f"{[key for key, _ in PANELS]}"
        )

    grid = {
        key: sample_poses(tr, keyframes, n_instants)[1]
        for key, tr in trajectories.items()
    }
    return _draw(path, grid, keyframes, n_instants)


def _draw(
    path, grid: Mapping[str, np.ndarray], keyframes: sj.Keyframes, n_instants: int
) -> Path:
    # Figure 1 from each motion's poses on its grid of sample_poses.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    key_rects = _rectangle(keyframes.poses)
    drawn = {
        key: (_rectangle(poses[::_SUBSTEPS]), poses[:, :2, 3])
        for key, poses in grid.items()
    }

    # Common limits: everything drawn on any panel, plus a margin.
    pts = np.concatenate(
        [key_rects.reshape(-1, 2)]
        + [np.concatenate([r.reshape(-1, 2), o]) for r, o in drawn.values()]
    )
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    margin = 0.06 * float(np.max(hi - lo))
    xlim = (lo[0] - margin, hi[0] + margin)
    ylim = (lo[1] - margin, hi[1] + margin)

    fig = Figure(figsize=(12, 7.4), dpi=130, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2, sharex=True, sharey=True).ravel()
    for ax, (key, title) in zip(axes, PANELS, strict=True):
        for rect in key_rects:
            ax.fill(
                rect[:, 0],
                rect[:, 1],
                facecolor="0.72",
                edgecolor="0.15",
                lw=1.2,
                zorder=1,
            )
        if key in drawn:
            rects, origin = drawn[key]
            ax.plot(
                origin[:, 0],
                origin[:, 1],
                color="tab:red",
                lw=0.9,
                ls="--",
                alpha=0.7,
                zorder=3,
            )
            for rect in rects:
                ax.plot(rect[:, 0], rect[:, 1], color="navy", lw=0.7, zorder=2)
        else:
            ax.text(
                0.5,
                0.8,
                _UNAVAILABLE,
                transform=ax.transAxes,
                ha="center",
                va="center",
                fontsize=13,
                color="0.35",
                style="italic",
                bbox={"boxstyle": "round,pad=0.6", "fc": "white", "ec": "0.6"},
                zorder=4,
            )
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=12)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.tick_params(labelsize=9)
        ax.label_outer()
        ax.grid(True, color="0.9", lw=0.6)
        ax.set_axisbelow(True)
    fig.suptitle(
        "Žefran & Kumar, Figure 1: a 4 × 2 rectangle through three keyframes (shaded), "
        f"drawn at {n_instants} instants; dashed: path of the body origin",
        fontsize=10,
    )
    path = Path(path)
    fig.savefig(path, format="png")
    return path


def run_demo(output: str, cache_dir: str | None = None) -> int:
    """Run the paper's example: print energies and θ deviations, write Figure 1.

    Enables float64 in JAX (a process-wide setting) before computing.

    Args:
        output: path of the PNG to write.
        cache_dir: the persistent compilation cache in use (None: off); the
            demo's program is also stored there, exported, so that a later
            run skips tracing it.

    Returns:
        0 (the exit status).
    """
    jax.config.update("jax_enable_x64", True)
    kf = paper_keyframes(jnp.float64)
    energies, grid, ok = _numbers(kf, cache_dir)
    screw_pb = float(energies.pop("screw")[0])

    print("Žefran & Kumar §5: the planar example, keyframes at t = 0, 1/2, 1")
    print()
    w = max(len(label) for label in _LABELS.values()) + 2
    columns = ("Park–Brockett (α=β=1)", "Klein form¹")
    header = f"{'energy ∫⟨A, A⟩ dt':<{w}}" + "".join(f"{c:>24}" for c in columns)
    print(header)
    print("─" * len(header))
    for key, _ in PANELS:
        cells = [f"{float(e):.6g}" for e in energies[key]]
        print(f"{_LABELS[key]:<{w}}" + "".join(f"{c:>24}" for c in cells))
    print("─" * len(header))
    print(
        "¹ ⟨A, A⟩_Klein = 2 A_ω·A_v, and planar motions have A_ω ∥ z ⟂ A_v: the Klein "
        "energy of every planar motion is identically 0."
    )
    print(
        "  The Park–Brockett geodesics have zero covariant acceleration on each "
        "segment: their\n  Park–Brockett energy is 0 up to the representation "
        "(16 Hermite sub-pieces per segment);\n  it counts the smooth segments "
        "only (the twist jumps at t = 1/2). The screw motions\n  between the "
        "same keyframes (the Klein form's geodesics,\n  sj.geodesic_path(kf, "
        f"sj.Klein())) have Park–Brockett energy {screw_pb:.6g}."
    )
    print()

    print(
        "rotation: max |θ(t) − θ_spline(t)| on [0, 1], θ_spline the clamped cubic "
        "spline\nthrough (0, 0), (1/2, −1), (1, π/3) with end slopes −1, 2. The paper: "
        "every scheme\nhas this rotation (not the geodesic path, which ignores the end "
        "twists)."
    )
    t = np.linspace(float(kf.times[0]), float(kf.times[-1]), _grid_size(N_INSTANTS))
    for key, _ in PANELS:
        dev = np.max(np.abs(rotation_angle(grid[key]) - rotation_spline(kf, t)))
        print(f"  {_LABELS[key]:<{w}}{dev:>20.3e}")
    for key, good in ok.items():
        if not bool(good):
            print(
                f"  warning: {_LABELS[key]}: invalid input or no convergence reported"
            )
    print()

    path = _draw(output, grid, kf, N_INSTANTS)
    print(f"wrote {path}")
    return 0
