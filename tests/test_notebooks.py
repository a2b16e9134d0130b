"""The notebooks run top to bottom from a fresh kernel, and are committed run
(the learning notebook runs in test_notebook_learning.py; tests/nbrun.py)."""

from pathlib import Path

import nbformat
import pytest
from nbrun import LEARNING, NOTEBOOKS, install_kernel, run_notebook


def _ids(path: Path) -> str:
    return path.stem


def test_notebooks_exist():
    names = [p.name for p in NOTEBOOKS]
    assert names[:3] == [
        "01_paper_figure1.ipynb",
        "02_metrics_spatial.ipynb",
        "03_learning.ipynb",
    ]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids)
def test_committed_with_outputs(path):
    """Every code cell ran, in order, without errors; the figures are embedded."""
    nb = nbformat.read(path, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1))
    outputs = [o for c in code for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs)


@pytest.fixture
def kernel_name(tmp_path, monkeypatch):
    return install_kernel(tmp_path, monkeypatch)


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in NOTEBOOKS if p != LEARNING], ids=_ids)
def test_notebook_runs(path, kernel_name, tmp_path):
    run_notebook(path, kernel_name, tmp_path)
