"""Run the notebooks top to bottom and save them with their outputs, as they are committed.

    python notebooks/execute.py                  # every notebooks/*.ipynb
    python notebooks/execute.py perching.ipynb   # some of them

Each runs in a fresh kernel in a scratch folder (the figure files a notebook writes do not land in the
tree), with the per-cell time limit of its metadata {"flexbee": {"timeout": s}} (default 180 s). A
notebook whose cell fails (an assertion on a printed figure, say) is not written. Run it with the tree
to document on the path (an install, or PYTHONPATH=. from the repository root).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

FOLDER = Path(__file__).resolve().parent
DEFAULT_TIMEOUT = 180  # s per cell, as tests/test_notebooks.py


def execute(path: Path) -> nbformat.NotebookNode:
    """The notebook at ``path`` executed in a fresh kernel (not written)."""
    notebook = nbformat.read(path, as_version=4)
    timeout = notebook.metadata.get("flexbee", {}).get("timeout", DEFAULT_TIMEOUT)
    with tempfile.TemporaryDirectory(prefix="flexbee-notebook-") as scratch:
        # record_timing=False: no per-cell timestamps, so a rerun only changes what the cells print
        client = NotebookClient(notebook, timeout=timeout, kernel_name="python3", allow_errors=False,
                                record_timing=False, resources={"metadata": {"path": scratch}})
        client.execute()
    return notebook


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("notebooks", nargs="*", help="names in notebooks/ (default: all)")
    args = parser.parse_args(argv)
    paths = [FOLDER / name for name in args.notebooks] or sorted(FOLDER.glob("*.ipynb"))
    failed = 0
    for path in paths:
        try:
            notebook = execute(path)
        except CellExecutionError as error:
            print(f"{path.name}: a cell failed, not written\n{error}", file=sys.stderr)
            failed += 1
            continue
        partial = path.with_name(path.name + ".partial")  # written whole, then moved over the old one
        nbformat.write(notebook, partial)
        partial.replace(path)
        print(f"{path.name}: executed and written ({path.stat().st_size / 1024:.0f} KB)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
