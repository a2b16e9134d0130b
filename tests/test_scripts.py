"""The example scripts run and do what they claim (slow: each compiles min_accel)."""

import importlib.util
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load(name):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_learning_through_min_accel_converges():
    res = load("learn_keyframes").main(["--steps", "200"])
    assert res["all_solves_converged"]
    assert res["initial_loss"] > 0.1  # a poor start (0.5 rad off)
    assert res["final_loss"] < 1e-8 * res["initial_loss"]
    assert res["keyframe_error"] < 1e-4


@pytest.mark.slow
def test_hotpath_benchmark_writes_its_section(tmp_path):
    out = tmp_path / "B.md"
    load("benchmark_hotpath").main(["--quick", "--out", str(out)])
    text = out.read_text()
    assert "## Gauss–Newton hot path" in text and "Machine:" in text
    for dtype in ("float64", "float32"):
        rows = [r for r in text.splitlines() if r.startswith(f"| {dtype} | 1 | 4 |")]
        assert len(rows) == 1 and rows[0].endswith("| 100% |")
    assert "| linearisation |" in text


@pytest.mark.slow
def test_compile_benchmark_writes_its_section(tmp_path):
    out = tmp_path / "B.md"
    load("benchmark_compile").main(["--quick", "--out", str(out)])
    text = out.read_text()
    assert "## Compile time: where it goes" in text and "Machine:" in text
    rows = [r for r in text.splitlines() if r.startswith("| se3jax's options")]
    assert len(rows) == 1 and rows[0].endswith("| 100% |")
    cells = rows[0].split("|")
    trace, lower, xla = (float(c) for c in cells[3:6])
    n_ops, n_fusions = (int(c) for c in cells[6:8])
    assert min(trace, lower, xla) > 0
    assert n_ops > 1000 and n_fusions > 10  # the counts still parse the texts


@pytest.mark.slow
def test_latency_benchmark_writes_its_section(tmp_path):
    out, store = tmp_path / "B.md", tmp_path / "latency.json"
    args = ["--only", "expmap", "--out", str(out), "--store", str(store)]
    load("benchmark_latency").main([*args, "--label", "one"])
    load("benchmark_latency").main([*args, "--label", "two"])
    # A second sample of "one", interleaved after "two": the cell shows the median.
    load("benchmark_latency").main(
        [*args, "--label", "one", "--append", "--hot", "2", "--hot-reps", "1"]
    )
    text = out.read_text()
    (hot,) = [r for r in text.splitlines() if r.startswith("| one | default |")]
    sizes, run, iterations, energy = (c.strip() for c in hot.split("|")[3:7])
    assert sizes == "2 / 1" and float(run) > 0, hot
    total, largest = (int(x) for x in iterations.split(" / "))
    assert 2 <= total <= 2 * largest, hot
    # The answers are the solves': the same sets solved here, eagerly.
    from helpers import random_keyframes

    import se3jax as sj

    mine = [
        sj.min_accel(random_keyframes(i, n=5), samples_per_segment=4) for i in (0, 1)
    ]
    want = sum(float(tr.info["energy"]) for tr in mine)
    assert abs(float(energy) - want) <= 1e-8 * want, (energy, want)
    # Samples of another batch size or call count are not pooled with these.
    mod = load("benchmark_latency")
    h = {"batch": 2, "reps": 1, "iterations": 9, "energy": 1.0, "poses": 2.0}
    with pytest.raises(SystemExit, match="B = 2"):
        mod._pool_hot("hot", h, {**h, "batch": 4})
    moved = {**h, "energy": 1.5}
    mod._pool_hot("hot", h, moved)
    assert moved["answers_differ"]
    assert "## First-call latency" in text and "Machine:" in text
    local = "| `sj.expmap_spline(kf, chart='local')`"
    (row,) = [r for r in text.splitlines() if r.startswith(local)]
    cells = [c.strip() for c in row.split("|")[3:-1]]  # one per label, in order
    assert len(cells) == 2, row
    assert cells[0].endswith(" ms (n = 2)") and cells[1].endswith(" ms"), row
    latency = [float(c.split(" s /")[0]) for c in cells]
    assert all(x > 0 for x in latency)


@pytest.mark.slow
def test_long_sequence_benchmark_writes_its_section(tmp_path):
    out = tmp_path / "B.md"
    ratios = load("benchmark_long").main(
        ["--ns", "6,12", "--repeats", "1", "--methods", "geodesic", "--out", str(out)]
    )
    text = out.read_text()
    assert "## Long sequences: one set of thousands of keyframes" in text
    assert "| geodesic_path | 12 |" in text and "Machine:" in text
    (time_ratio, memory_ratio) = ratios["geodesic_path"]
    assert time_ratio > 0 and 1.5 < memory_ratio < 2.5  # 2x the keyframes
