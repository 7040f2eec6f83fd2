"""Where the problem files (the repository's ``problems/``, scenarios and perch problems) are found.

They ship as package data: ``flexbee_opt/problems`` is a link to the top-level ``problems/`` in the
repository, and a copy of it in a wheel, so a source checkout, an editable install and an installed
wheel all find them at the same place inside the package (pyproject.toml, package-data).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def problems_dir() -> Path:
    """The installed ``problems/`` folder (subfolders such as ``conditions/`` included)."""
    folder = files("flexbee_opt") / "problems"
    if not isinstance(folder, Path):  # e.g. imported from a zip archive: the loaders read real files
        raise RuntimeError(f"flexbee_opt's problem files are not on the file system ({folder!r}); "
                           "install flexbee-opt unpacked (pip install)")
    return folder
