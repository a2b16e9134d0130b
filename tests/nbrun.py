"""Running a notebook in a fresh kernel of this interpreter (tests of the notebooks).

The kernel is the interpreter running the tests (a kernelspec written to a
temporary ``JUPYTER_PATH``), so the notebooks see this checkout's se3jax and its
dev dependencies whatever kernels the machine has installed.
"""

import json
import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
KERNEL = "se3jax-tests"
# Run by test_notebook_learning.py, a file of its own: the longest notebook.
LEARNING = ROOT / "notebooks" / "03_learning.ipynb"


def install_kernel(tmp_path, monkeypatch) -> str:
    """Write this interpreter's kernelspec under ``tmp_path``; return its name."""
    spec = tmp_path / "jupyter" / "kernels" / KERNEL
    spec.mkdir(parents=True)
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"]
    spec.joinpath("kernel.json").write_text(
        json.dumps({"argv": argv, "display_name": KERNEL, "language": "python"})
    )
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    return KERNEL


def run_notebook(path: Path, kernel_name: str, tmp_path: Path) -> None:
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
