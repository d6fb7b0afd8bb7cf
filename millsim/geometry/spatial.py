"""Candidate pairs of triangles: all pairs whose closed axis-aligned bounding boxes overlap.

A uniform grid, hashed: every box is entered in each grid cell it overlaps, the (cell, box)
references are bucketed by a hash of the cell with one counting sort, and the boxes sharing a
cell are tested against each other. A pair of overlapping boxes is reported only by the cell
holding the lower corner of the intersection of the two boxes (its *reference point*), so every
pair comes out exactly once without a hash set of pairs. The cell of a coordinate is a monotone
function of it, so that cell is one both boxes were entered in.

Why a grid and not a BVH: meshes here are surfaces of fairly even triangle size, where a grid
needs no tree and touches each box a handful of times; the cell size is the median box extent,
doubled while the total number of references exceeds a budget, so a few long triangles (stock
faces) cannot blow it up.

Boxes are closed: boxes that only touch (a shared face, edge or corner) do overlap, since
triangles touching at a point must be tested.
"""
import numpy as np
from numba import prange

from millsim.errors import InputError
from millsim.jit import njit

AXIS_BITS = 20  # at most 2**20 cells along each axis: a cell key fits in 60 bits
MAX_RESOLUTION = 1 << AXIS_BITS
REFERENCE_BUDGET = 8  # average cell references per box before the cells are made coarser
HASH_MULTIPLIER = np.uint64(0x9E3779B97F4A7C15)  # Fibonacci hashing


def triangle_boxes(vertices: np.ndarray, faces: np.ndarray):
    """Bounding boxes of triangles.

    vertices : (n, 3) float64;  faces : (m, 3) int64  ->  lo, hi : (m, 3) float64 each
    """
    tri = vertices[faces]
    return np.ascontiguousarray(tri.min(axis=1)), np.ascontiguousarray(tri.max(axis=1))


def box_pairs(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """All pairs of boxes of one set whose closed boxes overlap.

    lo, hi : (m, 3) float64 corners  ->  (k, 2) int64 pairs (i, j), i < j, each pair once
    """
    lo, hi = _as_boxes(lo, hi)
    if len(lo) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    return _grid_pairs(lo, hi, 0)


def box_pairs_between(lo_a: np.ndarray, hi_a: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray) -> np.ndarray:
    """All pairs (i in A, j in B) whose closed boxes overlap.

    lo_a, hi_a : (ma, 3) float64;  lo_b, hi_b : (mb, 3) float64  ->  (k, 2) int64 pairs (i, j)
    """
    lo_a, hi_a = _as_boxes(lo_a, hi_a)
    lo_b, hi_b = _as_boxes(lo_b, hi_b)
    if len(lo_a) == 0 or len(lo_b) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = _grid_pairs(np.concatenate([lo_a, lo_b]), np.concatenate([hi_a, hi_b]), len(lo_a))
    pairs[:, 1] -= len(lo_a)
    return pairs


def triangle_pairs(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Pairs of faces of one mesh whose closed bounding boxes overlap: (k, 2) int64, i < j."""
    return box_pairs(*triangle_boxes(vertices, faces))


def triangle_pairs_between(vertices_a, faces_a, vertices_b, faces_b) -> np.ndarray:
    """Pairs (face of A, face of B) whose closed bounding boxes overlap: (k, 2) int64."""
    return box_pairs_between(*triangle_boxes(vertices_a, faces_a), *triangle_boxes(vertices_b, faces_b))


# ------------------------------------------------------------------ grid set-up (Python)


def _as_boxes(lo, hi):
    lo = np.ascontiguousarray(lo, dtype=np.float64).reshape(-1, 3)
    hi = np.ascontiguousarray(hi, dtype=np.float64).reshape(-1, 3)
    if lo.shape != hi.shape:
        raise InputError(f"box corners differ in shape: lo {lo.shape}, hi {hi.shape}")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise InputError("box corners must be finite")
    if np.any(lo > hi):
        raise InputError("box corners must satisfy lo <= hi")
    return lo, hi


def _grid_pairs(lo: np.ndarray, hi: np.ndarray, split: int) -> np.ndarray:
    """Pairs of overlapping boxes; with split > 0, only the pairs (i < split <= j)."""
    origin = lo.min(axis=0)
    span = float((hi.max(axis=0) - origin).max())
    extent = (hi - lo).max(axis=1)
    cell = float(np.median(extent))
    # never finer than the resolution cap allows, and something positive for boxes that are points
    cell = max(cell, span / (MAX_RESOLUTION - 1), float(np.finfo(np.float64).tiny))
    if span == 0.0:
        cell = 1.0
    budget = REFERENCE_BUDGET * len(lo) + 1024
    while True:
        inv = 1.0 / cell
        counts = _reference_counts(lo, hi, origin, inv, budget + 1)
        if counts.sum() <= budget:
            break
        cell *= 2.0
    starts = np.zeros(len(lo) + 1, dtype=np.int64)
    np.cumsum(counts, out=starts[1:])
    total = int(starts[-1])
    bits = max(1, int(total - 1).bit_length())
    keys, boxes, bucket_starts = _bucketed_references(lo, hi, origin, inv, starts, bits)
    found = _count_pairs(lo, hi, origin, inv, keys, boxes, bucket_starts, split)
    pair_starts = np.zeros(len(found) + 1, dtype=np.int64)
    np.cumsum(found, out=pair_starts[1:])
    return _fill_pairs(lo, hi, origin, inv, keys, boxes, bucket_starts, split, pair_starts)


# ------------------------------------------------------------------ kernels


@njit(inline="always")
def _cell(x, origin, inv):
    c = np.floor((x - origin) * inv)
    if c < 0.0:
        return 0
    if c > MAX_RESOLUTION - 1:
        return MAX_RESOLUTION - 1
    return int(c)


@njit(inline="always")
def _key(ix, iy, iz):
    return np.uint64(ix) | (np.uint64(iy) << np.uint64(AXIS_BITS)) | (np.uint64(iz) << np.uint64(2 * AXIS_BITS))


@njit(inline="always")
def _bucket(key, shift):
    return np.int64((key * HASH_MULTIPLIER) >> shift)


@njit(parallel=True)
def _reference_counts(lo, hi, origin, inv, cap):
    """Cells each box overlaps, each count capped at `cap` (the caller only compares the sum)."""
    m = lo.shape[0]
    counts = np.empty(m, dtype=np.int64)
    for i in prange(m):
        n = 1
        for k in range(3):
            n *= _cell(hi[i, k], origin[k], inv) - _cell(lo[i, k], origin[k], inv) + 1
        counts[i] = min(n, cap)
    return counts


@njit
def _bucketed_references(lo, hi, origin, inv, starts, bits):
    """Counting sort of the (cell key, box) references by the hash of the key into 2**bits buckets.

    Returns keys (r,) uint64, boxes (r,) int64 in bucket order and bucket_starts (2**bits + 1,).
    """
    m = lo.shape[0]
    total = starts[m]
    nbuckets = 1 << bits
    shift = np.uint64(64 - bits)
    raw_keys = np.empty(total, dtype=np.uint64)
    bucket_of = np.empty(total, dtype=np.int64)
    bucket_starts = np.zeros(nbuckets + 1, dtype=np.int64)
    for i in range(m):
        r = starts[i]
        x0 = _cell(lo[i, 0], origin[0], inv)
        y0 = _cell(lo[i, 1], origin[1], inv)
        z0 = _cell(lo[i, 2], origin[2], inv)
        x1 = _cell(hi[i, 0], origin[0], inv)
        y1 = _cell(hi[i, 1], origin[1], inv)
        z1 = _cell(hi[i, 2], origin[2], inv)
        for iz in range(z0, z1 + 1):
            for iy in range(y0, y1 + 1):
                for ix in range(x0, x1 + 1):
                    key = _key(ix, iy, iz)
                    b = _bucket(key, shift)
                    raw_keys[r] = key
                    bucket_of[r] = b
                    bucket_starts[b + 1] += 1
                    r += 1
    for b in range(nbuckets):
        bucket_starts[b + 1] += bucket_starts[b]
    fill = bucket_starts[:-1].copy()
    keys = np.empty(total, dtype=np.uint64)
    boxes = np.empty(total, dtype=np.int64)
    for i in range(m):
        for r in range(starts[i], starts[i + 1]):
            b = bucket_of[r]
            keys[fill[b]] = raw_keys[r]
            boxes[fill[b]] = i
            fill[b] += 1
    return keys, boxes, bucket_starts


@njit(inline="always")
def _reports(lo, hi, origin, inv, key, i, j, split):
    """True when boxes i, j overlap and `key` is the cell of their reference point."""
    if split > 0 and (i < split) == (j < split):
        return False
    for k in range(3):
        if lo[i, k] > hi[j, k] or lo[j, k] > hi[i, k]:
            return False
    rx = _cell(max(lo[i, 0], lo[j, 0]), origin[0], inv)
    ry = _cell(max(lo[i, 1], lo[j, 1]), origin[1], inv)
    rz = _cell(max(lo[i, 2], lo[j, 2]), origin[2], inv)
    return _key(rx, ry, rz) == key


@njit(parallel=True)
def _count_pairs(lo, hi, origin, inv, keys, boxes, bucket_starts, split):
    nbuckets = bucket_starts.shape[0] - 1
    found = np.zeros(nbuckets, dtype=np.int64)
    for b in prange(nbuckets):
        n = 0
        for r in range(bucket_starts[b], bucket_starts[b + 1]):
            for s in range(r + 1, bucket_starts[b + 1]):
                if keys[r] == keys[s] and _reports(lo, hi, origin, inv, keys[r], boxes[r], boxes[s], split):
                    n += 1
        found[b] = n
    return found


@njit(parallel=True)
def _fill_pairs(lo, hi, origin, inv, keys, boxes, bucket_starts, split, pair_starts):
    nbuckets = bucket_starts.shape[0] - 1
    pairs = np.empty((pair_starts[nbuckets], 2), dtype=np.int64)
    for b in prange(nbuckets):
        n = pair_starts[b]
        for r in range(bucket_starts[b], bucket_starts[b + 1]):
            for s in range(r + 1, bucket_starts[b + 1]):
                i = boxes[r]
                j = boxes[s]
                if keys[r] == keys[s] and _reports(lo, hi, origin, inv, keys[r], i, j, split):
                    pairs[n, 0] = min(i, j)
                    pairs[n, 1] = max(i, j)
                    n += 1
    return pairs
