"""Vectors as lists of Python floats, for the per-period hot paths that compute on floats (docs/flight-cost.md)."""

from __future__ import annotations

import numpy as np

#: np.dtype(float), compared by identity on the hot paths (cheaper than ``==``)
FLOAT = np.dtype(float)


def float_list(values) -> list:
    """``values`` as a flat list of Python floats: a 1-D float array by ``tolist``, a list as it is (the hot paths
    pass lists they built of floats), anything else (tuples, int arrays, nested) through NumPy."""
    if type(values) is list:
        return values
    if type(values) is np.ndarray and values.dtype is FLOAT and values.ndim == 1:
        return values.tolist()
    return np.asarray(values, dtype=float).reshape(-1).tolist()
