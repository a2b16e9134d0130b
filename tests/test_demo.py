"""The ``se3jax demo`` command, its Figure-1 picture and scripts/figure1.py."""

import math
import re
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import se3jax as sj
from se3jax.cli import _demo
from se3jax.cli._main import main

ROOT = Path(__file__).resolve().parents[1]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MIN_PNG_BYTES = 20_000
_NUMBER = re.compile(
    r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|nan|inf", re.IGNORECASE
)


def _check_png(path: Path) -> None:
    assert path.is_file()
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > MIN_PNG_BYTES
    # IHDR: width and height of a real picture, not a stub.
    width, height = (
        int.from_bytes(data[16:20], "big"),
        int.from_bytes(data[20:24], "big"),
    )
    assert width >= 600 and height >= 400


def _table_rows(out: str) -> dict[str, list[str]]:
    """The energy table's rows: method label -> its two cells."""
    rows = {}
    for key, _ in _demo.PANELS:
        label = _demo._LABELS[key]
        lines = [ln for ln in out.splitlines() if ln.startswith(label)]
        assert len(lines) == 1, f"no single table row for {label!r}"
        rows[key] = lines[0][len(label) :].split()
    return rows


def _check_energy_table(out: str, available: set[str]) -> None:
    assert "Park–Brockett" in out and "Klein" in out
    assert "identically 0" in out  # the footnote on planar Klein energies
    for key, cells in _table_rows(out).items():
        if key in available:
            assert len(cells) == 2, cells
            for cell in cells:
                assert _NUMBER.fullmatch(cell), cell
                assert math.isfinite(float(cell)), cell
            pb, klein = map(float, cells)
            if key == "geodesic":  # Park–Brockett geodesics: zero covariant accel.
                assert 0 <= pb < 1e-5
            else:
                assert pb > 1e3
            assert abs(klein) < 1e-6 * max(pb, 1.0)
        else:
            assert "not yet available" in " ".join(cells)


def test_demo_command(tmp_path, capsys):
    out_png = tmp_path / "fig.png"
    assert main(["demo", "-o", str(out_png)]) == 0
    _check_png(out_png)
    out = capsys.readouterr().out
    available = {key for key, _ in _demo.PANELS}
    assert "not yet available" not in out
    for label in _demo._LABELS.values():
        assert label in out
    _check_energy_table(out, available)
    assert str(out_png) in out


def test_demo_second_run_calls_the_stored_program(tmp_path, capsys, monkeypatch):
    # The first run exports the demo's program into the cache; the next one
    # calls it without tracing se3jax (demo_numbers is never called), prints
    # the same and draws the same picture. A stored file that cannot be read
    # is exported again; one stored for other sources is removed.
    cache = tmp_path / "cache"
    stale = cache / "se3jax-exported" / "demo-0.bin"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"another version's program")
    assert _demo.run_demo(str(tmp_path / "a.png"), str(cache)) == 0
    first = capsys.readouterr().out
    (stored,) = (cache / "se3jax-exported").glob("demo-*.bin")
    real = _demo.demo_numbers
    monkeypatch.setattr(_demo, "demo_numbers", lambda *a: pytest.fail("traced"))
    assert _demo.run_demo(str(tmp_path / "b.png"), str(cache)) == 0
    second = capsys.readouterr().out
    assert second.replace("b.png", "a.png") == first
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    stored.write_bytes(b"not a program")
    monkeypatch.setattr(_demo, "demo_numbers", real)
    assert _demo.run_demo(str(tmp_path / "c.png"), str(cache)) == 0
    assert capsys.readouterr().out.replace("c.png", "a.png") == first
    assert stored.read_bytes() != b"not a program"

    # Where the program cannot be exported or stored, the demo runs without it.
    def refuse(*args, **kwargs):
        raise OSError("read-only cache")

    monkeypatch.setattr(jax.export, "export", refuse)
    stored.unlink()
    kf = _demo.paper_keyframes()
    args = (kf.poses, kf.times, kf.twist_start, kf.twist_end)
    assert _demo._exported(str(cache), args) is real
    assert not list((cache / "se3jax-exported").iterdir())


def test_paper_keyframes():
    kf = _demo.paper_keyframes(np.float64)
    assert kf.n == 3
    np.testing.assert_allclose(kf.times, [0.0, 0.5, 1.0])
    np.testing.assert_allclose(_demo.rotation_angle(kf.poses), [0.0, -1.0, math.pi / 3])
    np.testing.assert_allclose(
        np.asarray(kf.poses)[:, :2, 3], [[2, 8], [12, 4], [23, 10]]
    )
    np.testing.assert_allclose(kf.twist_start, [0, 0, -1, 3, 10, 0])
    np.testing.assert_allclose(kf.twist_end, [0, 0, 2, 2, 5, 0])


def test_rotation_spline_is_clamped_cubic():
    kf = _demo.paper_keyframes(np.float64)
    t = np.asarray(kf.times)
    np.testing.assert_allclose(
        _demo.rotation_spline(kf, t), [0.0, -1.0, math.pi / 3], atol=1e-12
    )
    eps = 1e-6
    slope = (
        _demo.rotation_spline(kf, t + eps) - _demo.rotation_spline(kf, t - eps)
    ) / (2 * eps)
    np.testing.assert_allclose(slope[[0, 2]], [-1.0, 2.0], atol=1e-6)
    # C²: second derivative continuous at the interior knot.
    h = 1e-4
    left = _demo.rotation_spline(kf, np.array([0.5 - 2 * h, 0.5 - h, 0.5]))
    right = _demo.rotation_spline(kf, np.array([0.5, 0.5 + h, 0.5 + 2 * h]))
    d2l = (left[2] - 2 * left[1] + left[0]) / h**2
    d2r = (right[2] - 2 * right[1] + right[0]) / h**2
    assert abs(d2l - d2r) < 1e-2


def test_figure1_rejects_unknown_keys(tmp_path):
    kf = _demo.paper_keyframes(np.float64)
    with pytest.raises(ValueError, match="unknown trajectory keys"):
        _demo.figure1(tmp_path / "x.png", {"spline": sj.geodesic_path(kf)}, kf)


def test_cli_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "demo" in capsys.readouterr().out


def test_cli_no_command_prints_help(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "usage:" in out and "demo" in out


@pytest.mark.slow
def test_figure1_script(tmp_path):
    out_png = tmp_path / "script.png"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "figure1.py"), "-o", str(out_png)],
        capture_output=True,
        text=True,
        # A hang guard, not a clock test: the script compiles several min_accel
        # configurations (~40 s each on 2 idle cores, more with a test file
        # beside it); 300 s was exceeded in CI once compile times grew.
        timeout=1800,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    _check_png(out_png)
    assert "exp-map spline" in proc.stdout
    assert str(out_png) in proc.stdout
