"""``se3jax interpolate`` on real files: outputs against the library, bad input.

Most tests call :func:`se3jax.cli._main.main` in-process (the batched solvers are
cached per configuration, so the expmap compile is paid once); one runs the
installed console script. Keyframe sets are small (n = 3) so each method
compiles once per shape in a few seconds; min-accel is marked slow.
"""

import csv
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import se3jax as sj
from se3jax.cli._io import rotations_from_quaternions
from se3jax.cli._io_write import CSV_COLUMNS, quaternions_from_rotations
from se3jax.cli._main import main

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


# --- keyframe sets --------------------------------------------------------------


def _pose(axis, angle, p) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.array(sj.lie.exp(np.concatenate([angle * axis, p])))


def _sets() -> list[dict]:
    """Three n = 3 spatial sets: two with end twists, one without (two groups)."""
    a = {
        "name": "arm",
        "times": [0.0, 1.0, 2.0],
        "poses": [
            _pose([0, 0, 1], 0.0, [0, 0, 0]),
            _pose([1, 1, 0], 0.9, [1, 2, 0]),
            _pose([0, 1, 1], 1.6, [3, 1, 1]),
        ],
        "twist_start": [0.0, 0.0, 1.0, 1.0, 0.0, 0.0],
        "twist_end": [0.5, 0.0, 0.0, 1.0, 0.5, 0.0],
    }
    b = {
        "name": "drone",
        "times": [0.0, 1.0, 2.5],
        "poses": [
            _pose([1, 0, 0], 0.3, [1, -1, 0]),
            _pose([0, 1, 0], 1.2, [0, 2, 1]),
            _pose([1, 2, 3], 2.0, [-1, 3, 2]),
        ],
    }
    c = {
        "name": "cam",
        "times": [1.0, 2.0, 3.0],
        "poses": [
            _pose([0, 0, 1], 0.5, [0, 0, 1]),
            _pose([0, 1, 0], 0.7, [2, 0, 1]),
            _pose([1, 0, 0], 1.0, [4, 1, 0]),
        ],
        "twist_start": [0.0, 0.3, 0.0, 2.0, 0.0, 0.0],
        "twist_end": [0.0, 0.0, -0.2, 1.5, 0.5, 0.0],
    }
    return [a, b, c]


def _as_quaternions(s: dict) -> dict:
    """The same set with quaternion (w, x, y, z) + translation poses."""
    out = {k: v for k, v in s.items() if k != "poses"}
    P = np.asarray(s["poses"])
    out["quaternions"] = quaternions_from_rotations(P[:, :3, :3])
    out["translations"] = P[:, :3, 3]
    return out


def _jsonable(s: dict) -> dict:
    return {k: np.asarray(v).tolist() if k != "name" else v for k, v in s.items()}


def _write_json(path: Path, sets: list[dict]) -> Path:
    path.write_text(json.dumps({"sets": [_jsonable(s) for s in sets]}))
    return path


def _write_npz(path: Path, sets: list[dict]) -> Path:
    arrays = {}
    for i, s in enumerate(sets):
        for k, v in s.items():
            arrays[f"set{i}/{k}"] = np.asarray(v) if k != "name" else np.array(v)
    np.savez(path, **arrays)
    return path


def _keyframes(s: dict) -> sj.Keyframes:
    def arr(key):
        return None if key not in s else np.asarray(s[key], np.float64)

    return sj.Keyframes(
        arr("poses"), arr("times"), arr("twist_start"), arr("twist_end")
    )


def _ls(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# --- good files ------------------------------------------------------------------


def test_no_arguments_explains_itself(capsys):
    assert main(["interpolate"]) == 0
    out = capsys.readouterr().out
    for word in ("usage:", "JSON", "NPZ", "quaternions", "translations", "--method"):
        assert word in out
    assert ",".join(CSV_COLUMNS) in out


def test_json_poses_to_npz_matches_expmap_spline(tmp_path, capsys):
    sets = _sets()
    src = _write_json(tmp_path / "in.json", sets)
    out, png = tmp_path / "out.npz", tmp_path / "frames.png"
    assert main(["interpolate", str(src), "-o", str(out), "--plot", str(png)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    assert _ls(tmp_path) == ["frames.png", "in.json", "out.npz"]  # no temp files
    with np.load(out) as z:
        assert list(z["names"]) == ["arm", "drone", "cam"]
        assert str(z["method"]) == "expmap" and str(z["metric"]) == "park-brockett"
        for i, s in enumerate(sets):
            traj = sj.expmap_spline(_keyframes(s))
            t = z[f"set{i}/times"]
            np.testing.assert_allclose(
                t, np.linspace(s["times"][0], s["times"][-1], 101)
            )
            np.testing.assert_allclose(z[f"set{i}/poses"], traj.pose(t), atol=1e-10)
            np.testing.assert_allclose(z[f"set{i}/twists"], traj.twist(t), atol=1e-9)
            # Keyframes are hit at their times.
            np.testing.assert_allclose(
                z[f"set{i}/poses"][[0, -1]], np.asarray(s["poses"])[[0, -1]], atol=1e-10
            )
            np.testing.assert_allclose(
                z[f"set{i}/energy"], traj.energy(sj.ParkBrockett()), rtol=1e-9
            )
    data = png.read_bytes()
    assert data[:8] == PNG_SIGNATURE and len(data) > 20_000


def test_quaternions_to_csv_at_times(tmp_path):
    sets = [_as_quaternions(s) for s in _sets()]
    src = _write_json(tmp_path / "in.json", sets)
    out = tmp_path / "out.csv"
    times = [1.0, 1.25, 1.5, 2.0]  # inside every set's span
    rc = main(
        ["interpolate", str(src), "-o", str(out), "--times", *map(str, times), "-q"]
    )
    assert rc == 0
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == CSV_COLUMNS
    body = rows[1:]
    assert [r[0] for r in body] == [n for n in ("arm", "drone", "cam") for _ in times]
    for k, s in enumerate(_sets()):
        traj = sj.expmap_spline(_keyframes(s))
        block = np.array([[float(x) for x in r[1:]] for r in body[4 * k : 4 * k + 4]])
        np.testing.assert_allclose(block[:, 0], times)
        q, p, V = block[:, 1:5], block[:, 5:8], block[:, 8:14]
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
        ref = np.asarray(traj.pose(np.asarray(times)))
        np.testing.assert_allclose(
            rotations_from_quaternions(q), ref[:, :3, :3], atol=1e-10
        )
        np.testing.assert_allclose(p, ref[:, :3, 3], atol=1e-10)
        np.testing.assert_allclose(V, traj.twist(np.asarray(times)), atol=1e-9)


def test_npz_layouts_geodesic(tmp_path):
    """Per-set and flat NPZ input, 4x4 and quaternion poses, give the same output."""
    sets = _sets()
    per_set = _write_npz(tmp_path / "per_set.npz", [sets[1], _as_quaternions(sets[0])])
    flat = tmp_path / "flat.npz"
    np.savez(
        flat,
        names=np.array(["drone", "arm"]),
        times=np.stack([sets[1]["times"], sets[0]["times"]]),
        poses=np.stack([sets[1]["poses"], sets[0]["poses"]]),
    )
    outs = []
    for src in (per_set, flat):
        out = tmp_path / f"{src.stem}_out.npz"
        assert (
            main(
                [
                    "interpolate",
                    str(src),
                    "-o",
                    str(out),
                    "--method",
                    "geodesic",
                    "--num-times",
                    "7",
                    "-q",
                ]
            )
            == 0
        )
        outs.append(out)
    with np.load(outs[0]) as z0, np.load(outs[1]) as z1:
        assert list(z0["names"]) == list(z1["names"]) == ["drone", "arm"]
        for i, s in enumerate([sets[1], sets[0]]):
            traj = sj.geodesic_path(_keyframes(s))
            t = z0[f"set{i}/times"]
            assert t.shape == (7,)
            np.testing.assert_allclose(z0[f"set{i}/poses"], traj.pose(t), atol=1e-10)
            np.testing.assert_allclose(
                z1[f"set{i}/poses"], z0[f"set{i}/poses"], atol=1e-10
            )


def test_metric_file_energy(tmp_path):
    """--metric FILE: a rigid body's inertia; the energy is reported under it."""
    body = {
        "mass": 2.0,
        "inertia_com": np.diag([0.1, 0.2, 0.3]).tolist(),
        "com": [0.3, 0.0, 0.1],
    }
    metric = tmp_path / "body.json"
    metric.write_text(json.dumps(body))
    sets = _sets()[:1]
    src = _write_json(tmp_path / "in.json", sets)
    out = tmp_path / "out.npz"
    assert (
        main(["interpolate", str(src), "-o", str(out), "--metric", str(metric), "-q"])
        == 0
    )
    W = sj.LeftInvariant.spatial_inertia(2.0, np.diag([0.1, 0.2, 0.3]), [0.3, 0.0, 0.1])
    with np.load(out) as z:
        ref = sj.expmap_spline(_keyframes(sets[0])).energy(W)
        np.testing.assert_allclose(z["set0/energy"], ref, rtol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("coupled", "scheme"), [(False, None), (True, None), (False, "quintic")]
)
def test_min_accel_matches_library(tmp_path, coupled, scheme):
    sets = _sets()[:1]
    src = _write_json(tmp_path / "in.json", sets)
    out = tmp_path / "out.npz"
    args = ["interpolate", str(src), "-o", str(out), "--method", "min-accel"]
    args += ["--coupled"] if coupled else []
    args += ["--scheme", scheme] if scheme else []
    assert main([*args, "--samples-per-segment", "4", "-q"]) == 0
    traj = sj.min_accel(
        _keyframes(sets[0]),
        sj.ParkBrockett(),
        scheme=scheme or "hermite",
        samples_per_segment=4,
        decouple=False if coupled else None,
    )
    method = "min_accel-" + ((scheme or "hermite") if coupled else "split")
    assert traj.method == method
    with np.load(out) as z:
        t = z["set0/times"]
        np.testing.assert_allclose(z["set0/poses"], traj.pose(t), atol=1e-7)
        np.testing.assert_allclose(z["set0/twists"], traj.twist(t), atol=1e-6)
        # The reported energy is the continuous trajectory's (16-point quadrature),
        # the solver's its discrete energy (3 points per step, O(h⁶): 6.8e-6
        # relative here at m = 4).
        np.testing.assert_allclose(
            z["set0/energy"], traj.energy(sj.ParkBrockett()), rtol=1e-8
        )
        np.testing.assert_allclose(z["set0/energy"], traj.info["energy"], rtol=3e-5)
        assert bool(z["set0/converged"])
        assert int(z["set0/iterations"]) >= 1


@pytest.mark.slow
def test_min_jerk_matches_library(tmp_path):
    sets = _sets()[:1]
    src = _write_json(tmp_path / "in.json", sets)
    out = tmp_path / "out.npz"
    args = ["interpolate", str(src), "-o", str(out), "--method", "min-jerk", "-q"]
    assert main(args) == 0
    traj = sj.min_jerk(_keyframes(sets[0]))
    assert traj.method == "min_jerk-split"
    with np.load(out) as z:
        t = z["set0/times"]
        np.testing.assert_allclose(z["set0/poses"], traj.pose(t), atol=1e-7)
        np.testing.assert_allclose(z["set0/twists"], traj.twist(t), atol=1e-6)
        np.testing.assert_allclose(
            z["set0/jerk_energy"], traj.info["energy"], rtol=1e-6
        )
        np.testing.assert_allclose(
            z["set0/energy"], traj.energy(sj.ParkBrockett()), rtol=1e-8
        )
        assert bool(z["set0/converged"])


# --- malformed files --------------------------------------------------------------


def _bad(mutate):
    sets = _sets()
    mutate(sets[1])
    return sets


def _nonorthonormal(s):
    s["poses"][1] = s["poses"][1].copy()
    s["poses"][1][0, 0] += 1e-3


def _quaternions_only(s):
    q = _as_quaternions(s)
    s.clear()
    s.update({k: v for k, v in q.items() if k != "translations"})


MALFORMED = {
    "bad field": (lambda s: s.update(twist_middle=[0.0] * 6), "'twist_middle'"),
    "not numbers": (lambda s: s.update(times=["0", 1.0, 2.5]), "'times'"),
    "wrong shape": (
        lambda s: s.update(poses=[p[:3] for p in s["poses"]]),
        "'poses' must have shape (3, 4, 4)",
    ),
    "twist shape": (
        lambda s: s.update(twist_end=[1.0, 2.0, 3.0]),
        "'twist_end' must have shape (6,)",
    ),
    "non-increasing times": (
        lambda s: s.update(times=[0.0, 1.0, 1.0]),
        "'times' must be strictly increasing",
    ),
    "non-orthonormal rotation": (
        _nonorthonormal,
        "'poses' must have orthonormal rotation blocks: poses[1]",
    ),
    "missing field": (lambda s: s.pop("times"), "'times' is missing"),
    "quaternion without translation": (_quaternions_only, "'translations' is missing"),
    "not finite": (
        lambda s: s["poses"][2].__setitem__((0, 3), np.nan),
        "'poses' must be finite",
    ),
}


@pytest.mark.parametrize("fmt", ["json", "npz"])
@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_names_set_and_field(tmp_path, capsys, case, fmt):
    mutate, expected = MALFORMED[case]
    if fmt == "npz" and case == "not numbers":
        pytest.skip("NPZ arrays of strings are a dtype error, tested below")
    sets = _bad(mutate)
    src = (_write_json if fmt == "json" else _write_npz)(tmp_path / f"in.{fmt}", sets)
    out, png = tmp_path / "out.npz", tmp_path / "out.png"
    assert main(["interpolate", str(src), "-o", str(out), "--plot", str(png)]) == 1
    err = capsys.readouterr().err
    assert "set 1 ('drone')" in err, err
    assert expected in err, err
    assert _ls(tmp_path) == [src.name]  # nothing written, no temporary left


def test_npz_string_times(tmp_path, capsys):
    sets = _sets()
    src = _write_npz(tmp_path / "in.npz", sets)
    arrays = dict(np.load(src))
    arrays["set2/times"] = np.array(["0", "1", "2"])
    np.savez(src, **arrays)
    assert main(["interpolate", str(src), "-o", str(tmp_path / "o.csv")]) == 1
    err = capsys.readouterr().err
    assert "set 2 ('cam'): field 'times' must be a numeric array" in err
    assert _ls(tmp_path) == ["in.npz"]


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (None, "cannot read"),
        (b"{ not json", "not valid JSON"),
        (b"PK\x03\x04garbage", "not a readable NPZ archive"),
        (b'{"sets": []}', "'sets' must be a non-empty list"),
        (b'{"keyframes": []}', 'top level must be an object {"sets"'),
    ],
    ids=["missing", "not-json", "broken-zip", "no-sets", "wrong-top"],
)
def test_unreadable_file(tmp_path, capsys, content, expected):
    src = tmp_path / "in.json"
    if content is not None:
        src.write_bytes(content)
    out = tmp_path / "out.csv"
    assert main(["interpolate", str(src), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert str(src) in err and expected in err, err
    assert not out.exists()


def test_failed_solve_leaves_previous_output(tmp_path, capsys):
    """A set the global chart cannot represent: named, and the old output is kept."""
    sets = _sets()
    sets[2]["poses"][1] = _pose([0, 0, 1], 2.5, [2, 0, 1])
    sets[2]["poses"][2] = _pose([0, 0, 1], 4.5, [4, 1, 0])  # 4 rad past pose 0
    src = _write_json(tmp_path / "in.json", sets)
    out = tmp_path / "out.npz"
    out.write_bytes(b"previous result")
    assert main(["interpolate", str(src), "-o", str(out), "-q"]) == 1
    err = capsys.readouterr().err
    assert "set 2 ('cam')" in err and "--method expmap" in err, err
    assert out.read_bytes() == b"previous result"
    assert _ls(tmp_path) == ["in.json", "out.npz"]


def test_bad_metric_file(tmp_path, capsys):
    metric = tmp_path / "w.json"
    metric.write_text(json.dumps({"W": (-np.eye(6)).tolist()}))
    src = _write_json(tmp_path / "in.json", _sets())
    assert (
        main(
            [
                "interpolate",
                str(src),
                "-o",
                str(tmp_path / "o.npz"),
                "--metric",
                str(metric),
            ]
        )
        == 1
    )
    assert "positive definite" in capsys.readouterr().err
    assert not (tmp_path / "o.npz").exists()


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (["--method", "spline"], "invalid choice"),
        (["--metric", "klein"], "--metric klein needs --method min-accel"),
        (["--samples-per-segment", "4"], "--method min-accel or min-jerk only"),
        (["--coupled"], "--coupled applies to --method min-accel or min-jerk only"),
        (
            ["--method", "min-jerk", "--scheme", "quintic"],
            "--scheme applies to --method min-accel only",
        ),
        (["--scheme", "quintic"], "--scheme applies to --method min-accel only"),
        (["-o", "out.dat"], "must end in .npz, .csv, .tum, .txt or .kitti"),
    ],
)
def test_usage_errors(tmp_path, capsys, extra, expected):
    src = _write_json(tmp_path / "in.json", _sets())
    args = ["interpolate", str(src)]
    if "-o" not in extra:
        args += ["-o", str(tmp_path / "out.npz")]
    with pytest.raises(SystemExit) as exc:
        main(args + extra)
    assert exc.value.code == 2
    assert expected in capsys.readouterr().err


# --- the console script -------------------------------------------------------------


def test_console_script(tmp_path):
    exe = shutil.which("se3jax", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip("the se3jax console script is not installed (pip install -e .)")
    src = _write_json(tmp_path / "in.json", _sets()[:1])
    out = tmp_path / "out.csv"
    run = subprocess.run(
        [
            exe,
            "interpolate",
            str(src),
            "-o",
            str(out),
            "--method",
            "geodesic",
            "--num-times",
            "3",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    rows = out.read_text().splitlines()
    assert len(rows) == 1 + 3 and rows[1].startswith("arm,0.0,")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"sets": [{"times": [0, 1]}]}))
    run = subprocess.run(
        [exe, "interpolate", str(bad), "-o", str(tmp_path / "bad.csv")],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert run.returncode == 1
    assert "set 0: field 'poses' is missing" in run.stderr
    assert not (tmp_path / "bad.csv").exists()
    assert math.isfinite(float(rows[-1].split(",")[1]))


# --- the persistent compilation cache ---------------------------------------------

_CACHE_PROBE = """
import sys, jax
from se3jax.cli._main import enable_compilation_cache
print(enable_compilation_cache(sys.argv[1] == "off"))
print(jax.config.jax_compilation_cache_dir)
"""


@pytest.mark.parametrize(
    ("env", "flag", "expected"),
    [
        ({}, "on", "xdg/se3jax/jax"),
        ({"SE3JAX_NO_CACHE": "1"}, "on", None),
        ({"SE3JAX_NO_CACHE": "0"}, "on", "xdg/se3jax/jax"),
        ({}, "off", None),
        ({"JAX_COMPILATION_CACHE_DIR": "mine"}, "on", "mine"),
    ],
    ids=["default", "env-opt-out", "env-zero", "flag-opt-out", "user-cache-kept"],
)
def test_command_line_compilation_cache(tmp_path, env, flag, expected):
    # A fresh process: JAX reads its cache settings once.
    base = {k: v for k, v in os.environ.items() if "CACHE" not in k}
    base.update({"XDG_CACHE_HOME": str(tmp_path / "xdg"), "JAX_PLATFORMS": "cpu"})
    for k, v in env.items():
        base[k] = str(tmp_path / v) if k == "JAX_COMPILATION_CACHE_DIR" else v
    out = subprocess.run(
        [sys.executable, "-c", _CACHE_PROBE, flag],
        capture_output=True,
        text=True,
        env=base,
        check=True,
    ).stdout.split("\n")
    if expected is None:
        assert out[0] == "None" and out[1] in ("None", ""), out
    else:
        assert out[0] == out[1] == str(tmp_path / expected), out
