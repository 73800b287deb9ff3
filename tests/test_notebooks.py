"""The example notebooks (examples/*.ipynb): stored without outputs, and every one runs top to
bottom at a small size (UAVTRACK_NOTEBOOK_SMALL=1) in a fresh kernel."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from tiny import skip_without_training_stack

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "examples").glob("*.ipynb"))
NEEDS_TRAINING = {"train_and_compare.ipynb", "your_policy_on_the_board.ipynb"}


def test_there_are_notebooks_and_they_are_stored_without_outputs():
    import nbformat

    assert {p.name for p in NOTEBOOKS} >= {
        "getting_started.ipynb",
        "your_policy_on_the_board.ipynb",
        "train_and_compare.ipynb",
    }
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        nbformat.validate(nb)
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert code and all(not c.outputs and c.execution_count is None for c in code), path.name


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_at_a_small_size(path, monkeypatch, tmp_path):
    import nbformat
    from nbclient import NotebookClient

    if path.name in NEEDS_TRAINING:
        skip_without_training_stack()  # they train or fly ppo: models
    monkeypatch.setenv("UAVTRACK_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    # a fresh kernel in a scratch folder: nothing a notebook writes lands in the checkout
    client = NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    env_path = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    monkeypatch.setenv("PYTHONPATH", env_path)
    client.execute()  # raises CellExecutionError, with the cell and its traceback, on any error
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
