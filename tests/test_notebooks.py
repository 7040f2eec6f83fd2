"""Every notebook in notebooks/ runs top to bottom in a fresh kernel without an error, and is committed
with its outputs (``python notebooks/execute.py`` regenerates them).

Parametrized over the folder, so a notebook added later is run too. Each gets its own timeout. The
notebooks assert the figures they print, so running them checks those too. Nothing is written back.
"""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))
#: Default time limit [s] of one cell (nbclient's timeout); a notebook may set its own in its metadata
#: as {"flexbee": {"timeout": seconds}}.
TIMEOUT = 180


def test_the_notebook_folder_is_not_empty():
    assert NOTEBOOKS, "notebooks/ holds no .ipynb"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_is_committed_executed(path):
    """A reader sees the figures without running anything: every code cell ran once, in order, without error."""
    notebook = nbformat.read(path, as_version=4)
    code = [cell for cell in notebook.cells if cell.cell_type == "code" and cell.source.strip()]
    assert [cell.execution_count for cell in code] == list(range(1, len(code) + 1)), \
        f"{path.name} is not saved executed top to bottom: run python notebooks/execute.py {path.name}"
    assert not [o for cell in code for o in cell.outputs if o.get("output_type") == "error"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs_without_error(path, tmp_path):
    notebook = nbformat.read(path, as_version=4)
    # Runs in a scratch folder so figures a notebook writes do not land in the tree.
    timeout = notebook.metadata.get("flexbee", {}).get("timeout", TIMEOUT)
    client = NotebookClient(notebook, timeout=timeout, kernel_name="python3", allow_errors=False,
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    errors = [o for cell in notebook.cells if cell.cell_type == "code" for o in cell.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
