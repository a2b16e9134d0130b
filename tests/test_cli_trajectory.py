"""``se3jax interpolate`` on TUM, EuRoC CSV and KITTI files, with evo as the client.

Files we write are read by ``evo.tools.file_interface`` with the same stamps
and poses; files evo writes are read by us. Keyframes carry EuRoC-like epoch
stamps (≈ 1.4e9 s), sampled at 200 Hz, so that a time base that lost digits
would show. The exp-map spline is used where the method does not matter (it
compiles in seconds, and every method passes through its keyframes).
"""

import json
import math
import time

import numpy as np
import pytest

pytest.importorskip("evo")
from evo.core.trajectory import PosePath3D, PoseTrajectory3D
from evo.tools import file_interface as evo_io

from se3jax.cli._batch import Progress
from se3jax.cli._io_traj import (
    format_stamp,
    guess_format,
    read_stamps,
    read_trajectory,
    write_trajectory,
)
from se3jax.cli._main import kitti_times_path, main

EPOCH_NS = 1_403_636_579_763_555_584  # a EuRoC MH_01 stamp
N = 7  # keyframes, 10 Hz
KEY_STEP_NS = 100_000_000
RATE_NS = 5_000_000  # 200 Hz


def _random_poses(n, seed=0, noise=0.0):
    rng = np.random.default_rng(seed)
    v = np.cumsum(0.25 * rng.normal(size=(n, 3)), 0)
    theta = np.linalg.norm(v, axis=1, keepdims=True)
    k = v / np.maximum(theta, 1e-300)
    K = np.zeros((n, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K -= np.swapaxes(K, 1, 2)
    s, c = np.sin(theta)[:, :, None], np.cos(theta)[:, :, None]
    R = np.eye(3) + s * K + (1 - c) * K @ K
    poses = np.zeros((n, 4, 4))
    poses[:, :3, :3] = R + noise * rng.normal(size=R.shape)
    poses[:, :3, 3] = np.cumsum(0.3 * rng.normal(size=(n, 3)), 0)
    poses[:, 3, 3] = 1.0
    return poses


@pytest.fixture(scope="module")
def keyframes():
    stamps = EPOCH_NS + KEY_STEP_NS * np.arange(N, dtype=np.int64)
    return stamps, _random_poses(N)


@pytest.fixture(scope="module")
def imu_csv(tmp_path_factory, keyframes):
    """A EuRoC ``imu0/data.csv``-like file: 200 Hz stamps (ns) reaching past the
    keyframes at both ends."""
    stamps, _ = keyframes
    grid = np.arange(stamps[0] - 10 * RATE_NS, stamps[-1] + 10 * RATE_NS + 1, RATE_NS)
    path = tmp_path_factory.mktemp("imu") / "data.csv"
    rows = ["#timestamp [ns],w_x,w_y,w_z,a_x,a_y,a_z"]
    rows += [f"{s},0.1,0.2,0.3,0,0,9.81" for s in grid]
    path.write_text("\n".join(rows) + "\n")
    return path, grid


def _run(*argv):
    return main(["interpolate", *map(str, argv), "-q", "--no-cache"])


def _evo_read(path, fmt, times=None):
    if fmt == "tum":
        return evo_io.read_tum_trajectory_file(str(path))
    if fmt == "euroc":
        return evo_io.read_euroc_csv_trajectory(str(path))
    traj = evo_io.read_kitti_poses_file(str(path))
    return traj, np.loadtxt(times)


@pytest.mark.parametrize("out_fmt", ["tum", "euroc", "kitti"])
def test_keyframes_reproduced_at_200_hz_and_evo_reads_it(
    tmp_path, keyframes, imu_csv, out_fmt
):
    stamps, poses = keyframes
    src = tmp_path / "keyframes.txt"
    write_trajectory(src, "tum", stamps, poses)
    assert guess_format(src) == "tum"
    imu, grid = imu_csv
    out = (
        tmp_path / {"tum": "out.tum", "euroc": "out.csv", "kitti": "out.kitti"}[out_fmt]
    )
    assert _run(src, "-o", out, "--at", imu) == 0
    inside = grid[(grid >= stamps[0]) & (grid <= stamps[-1])]

    # Our own reader: exact stamps, keyframes at their stamps.
    mine = read_trajectory(
        out, out_fmt, kitti_times_path(out) if out_fmt == "kitti" else None
    )
    # (KITTI: its times file, seconds with 9 decimals.)
    np.testing.assert_array_equal(mine.stamps, inside)
    at_key = np.searchsorted(inside, stamps)
    np.testing.assert_array_equal(inside[at_key], stamps)
    np.testing.assert_allclose(mine.poses[at_key], poses, atol=1e-9)

    # evo: the same stamps (as float64 seconds) and poses.
    if out_fmt == "kitti":
        traj, times = _evo_read(out, out_fmt, kitti_times_path(out))
        assert isinstance(traj, PosePath3D)
        np.testing.assert_allclose(times, inside * 1e-9, rtol=0, atol=1e-6)
    else:
        traj = _evo_read(out, out_fmt)
        assert isinstance(traj, PoseTrajectory3D)
        np.testing.assert_allclose(traj.timestamps, inside * 1e-9, rtol=0, atol=1e-6)
    evo_poses = np.asarray(traj.poses_se3)
    assert evo_poses.shape == (inside.shape[0], 4, 4)
    np.testing.assert_allclose(evo_poses[at_key], poses, atol=1e-9)
    np.testing.assert_allclose(evo_poses, mine.poses, atol=1e-12)


def test_euroc_velocity_column_is_the_world_velocity(tmp_path, keyframes):
    stamps, poses = keyframes
    src = tmp_path / "gt.csv"
    write_trajectory(src, "euroc", stamps, poses)
    out = tmp_path / "dense.csv"
    assert _run(src, "-o", out, "--rate", 200) == 0
    rows = np.loadtxt(out, delimiter=",", comments="#", dtype=np.float64)
    s = read_trajectory(out, "euroc").stamps
    assert s[0] == stamps[0] and s[-1] == stamps[-1]
    np.testing.assert_array_equal(np.diff(s), RATE_NS)
    # v_RS_R: the world velocity R v of the library's own spline.
    import jax.numpy as jnp

    import se3jax as sj

    kf = sj.Keyframes(jnp.asarray(poses), jnp.asarray((stamps - stamps[0]) * 1e-9))
    tr = sj.expmap_spline(kf, chart="local")  # the default for trajectory files
    t = jnp.asarray((s - stamps[0]) * 1e-9)
    g, V = np.asarray(tr.pose(t)), np.asarray(tr.twist(t))
    np.testing.assert_allclose(rows[:, 1:4], g[:, :3, 3], atol=1e-12)
    np.testing.assert_allclose(
        rows[:, 8:11], np.einsum("kij,kj->ki", g[:, :3, :3], V[:, 3:]), atol=1e-10
    )


@pytest.mark.parametrize("fmt", ["tum", "kitti"])
def test_files_evo_writes_are_read(tmp_path, keyframes, fmt):
    stamps, poses = keyframes
    seconds = stamps * 1e-9  # evo holds float64 seconds
    path = tmp_path / f"evo.{fmt}"
    if fmt == "tum":
        traj = PoseTrajectory3D(poses_se3=list(poses), timestamps=seconds)
        evo_io.write_tum_trajectory_file(str(path), traj)
        got = read_trajectory(path, "tum")
        np.testing.assert_allclose(got.stamps * 1e-9, seconds, rtol=0, atol=1e-6)
        ref = np.asarray(evo_io.read_tum_trajectory_file(str(path)).poses_se3)
    else:
        evo_io.write_kitti_poses_file(str(path), PosePath3D(poses_se3=list(poses)))
        times = tmp_path / "times.txt"
        np.savetxt(times, 0.1 * np.arange(N))
        got = read_trajectory(path, "kitti", times)
        np.testing.assert_array_equal(got.stamps, KEY_STEP_NS * np.arange(N))
        ref = np.asarray(evo_io.read_kitti_poses_file(str(path)).poses_se3)
    # evo writes ~ 9 significant digits: what it reads back, projected onto SO(3).
    np.testing.assert_allclose(got.poses, ref, atol=1e-8)
    np.testing.assert_allclose(got.poses, poses, atol=1e-6)
    # And the command line takes it.
    out = tmp_path / "out.npz"
    extra = ["--times", times] if fmt == "kitti" else []
    assert _run(path, "-o", out, *extra) == 0
    with np.load(out) as z:
        np.testing.assert_allclose(
            z["set0/poses"][[0, -1]], got.poses[[0, -1]], atol=1e-9
        )


def test_kitti_rotations_are_projected_with_one_note(tmp_path, capsys):
    noisy = _random_poses(N, noise=1e-6)
    path = tmp_path / "seq.txt"
    path.write_text(
        "\n".join(" ".join(f"{x:.6e}" for x in m.reshape(12)) for m in noisy[:, :3])
        + "\n"
    )
    times = tmp_path / "times.txt"
    times.write_text("".join(f"{0.1 * k:e}\n" for k in range(N)))
    assert guess_format(path) == "kitti"
    got = read_trajectory(path, "kitti", times)
    R = got.poses[:, :3, :3]
    np.testing.assert_allclose(
        np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-14
    )
    assert got.adjusted == N and 1e-7 < got.deviation < 1e-4
    out = tmp_path / "dense.txt"
    code = main(
        ["interpolate", str(path), "-o", str(out), "--times", str(times), "--no-cache"]
    )
    assert code == 0
    err = capsys.readouterr().err
    assert err.count("note:") == 1
    assert f"{N} of {N} rotation blocks were not orthonormal" in err
    assert "projected onto SO(3)" in err
    assert kitti_times_path(out).is_file()  # KITTI output: poses, times beside


BAD_LINES = {
    "too few fields": (
        "tum",
        "1403636579.8 1 2 3 0 0 0\n",
        "has 7 fields; TUM lines have 8",
    ),
    "not a number": (
        "tum",
        "1403636579.8 1 2 x 0 0 0 1\n",
        "field 4 ('x') is not a number",
    ),
    "zero quaternion": (
        "tum",
        "1403636579.8 1 2 3 0 0 0 0\n",
        "the quaternion is zero",
    ),
    "time not increasing": (
        "tum",
        "1403636579.7 1 2 3 0 0 0 1\n",
        "the time 1403636579.7 is not after the previous line's",
    ),
    "bad stamp": ("euroc", "14036x,1,2,3,1,0,0,0\n", "the timestamp '14036x' is not"),
    "not a rotation": (
        "kitti",
        "1 0 0 0 0 2 0 0 0 0 1 0\n",
        "the rotation block is not a rotation",
    ),
}


@pytest.mark.parametrize("case", BAD_LINES)
def test_malformed_line_is_named_and_nothing_is_written(tmp_path, capsys, case):
    fmt, bad, message = BAD_LINES[case]
    good = {
        "tum": ["1403636579.5 0 0 0 0 0 0 1\n", "1403636579.75 1 0 0 0 0 0 1\n"],
        "euroc": [
            "#timestamp [ns],x,y,z,qw,qx,qy,qz\n",
            "1403636579500000000,0,0,0,1,0,0,0\n",
            "1403636579750000000,1,0,0,1,0,0,0\n",
        ],
        "kitti": ["1 0 0 0 0 1 0 0 0 0 1 0\n", "1 0 0 1 0 1 0 0 0 0 1 0\n"],
    }[fmt]
    tail = {
        "tum": "1403636580.5 2 0 0 0 0 0 1\n",
        "euroc": "1403636580500000000,2,0,0,1,0,0,0\n",
        "kitti": "1 0 0 2 0 1 0 0 0 0 1 0\n",
    }[fmt]
    path = tmp_path / {"tum": "kf.tum", "euroc": "kf.csv", "kitti": "kf.kitti"}[fmt]
    path.write_text("".join(good) + bad + tail)
    line = len(good) + 1
    argv = [path, "-o", tmp_path / "out.tum", "--num-times", 5]
    if fmt == "kitti":
        times = tmp_path / "t.txt"
        times.write_text("0\n1\n2\n3\n")
        argv += ["--times", times]
    assert main(["interpolate", *map(str, argv), "--no-cache"]) == 1
    err = capsys.readouterr().err
    assert f"{path}:{line}: " in err and message in err, err
    assert not (tmp_path / "out.tum").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_usage_errors(tmp_path, keyframes, capsys):
    stamps, poses = keyframes
    kitti = tmp_path / "k.kitti"
    write_trajectory(kitti, "kitti", stamps, poses)
    with pytest.raises(SystemExit) as e:
        _run(kitti, "-o", tmp_path / "o.tum")
    assert e.value.code == 2
    assert "a KITTI file holds no times" in capsys.readouterr().err
    tum = tmp_path / "k.tum"
    write_trajectory(tum, "tum", stamps, poses)
    for argv, message in [
        (["--times", tum], "--times FILE gives the keyframe times of KITTI input"),
        (["--rate", "-3"], "--rate must be a positive number"),
        (["--at", "nowhere.txt"], "--at takes numbers or one existing file"),
    ]:
        with pytest.raises(SystemExit) as e:
            _run(tum, "-o", tmp_path / "o.tum", *argv)
        assert e.value.code == 2
        assert message in capsys.readouterr().err


def test_explicit_times_outside_are_refused_and_file_stamps_skipped(
    tmp_path, keyframes, capsys
):
    stamps, poses = keyframes
    src = tmp_path / "k.tum"
    write_trajectory(src, "tum", stamps, poses)
    first = format_stamp(stamps[0], "tum")
    out = tmp_path / "o.tum"
    assert _run(src, "-o", out, "--at", "1403636579.0") == 1
    assert "--at 1403636579.0 lies outside" in capsys.readouterr().err
    assert not out.exists()
    # Numbers as decimals: exact at the nanosecond, whatever the epoch.
    assert _run(src, "-o", out, "--at", first, "1403636579.800000001") == 0
    np.testing.assert_array_equal(
        read_trajectory(out, "tum").stamps, [stamps[0], 1403636579800000001]
    )
    stamp_file = tmp_path / "cam.txt"
    stamp_file.write_text("1403636579.0\n" + first + "\n1403636590.0\n")
    assert (
        main(
            [
                "interpolate",
                str(src),
                "-o",
                str(out),
                "--at",
                str(stamp_file),
                "--no-cache",
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "2 of 3 stamps of" in err and "were skipped" in err
    np.testing.assert_array_equal(read_stamps(out), [stamps[0]])


def test_many_sets_to_a_trajectory_file_is_refused(tmp_path, capsys):
    sets = [
        {
            "times": [0.0, 1.0],
            "quaternions": [[1, 0, 0, 0]] * 2,
            "translations": [[0, 0, 0], [1, 0, 0]],
        }
    ] * 2
    src = tmp_path / "sets.json"
    src.write_text(json.dumps({"sets": sets}))
    assert _run(src, "-o", tmp_path / "o.tum") == 1
    assert (
        "holds 2 sets, but a TUM file holds one trajectory" in capsys.readouterr().err
    )


def test_read_stamps_units(tmp_path):
    plain = tmp_path / "times.txt"
    plain.write_text("# seconds\n1403636579.763555584\n1403636579.8\n")
    np.testing.assert_array_equal(read_stamps(plain), [EPOCH_NS, 1403636579800000000])
    csv_file = tmp_path / "data.csv"
    csv_file.write_text(
        "#timestamp [ns],filename\n1403636579763555584,a.png\n1403636579813555584,b.png\n"
    )
    np.testing.assert_array_equal(
        read_stamps(csv_file), [EPOCH_NS, EPOCH_NS + 50_000_000]
    )
    assert format_stamp(EPOCH_NS, "tum") == "1403636579.763555584"
    assert format_stamp(-1_500_000_000, "tum") == "-1.500000000"
    assert math.isclose(float(format_stamp(EPOCH_NS, "tum")), EPOCH_NS * 1e-9)


def test_progress_ticks_on_a_terminal():
    class Tty:
        def __init__(self):
            self.text = ""

        def write(self, s):
            self.text += s

        def flush(self):
            pass

    stream = Tty()
    p = Progress(1, True, stream)
    p.show("n=2000")
    time.sleep(1.2)  # the ticker redraws twice a second
    p.advance(1)
    p.close()
    frames = stream.text.split("\r")
    assert len(frames) >= 4 and "n=2000" in frames[-1] and "1/1 sets" in frames[-1]
    assert stream.text.endswith("\n")
