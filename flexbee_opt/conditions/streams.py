"""One independent numpy ``Generator`` per named random source, all derived from one seed.

Each source (a sensor, the wind, the parameter draw) asks for its stream by name; the stream depends on
the seed and the name only, so the same seed gives the same IMU noise, the same gusts and the same vehicle
whichever controller flies and whatever other sources exist or are drawn from first.
"""

from __future__ import annotations

import zlib

import numpy as np


def check_seed(seed) -> int:
    """``seed`` as an int, or a ValueError naming it when it is not a non-negative integer."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def stream(seed: int, name: str) -> np.random.Generator:
    """The generator of source ``name`` under ``seed`` (numpy ``SeedSequence`` with a name-derived spawn key).

    The name enters as its CRC-32 (stable across processes and Python versions, unlike ``hash``).
    """
    check_seed(seed)
    if not name:
        raise ValueError("stream name must be a non-empty string")
    key = zlib.crc32(name.encode("utf-8"))
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(key,))))
