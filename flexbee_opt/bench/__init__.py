"""Benchmarks that measure methods side by side in one process and write JSON, markdown and figures.

Each benchmark is a module with ``main(...)``; ``flexbee bench <target>`` runs them (flexbee_opt.cli.bench).
"""

from __future__ import annotations

import json
from pathlib import Path


def write_report(out, name: str, report: dict, markdown: str) -> None:
    """Write ``name``.json and ``name``.md into ``out`` (created) and print both."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / f"{name}.md").write_text(markdown)
    print(json.dumps(report, indent=2))
    print(markdown)
