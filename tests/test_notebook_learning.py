"""The learning notebook (gradients through min_accel inside an Adam loop) runs
top to bottom from a fresh kernel (tests/nbrun.py)."""

import pytest
from nbrun import LEARNING, install_kernel, run_notebook


@pytest.mark.slow
def test_learning_notebook_runs(tmp_path, monkeypatch):
    run_notebook(LEARNING, install_kernel(tmp_path, monkeypatch), tmp_path)
