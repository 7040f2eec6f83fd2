"""What the instruction-count benchmarks (codegen-instructions, flight-instructions) need of valgrind."""

from __future__ import annotations

import shutil
from pathlib import Path


def valgrind_available() -> str:
    """'' when callgrind and its client-request header are usable here, else why not."""
    if shutil.which("valgrind") is None:
        return "valgrind is not on PATH"
    if shutil.which("gcc") is None:
        return "gcc is not on PATH (the client-request helper is compiled)"
    if not Path("/usr/include/valgrind/callgrind.h").is_file():
        return "valgrind/callgrind.h is missing (the valgrind development headers)"
    return ""
