"""Benchmarks that measure methods side by side in one process and write JSON, markdown and figures.

Each benchmark is a module with ``main(...)``; ``flexbee bench <target>`` runs them (flexbee_opt.cli.bench).
"""

from __future__ import annotations

import json
from pathlib import Path

from ..io_safety import prepare_output_dir, write_text_atomic


def write_report(out, name: str, report: dict, markdown: str) -> None:
    """Write ``name``.json and ``name``.md into ``out`` atomically and print both.

    ``out`` is created if its parent exists (a missing parent is an error, io_safety.OutputError);
    ``flexbee bench`` checked it before the benchmark ran.
    """
    out = prepare_output_dir(Path(out))
    write_text_atomic(out / f"{name}.json", json.dumps(report, indent=2) + "\n")
    write_text_atomic(out / f"{name}.md", markdown)
    print(json.dumps(report, indent=2))
    print(markdown)
