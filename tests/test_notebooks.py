"""The notebooks run top to bottom from a fresh kernel, and are committed run.

The kernel is the interpreter running the tests (a kernelspec written to a
temporary ``JUPYTER_PATH``), so the notebooks see this checkout's se3jax and its
dev dependencies whatever kernels the machine has installed.
"""

import json
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
KERNEL = "se3jax-tests"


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
    spec = tmp_path / "jupyter" / "kernels" / KERNEL
    spec.mkdir(parents=True)
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"]
    spec.joinpath("kernel.json").write_text(
        json.dumps({"argv": argv, "display_name": KERNEL, "language": "python"})
    )
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    return KERNEL


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids)
def test_notebook_runs(path, kernel_name, tmp_path):
    """Run in a fresh kernel, in a scratch directory; any cell error fails."""
    nb = nbformat.read(path, as_version=4)
    work = tmp_path / "run"
    work.mkdir()
    client = NotebookClient(
        nb,
        timeout=900,
        kernel_name=kernel_name,
        resources={"metadata": {"path": str(work)}},
    )
    client.execute()  # raises CellExecutionError on the first failing cell
    assert not list(work.iterdir())  # the notebooks write nothing into the cwd
