"""Candidate pairs of triangles: all pairs whose closed axis-aligned bounding boxes overlap.

A uniform grid kept as a sorted list: every box is entered in each grid cell it overlaps, the
(cell, box) references are sorted by the Morton code of the cell (one radix-friendly sort of
packed 64-bit words when cell code and box index fit together, an argsort otherwise), and the
boxes sharing a cell are tested against each other. A pair of overlapping boxes is reported only
by the cell holding the lower corner of the intersection of the two boxes (its *reference point*),
so every pair comes out exactly once without a set of pairs: the cell of a coordinate is a
monotone function of it, so that cell is one both boxes were entered in. Morton order keeps the
work, and the pairs it writes, spatially coherent, which the exact tests downstream rely on for
cache locality.

Why a grid and not a BVH: meshes here are surfaces of fairly even triangle size, where a grid
needs no tree and touches each box a handful of times. The cell edge is twice the median box
extent, doubled while the total number of references exceeds a budget, so a few long triangles
(stock faces) cannot blow it up; a cell crowded by a cluster of small boxes (fine detail in a
coarse part) gets a finer grid of its own, so a cluster cannot make the work quadratic either.

Boxes are closed: boxes that only touch (a shared face, edge or corner) do overlap, since
triangles touching at a point must be tested.
"""
import numpy as np
from numba import prange

from millsim.errors import InputError
from millsim.jit import njit

AXIS_BITS = 20  # at most 2**20 cells along each axis: a Morton code fits in 60 bits
MAX_RESOLUTION = 1 << AXIS_BITS
REFERENCE_BUDGET = 8  # average cell references per box before the cells are made coarser
DENSE_RUN = 48  # boxes in one cell beyond which that cell gets a finer grid of its own (this also
#                bounds the candidate flags to REFERENCE_BUDGET * DENSE_RUN / 2 bytes a box)
MAX_DEPTH = 4  # nested grids at most this deep (identical boxes cannot be separated by any grid)
CELL_FACTOR = 2.0  # cell edge / median box extent: ~2.5 references per box on a fine surface mesh,
#                    the fastest setting measured on a 1.3 M-face icosphere (0.7 .. 3 tried)


def triangle_boxes(vertices: np.ndarray, faces: np.ndarray):
    """Bounding boxes of triangles.

    vertices : (n, 3) float64;  faces : (m, 3) int64  ->  lo, hi : (m, 3) float64 each
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise InputError(f"face indices must lie in [0, {len(vertices)})")
    return _triangle_boxes(vertices, faces)


def box_pairs(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """All pairs of boxes of one set whose closed boxes overlap.

    lo, hi : (m, 3) float64 corners  ->  (k, 2) int64 pairs (i, j), i < j, each pair once,
    in a spatially coherent order
    """
    lo, hi = _as_boxes(lo, hi)
    if len(lo) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    return _grid_pairs(lo, hi, 0, 0)


def box_pairs_between(lo_a: np.ndarray, hi_a: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray) -> np.ndarray:
    """All pairs (i in A, j in B) whose closed boxes overlap.

    lo_a, hi_a : (ma, 3) float64;  lo_b, hi_b : (mb, 3) float64  ->  (k, 2) int64 pairs (i, j)
    """
    lo_a, hi_a = _as_boxes(lo_a, hi_a)
    lo_b, hi_b = _as_boxes(lo_b, hi_b)
    if len(lo_a) == 0 or len(lo_b) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = _grid_pairs(np.concatenate([lo_a, lo_b]), np.concatenate([hi_a, hi_b]), len(lo_a), 0)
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


def _grid_pairs(lo: np.ndarray, hi: np.ndarray, split: int, depth: int) -> np.ndarray:
    """Pairs (i, j), i < j, of overlapping boxes; with split > 0, only those with i < split <= j."""
    m = len(lo)
    origin = lo.min(axis=0)
    span = float((hi.max(axis=0) - origin).max())
    cell = CELL_FACTOR * float(np.median((hi - lo).max(axis=1)))
    # never finer than the resolution allows, and something positive for boxes that are points
    cell = max(cell, span / (MAX_RESOLUTION - 1), float(np.finfo(np.float64).tiny))
    if span == 0.0:
        cell = 1.0
    budget = REFERENCE_BUDGET * m + 1024
    while True:
        inv = 1.0 / cell
        counts = _reference_counts(lo, hi, origin, inv, budget + 1)
        if counts.sum() <= budget:
            break
        cell *= 2.0
    cells = min(int(np.floor(span * inv)) + 1, MAX_RESOLUTION)
    code_bits = 3 * max(1, (cells - 1).bit_length())
    box_bits = np.uint64(max(1, (m - 1).bit_length()))
    packs = code_bits + int(box_bits) <= 64
    # renumber the boxes in Morton order of their lower corner: the pair tests then read nearby
    # memory, and the references below come out nearly sorted
    if packs:
        order = _unpack(np.sort(_packed_corners(lo, origin, inv, box_bits)), box_bits)[1]
    else:
        order = np.argsort(_corner_codes(lo, origin, inv), kind="stable")
    lo = lo[order]
    hi = hi[order]
    counts = counts[order]
    starts = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(counts, out=starts[1:])
    if packs:
        codes, boxes = _unpack(np.sort(_packed_references(lo, hi, origin, inv, starts, box_bits)), box_bits)
    else:  # too many cells and boxes to pack in one word: sort the codes, carry the boxes along
        codes, boxes = _references(lo, hi, origin, inv, starts)
        by_code = np.argsort(codes, kind="stable")
        codes, boxes = codes[by_code], boxes[by_code]
    run_starts = _run_starts(codes)
    dense = np.diff(run_starts) > DENSE_RUN
    if depth >= MAX_DEPTH:
        dense[:] = False
    hits, found = _test_runs(lo, hi, origin, inv, codes, boxes, run_starts, order, split, dense)
    pair_starts = np.zeros(len(found) + 1, dtype=np.int64)
    np.cumsum(found, out=pair_starts[1:])
    pairs = _fill_pairs(boxes, run_starts, order, split, hits, pair_starts, dense)
    if not dense.any():
        return pairs
    # crowded cells (a cluster of small boxes among larger ones): each gets a finer grid of its
    # own, and keeps the pairs whose reference point lies in it
    more = [pairs]
    for u in np.flatnonzero(dense):
        ids = boxes[run_starts[u]:run_starts[u + 1]]
        if split > 0:
            in_a = order[ids] < split
            ids = np.concatenate([ids[in_a], ids[~in_a]])
            sub_split = int(in_a.sum())
            if sub_split in (0, len(ids)):
                continue
        else:
            sub_split = 0
        local = _grid_pairs(lo[ids], hi[ids], sub_split, depth + 1)
        local = ids[local]
        keep = _in_reference_cell(lo, origin, inv, codes[run_starts[u]], local)
        found_here = order[local[keep]]
        more.append(np.column_stack([found_here.min(axis=1), found_here.max(axis=1)]))
    return np.concatenate(more)


# ------------------------------------------------------------------ kernels


@njit
def _triangle_boxes(vertices, faces):
    m = faces.shape[0]
    lo = np.empty((m, 3))
    hi = np.empty((m, 3))
    for f in range(m):
        for k in range(3):
            a = vertices[faces[f, 0], k]
            b = vertices[faces[f, 1], k]
            c = vertices[faces[f, 2], k]
            lo[f, k] = min(a, min(b, c))
            hi[f, k] = max(a, max(b, c))
    return lo, hi


@njit
def _cell(x, origin, inv):
    c = np.floor((x - origin) * inv)
    if c < 0.0:
        return 0
    if c > MAX_RESOLUTION - 1:
        return MAX_RESOLUTION - 1
    return int(c)


@njit
def _spread(x):
    """Bits of a 20-bit cell index spread to every third bit (Morton interleave)."""
    x = np.uint64(x) & np.uint64(0x1FFFFF)
    x = (x | (x << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    x = (x | (x << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    x = (x | (x << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    x = (x | (x << np.uint64(2))) & np.uint64(0x1249249249249249)
    return x


@njit
def _code(ix, iy, iz):
    return _spread(ix) | (_spread(iy) << np.uint64(1)) | (_spread(iz) << np.uint64(2))


@njit
def _reference_counts(lo, hi, origin, inv, cap):
    """Cells each box overlaps, each count capped at `cap` (the caller only compares the sum)."""
    m = lo.shape[0]
    counts = np.empty(m, dtype=np.int64)
    for i in range(m):
        n = 1
        for k in range(3):
            n *= _cell(hi[i, k], origin[k], inv) - _cell(lo[i, k], origin[k], inv) + 1
        counts[i] = min(n, cap)
    return counts


@njit
def _packed_corners(lo, origin, inv, box_bits):
    """(m,) uint64 words (Morton code of the cell of the lower corner << box_bits) | box."""
    m = lo.shape[0]
    packed = np.empty(m, dtype=np.uint64)
    for i in range(m):
        code = _code(_cell(lo[i, 0], origin[0], inv), _cell(lo[i, 1], origin[1], inv),
                     _cell(lo[i, 2], origin[2], inv))
        packed[i] = (code << box_bits) | np.uint64(i)
    return packed


@njit
def _corner_codes(lo, origin, inv):
    """(m,) uint64 Morton codes of the cells of the lower corners."""
    m = lo.shape[0]
    codes = np.empty(m, dtype=np.uint64)
    for i in range(m):
        codes[i] = _code(_cell(lo[i, 0], origin[0], inv), _cell(lo[i, 1], origin[1], inv),
                         _cell(lo[i, 2], origin[2], inv))
    return codes


@njit
def _packed_references(lo, hi, origin, inv, starts, box_bits):
    """(r,) uint64 words (Morton code of the cell << box_bits) | box, one per (cell, box)."""
    m = lo.shape[0]
    packed = np.empty(starts[m], dtype=np.uint64)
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
                    packed[r] = (_code(ix, iy, iz) << box_bits) | np.uint64(i)
                    r += 1
    return packed


@njit
def _unpack(packed, box_bits):
    r = packed.shape[0]
    codes = np.empty(r, dtype=np.uint64)
    boxes = np.empty(r, dtype=np.int64)
    mask = (np.uint64(1) << box_bits) - np.uint64(1)
    for k in range(r):
        codes[k] = packed[k] >> box_bits
        boxes[k] = np.int64(packed[k] & mask)
    return codes, boxes


@njit
def _references(lo, hi, origin, inv, starts):
    """Unsorted (cell code, box) references: codes (r,) uint64, boxes (r,) int64."""
    m = lo.shape[0]
    codes = np.empty(starts[m], dtype=np.uint64)
    boxes = np.empty(starts[m], dtype=np.int64)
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
                    codes[r] = _code(ix, iy, iz)
                    boxes[r] = i
                    r += 1
    return codes, boxes


@njit
def _run_starts(codes):
    """Start of every run of equal codes, and the end: (runs + 1,) int64."""
    r = codes.shape[0]
    n = 1
    for k in range(1, r):
        if codes[k] != codes[k - 1]:
            n += 1
    starts = np.empty(n + 1, dtype=np.int64)
    starts[0] = 0
    n = 1
    for k in range(1, r):
        if codes[k] != codes[k - 1]:
            starts[n] = k
            n += 1
    starts[n] = r
    return starts


@njit
def _reports(lo, hi, origin, inv, code, i, j, order, split):
    """True when boxes i, j overlap and `code` is the cell of their reference point."""
    if split > 0 and (order[i] < split) == (order[j] < split):
        return False
    for k in range(3):
        if lo[i, k] > hi[j, k] or lo[j, k] > hi[i, k]:
            return False
    rx = _cell(max(lo[i, 0], lo[j, 0]), origin[0], inv)
    ry = _cell(max(lo[i, 1], lo[j, 1]), origin[1], inv)
    rz = _cell(max(lo[i, 2], lo[j, 2]), origin[2], inv)
    return _code(rx, ry, rz) == code


@njit
def _candidate_offsets(run_starts, dense):
    """Where each run's L (L - 1) / 2 candidate pairs start in the flat list of all of them
    (dense runs, handled by a finer grid, have none here)."""
    runs = run_starts.shape[0] - 1
    offsets = np.empty(runs + 1, dtype=np.int64)
    offsets[0] = 0
    for u in range(runs):
        size = 0 if dense[u] else run_starts[u + 1] - run_starts[u]
        offsets[u + 1] = offsets[u] + size * (size - 1) // 2
    return offsets


@njit(parallel=True)
def _test_runs(lo, hi, origin, inv, codes, boxes, run_starts, order, split, dense):
    """Test every candidate pair of every run once: hits (sum of L (L - 1) / 2,) uint8 flags in
    run order, and the number of pairs each run reports (runs,) int64."""
    runs = run_starts.shape[0] - 1
    offsets = _candidate_offsets(run_starts, dense)
    hits = np.zeros(offsets[runs], dtype=np.uint8)
    found = np.zeros(runs, dtype=np.int64)
    for u in prange(runs):
        if dense[u]:
            continue
        n = 0
        t = offsets[u]
        code = codes[run_starts[u]]
        for r in range(run_starts[u], run_starts[u + 1]):
            for s in range(r + 1, run_starts[u + 1]):
                if _reports(lo, hi, origin, inv, code, boxes[r], boxes[s], order, split):
                    hits[t] = 1
                    n += 1
                t += 1
        found[u] = n
    return hits, found


@njit(parallel=True)
def _fill_pairs(boxes, run_starts, order, split, hits, pair_starts, dense):
    """The reported pairs in original box numbers: (i, j), i < j (with split: i in A, j in B)."""
    runs = run_starts.shape[0] - 1
    pairs = np.empty((pair_starts[runs], 2), dtype=np.int64)
    offsets = _candidate_offsets(run_starts, dense)
    for u in prange(runs):
        if pair_starts[u + 1] == pair_starts[u]:
            continue
        n = pair_starts[u]
        t = offsets[u]
        for r in range(run_starts[u], run_starts[u + 1]):
            for s in range(r + 1, run_starts[u + 1]):
                if hits[t]:
                    i = order[boxes[r]]
                    j = order[boxes[s]]
                    pairs[n, 0] = min(i, j)
                    pairs[n, 1] = max(i, j)
                    n += 1
                t += 1
    return pairs


@njit
def _in_reference_cell(lo, origin, inv, code, pairs):
    """Which overlapping pairs (k, 2) have their reference point in the cell `code`: (k,) bool."""
    keep = np.empty(pairs.shape[0], dtype=np.bool_)
    for r in range(pairs.shape[0]):
        i = pairs[r, 0]
        j = pairs[r, 1]
        rx = _cell(max(lo[i, 0], lo[j, 0]), origin[0], inv)
        ry = _cell(max(lo[i, 1], lo[j, 1]), origin[1], inv)
        rz = _cell(max(lo[i, 2], lo[j, 2]), origin[2], inv)
        keep[r] = _code(rx, ry, rz) == code
    return keep
