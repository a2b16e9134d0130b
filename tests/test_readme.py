"""The README's python blocks run as written, in order, in one namespace."""

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_blocks_run():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(blocks) >= 2
    ns: dict = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), ns)
    # What the example promises: a converged solve through the keyframes, the
    # minimum below the spline's energy, a finite gradient of the right shape.
    best, kf = ns["best"], ns["kf"]
    assert bool(best.info["converged"])
    np.testing.assert_allclose(best.pose(kf.times), kf.poses, atol=1e-12)
    assert float(best.energy(ns["sj"].ParkBrockett())) < float(
        ns["spline"].energy(ns["sj"].ParkBrockett())
    )
    assert ns["grad"].shape == (3, 4, 4) and np.all(np.isfinite(ns["grad"]))
