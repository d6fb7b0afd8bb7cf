"""Sort-based set operations on integer arrays for the per-cut hot paths.

numpy's `unique` without `return_inverse` (and `isin`, which calls it) hashes: on the few
thousand ids a cut handles that costs ten times a sort. These give the same results.
"""
from __future__ import annotations

import numpy as np


def unique(values: np.ndarray) -> np.ndarray:
    """np.unique(values) for integers: the sorted distinct values of the flattened array."""
    s = np.sort(np.asarray(values), axis=None)
    if len(s) < 2:
        return s
    keep = np.empty(len(s), dtype=np.bool_)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]


def member(values: np.ndarray, pool: np.ndarray, pool_sorted: bool = False) -> np.ndarray:
    """np.isin(values, pool) for integer arrays: (len(values),) bool. pool_sorted: pool is a
    sorted 1-D array already (a pool queried several times is sorted once)."""
    values = np.asarray(values)
    pool = np.asarray(pool) if pool_sorted else np.sort(np.asarray(pool), axis=None)
    if len(pool) == 0:
        return np.zeros(values.shape, dtype=np.bool_)
    pos = np.searchsorted(pool, values)
    pos[pos == len(pool)] = 0
    return pool[pos] == values


def difference(values: np.ndarray, pool: np.ndarray) -> np.ndarray:
    """np.setdiff1d(values, pool): the sorted distinct values not in pool."""
    values = unique(values)
    return values[~member(values, pool)]
