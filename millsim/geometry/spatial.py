"""Candidate pairs of triangles: all pairs whose closed axis-aligned bounding boxes overlap.

An octree over the common box of the two sets (seed paper section 2.1.1): a node is split at its
centre while it holds more than `LEAF_SIZE` boxes and is shallower than `MAX_DEPTH`; the boxes of
a leaf are tested pairwise. A pair is reported only by the leaf that owns the lower corner of the
intersection of its two boxes (cells are half-open, closed at the root's upper faces), so every
pair comes out exactly once without a set of pairs. Large boxes overlap every child: a split
that would leave the fullest child with nearly all of a node's boxes is not made, so a few long
triangles (stock faces) among many small ones (cut detail) cannot make the work quadratic;
unless the node is crowded (pairwise tests far beyond a full leaf's) and its boxes merely lie in
one child, which the split then shrinks. A crowded leaf (at the depth limit, or one no split
separates) is swept along an axis instead of tested pairwise, into a pair buffer that grows as
it fills: time and memory stay about linear in the boxes and the pairs that overlap.
The engine (`millsim.engine.candidates`) and the checker (`millsim.geometry.check`) share it;
the checker's octree (`self_space_pairs`) is adaptive: it splits a node only along the axes that
separate its boxes, about cubic cells (see STRADDLE and ASPECT), while the engine's keeps the
shape its results were recorded with (the order of the pairs decides some of them), but for not
splitting a crowded node along an axis nearly all its boxes straddle (STRADDLE_CROWDED).
For the checker's small per-cut queries (the faces a cut made against its patch) a sweep along
x (`sweep_pairs`) does the same with less overhead.

Boxes are closed: boxes that only touch (a shared face, edge or corner) do overlap, since
triangles touching at a point must be tested.
"""
import threading

import numpy as np

from millsim.compile.jit import inner, leaf, njit
from millsim.errors import InputError


@leaf(inlined=True)
def copy_into(dst, start, src, n):
    """dst[start:start + n] = src[:n] for 1-D or (k, 2) int64 arrays, as a loop: numba's slice
    assignment brings in its shape-error message code, seconds of the first run's compile."""
    if src.ndim == 1:
        for i in range(n):
            dst[start + i] = src[i]
    else:
        for i in range(n):
            for j in range(src.shape[1]):
                dst[start + i, j] = src[i, j]

LEAF_SIZE = 48
MAX_DEPTH = 10


def triangle_boxes(vertices: np.ndarray, faces: np.ndarray):
    """Bounding boxes of triangles.

    vertices : (n, 3) float64;  faces : (m, 3) int64  ->  lo, hi : (m, 3) float64 each
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise InputError(f"face indices must lie in [0, {len(vertices)})")
    lo = np.empty((len(faces), 3))
    hi = np.empty((len(faces), 3))
    _face_boxes(vertices, faces, lo, hi)
    return lo, hi


def box_pairs(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """All pairs of boxes of one set whose closed boxes overlap.

    lo, hi : (m, 3) float64 corners  ->  (k, 2) int64 pairs (i, j), i < j, each pair once
    """
    lo, hi = _as_boxes(lo, hi)
    if len(lo) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    if len(lo) >= PARALLEL_BOXES:
        from millsim.compile.warmup import cores

        if cores() > 1:
            return _box_pairs_in_halves(lo, hi)
    return self_space_pairs(lo, hi, np.int64(LEAF_SIZE), np.int64(MAX_DEPTH))


#: Boxes from which `box_pairs` splits its work between two threads (a workpiece's final check:
#: 0.67 to 0.79 s for bear.nc's 202 K faces on one).
PARALLEL_BOXES = 50_000


def _box_pairs_in_halves(lo, hi):
    """`box_pairs` as two octrees run at once, one on each side of a plane across the set's
    longest axis (at the median of the boxes' centres; the kernel runs without the GIL). A pair
    belongs to the side its overlap's lower corner lies on (below the plane, or at or above it):
    both its boxes reach that side, so that side's octree finds it, and the other side's finding
    is dropped. The same pairs as one octree's, in another order."""
    axis = int(np.argmax(hi.max(axis=0) - lo.min(axis=0)))
    plane = float(np.median(0.5 * (lo[:, axis] + hi[:, axis])))
    sides = (np.flatnonzero(lo[:, axis] < plane), np.flatnonzero(hi[:, axis] >= plane))
    found: list = [None, None]  # per side, its pairs or the exception it raised

    def side(k):
        try:
            ids = sides[k]  # ascending: pairs (i, j) of the side, i < j, stay so as ids
            pairs = ids[self_space_pairs(lo[ids], hi[ids], np.int64(LEAF_SIZE), np.int64(MAX_DEPTH))]
            corner = np.maximum(lo[pairs[:, 0], axis], lo[pairs[:, 1], axis])
            found[k] = pairs[(corner < plane) if k == 0 else (corner >= plane)]
        except BaseException as exc:  # raised in the caller's thread, below
            found[k] = exc

    helper = threading.Thread(target=side, args=(1,), name="millsim-box-pairs", daemon=True)
    helper.start()
    side(0)
    helper.join()
    for result in found:
        if isinstance(result, BaseException):
            raise result
    return np.concatenate(found)


def box_pairs_between(lo_a: np.ndarray, hi_a: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray) -> np.ndarray:
    """All pairs (i in A, j in B) whose closed boxes overlap.

    lo_a, hi_a : (ma, 3) float64;  lo_b, hi_b : (mb, 3) float64  ->  (k, 2) int64 pairs (i, j)
    """
    lo_a, hi_a = _as_boxes(lo_a, hi_a)
    lo_b, hi_b = _as_boxes(lo_b, hi_b)
    return octree_pairs(lo_a, hi_a, lo_b, hi_b, LEAF_SIZE, MAX_DEPTH)


def triangle_pairs(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Pairs of faces of one mesh whose closed bounding boxes overlap: (k, 2) int64, i < j."""
    return box_pairs(*triangle_boxes(vertices, faces))


def triangle_pairs_between(vertices_a, faces_a, vertices_b, faces_b) -> np.ndarray:
    """Pairs (face of A, face of B) whose closed bounding boxes overlap: (k, 2) int64."""
    return box_pairs_between(*triangle_boxes(vertices_a, faces_a), *triangle_boxes(vertices_b, faces_b))


def octree_pairs(lo_a, hi_a, lo_b, hi_b, leaf_size: int, max_depth: int) -> np.ndarray:
    """(k, 2) int64 pairs (box of A, box of B) whose closed boxes overlap, each pair once.
    Only boxes meeting the common box of the two sets take part.

    lo_a, hi_a : (ma, 3) float64;  lo_b, hi_b : (mb, 3) float64 (not validated here)
    """
    return common_space_pairs(lo_a, hi_a, lo_b, hi_b, np.int64(leaf_size), np.int64(max_depth))


@njit
def common_space_pairs(lo_a, hi_a, lo_b, hi_b, leaf_size, max_depth):
    """`octree_pairs`' kernel: the octree over the common box of the two sets, on the boxes
    that meet it (none when a set is empty or the box is)."""
    if lo_a.shape[0] == 0 or lo_b.shape[0] == 0:
        return np.zeros((0, 2), dtype=np.int64)
    box_lo, box_hi, a_ids, b_ids = _common_space(lo_a, hi_a, lo_b, hi_b)
    if len(a_ids) == 0 or len(b_ids) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    return _octree_pairs(lo_a, hi_a, a_ids, lo_b, hi_b, b_ids, box_lo, box_hi, leaf_size, max_depth, False, 0.0)[0]


@njit
def self_space_pairs(lo, hi, leaf_size, max_depth):
    """The pairs (i, j), i < j, of one set of boxes whose closed boxes overlap: `_octree_pairs`
    of the set against itself, each pair once (the leaves keep only the rows with i < j)."""
    if lo.shape[0] < 2:
        return np.zeros((0, 2), dtype=np.int64)
    box_lo, box_hi, ids, _ = _common_space(lo, hi, lo, hi)
    return _octree_pairs(lo, hi, ids, lo, hi, ids, box_lo, box_hi, leaf_size, max_depth, True, True)[0]


def octree_stats(lo_a, hi_a, lo_b=None, hi_b=None, leaf_size=LEAF_SIZE, max_depth=MAX_DEPTH, adaptive=None):
    """The octree's pairs and its figures (`_octree_pairs`' stats: `STAT_OUT_ROWS` ...), for
    tests and benchmarks: of one set of boxes (lo_b, hi_b None; pairs i < j, as
    `self_space_pairs`) or between two (as `common_space_pairs`); adaptive None: as those
    choose it. Not validated here. Returns ((k, 2) int64 pairs, (N_STATS,) int64 stats)."""
    ordered = lo_b is None
    if ordered:
        lo_b, hi_b = lo_a, hi_a
    if adaptive is None:
        adaptive = ordered
    if len(lo_a) == 0 or len(lo_b) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(N_STATS, dtype=np.int64)
    box_lo, box_hi, a_ids, b_ids = _common_space(lo_a, hi_a, lo_b, hi_b)
    if len(a_ids) == 0 or len(b_ids) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(N_STATS, dtype=np.int64)
    return _octree_pairs(lo_a, hi_a, a_ids, lo_b, hi_b, b_ids, box_lo, box_hi, np.int64(leaf_size),
                         np.int64(max_depth), ordered, bool(adaptive))


@njit
def _common_space(lo_a, hi_a, lo_b, hi_b):
    """The common box of two non-empty box sets (the intersection of their bounding boxes) and
    the ids of each set's boxes that meet it (none when it is empty)."""
    box_lo = np.empty(3)
    box_hi = np.empty(3)
    for k in range(3):
        box_lo[k] = max(lo_a[:, k].min(), lo_b[:, k].min())
        box_hi[k] = min(hi_a[:, k].max(), hi_b[:, k].max())
    if box_lo[0] > box_hi[0] or box_lo[1] > box_hi[1] or box_lo[2] > box_hi[2]:
        return box_lo, box_hi, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return box_lo, box_hi, _meeting(lo_a, hi_a, box_lo, box_hi), _meeting(lo_b, hi_b, box_lo, box_hi)


@njit
def _meeting(lo, hi, box_lo, box_hi):
    """Ids of the boxes [lo, hi] that meet the closed box [box_lo, box_hi], ascending."""
    out = np.empty(len(lo), dtype=np.int64)
    n = 0
    for i in range(len(lo)):
        if (lo[i, 0] <= box_hi[0] and lo[i, 1] <= box_hi[1] and lo[i, 2] <= box_hi[2]
                and hi[i, 0] >= box_lo[0] and hi[i, 1] >= box_lo[1] and hi[i, 2] >= box_lo[2]):
            out[n] = i
            n += 1
    return out[:n]


def sweep_pairs(lo_a, hi_a, lo_b, hi_b) -> np.ndarray:
    """(k, 2) int64 pairs (box of A, box of B) whose closed boxes overlap, each pair once, by a
    sweep along x (both sets sorted by their lower x; each box is tested against the boxes of
    the other set still open at its lower x). For a few thousand boxes; not validated here.

    lo_a, hi_a : (ma, 3) float64;  lo_b, hi_b : (mb, 3) float64
    """
    if len(lo_a) == 0 or len(lo_b) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    lo_a = np.ascontiguousarray(lo_a, dtype=np.float64)
    lo_b = np.ascontiguousarray(lo_b, dtype=np.float64)
    # sorted here: numba's own argsort would add seconds to the first run's compile time
    return _sweep_pairs(lo_a, np.ascontiguousarray(hi_a, dtype=np.float64), lo_b,
                        np.ascontiguousarray(hi_b, dtype=np.float64), np.argsort(lo_a[:, 0], kind="stable"),
                        np.argsort(lo_b[:, 0], kind="stable"), 0)


@leaf(inlined=True)
def lower_bound(a, lo, hi, x):
    """The first index i in [lo, hi) with a[i] >= x, or hi (a[lo:hi] ascending): what
    lo + np.searchsorted(a[lo:hi], x) gives, without the view's reference counts."""
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(shared=True)
def stable_order(keys):
    """np.argsort(keys, kind="stable") for (n,) int64 or float64 keys without NaN, as a bottom-up
    merge sort (numba's own argsort costs seconds of compile time), for kernels that sort
    (`sweep_pairs_sorting`, the crossings' keys, a patch's vertices)."""
    n = len(keys)
    order = np.arange(n)
    spare = np.empty(n, dtype=np.int64)
    width = 1
    while width < n:
        for lo in range(0, n, 2 * width):
            mid = min(lo + width, n)
            hi = min(lo + 2 * width, n)
            i, j, k = lo, mid, lo
            while i < mid and j < hi:
                if keys[order[j]] < keys[order[i]]:  # the left run first on ties: stable
                    spare[k] = order[j]
                    j += 1
                else:
                    spare[k] = order[i]
                    i += 1
                k += 1
            while i < mid:
                spare[k] = order[i]
                i += 1
                k += 1
            while j < hi:
                spare[k] = order[j]
                j += 1
                k += 1
        order, spare = spare, order
        width *= 2
    return order


#: Boxes of each set whose sizes `sweep_pairs_sorting` samples to choose its axis.
AXIS_SAMPLE = 32


@njit
def sweep_pairs_sorting(lo_a, hi_a, lo_b, hi_b):
    """The pairs `sweep_pairs` finds, in another order, for kernels that only count or test
    them: the sweep runs along the axis where the boxes overlap least, the one with the largest
    extent of both sets against the sum of their median box sizes (medians of AXIS_SAMPLE
    boxes a set). A raster's patch lies along its pass, where a sweep along x would test most
    pairs."""
    if lo_a.shape[0] == 0 or lo_b.shape[0] == 0:
        return np.zeros((0, 2), dtype=np.int64)
    best = sweep_axis(lo_a, hi_a, lo_b, hi_b)
    return _sweep_pairs(lo_a, hi_a, lo_b, hi_b, stable_order(lo_a[:, best].copy()), stable_order(lo_b[:, best].copy()),
                        best)


@inner
def sweep_axis(lo_a, hi_a, lo_b, hi_b):
    """The axis a box sweep of two non-empty sets runs along (`sweep_pairs_sorting`): the one
    with the largest extent of both sets against the sum of their median box sizes."""
    best = 0
    best_ratio = -1.0
    for k in range(3):
        low = min(lo_a[:, k].min(), lo_b[:, k].min())
        high = max(hi_a[:, k].max(), hi_b[:, k].max())
        typical = _sampled_median_size(lo_a, hi_a, k) + _sampled_median_size(lo_b, hi_b, k)
        ratio = (high - low) / typical if typical > 0.0 else np.inf
        if ratio > best_ratio:
            best, best_ratio = k, ratio
    return best


@inner
def _sampled_median_size(lo, hi, k):
    """The median size along axis k of up to AXIS_SAMPLE boxes taken evenly from lo, hi."""
    n = lo.shape[0]
    m = min(n, AXIS_SAMPLE)
    sample = np.empty(m)
    for i in range(m):
        r = i * n // m
        v = hi[r, k] - lo[r, k]
        j = i
        while j > 0 and sample[j - 1] > v:  # insertion, kept ascending
            sample[j] = sample[j - 1]
            j -= 1
        sample[j] = v
    return sample[m // 2]


#: Cells at most in the grid of `near_boxes` (a byte each).
NEAR_CELLS = 1 << 22


def near_boxes(lo, hi, q_lo, q_hi) -> np.ndarray:
    """(m,) bool: a superset of the boxes [lo, hi] that meet some query box [q_lo, q_hi] (closed
    boxes), from a uniform grid over the query boxes: a box is kept when a cell it covers is
    covered by a query box. Two closed boxes that meet share a point, whose cell both cover, so
    none is missed. The cells are about twice the median query box (at most NEAR_CELLS of them).

    lo, hi : (m, 3) float64;  q_lo, q_hi : (k, 3) float64
    """
    lo = np.ascontiguousarray(lo, dtype=np.float64)
    hi = np.ascontiguousarray(hi, dtype=np.float64)
    if len(q_lo) == 0:
        return np.zeros(len(lo), dtype=np.bool_)
    q_lo = np.ascontiguousarray(q_lo, dtype=np.float64)
    q_hi = np.ascontiguousarray(q_hi, dtype=np.float64)
    origin = q_lo.min(axis=0)
    extent = q_hi.max(axis=0) - origin
    size = float(np.median((q_hi - q_lo).max(axis=1)))
    cell = max(2.0 * size, float(extent.max()) / 2.0 ** 20, 1e-300)
    while np.prod(np.floor(extent / cell) + 1.0) > NEAR_CELLS:
        cell *= 2.0
    dims = (np.floor(extent / cell) + 1.0).astype(np.int64)
    return _near_boxes(lo, hi, q_lo, q_hi, origin, q_hi.max(axis=0), np.float64(cell), dims)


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


# ------------------------------------------------------------------ kernels


@njit
def _face_boxes(vertices, faces, lo, hi):
    for f in range(faces.shape[0]):
        for k in range(3):
            a = vertices[faces[f, 0], k]
            b = vertices[faces[f, 1], k]
            c = vertices[faces[f, 2], k]
            lo[f, k] = min(a, b, c)
            hi[f, k] = max(a, b, c)


def face_boxes(vertices: np.ndarray, faces: np.ndarray):
    """(m, 3) lower and (m, 3) upper corners of each face's axis-aligned box."""
    lo = np.empty((len(faces), 3))
    hi = np.empty((len(faces), 3))
    _face_boxes(np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int64), lo, hi)
    return lo, hi


@leaf
def _child_bits(flo, fhi, pool, start, n, mid, split, counts, bits):
    """bits[start + i] = the children of a node split at mid along the axes `split` that face
    pool[start + i] meets (bit c for child c; a child with a bit on an axis that is not split
    does not exist), for i < n; adds to counts[c] the faces that meet child c. The faces all
    meet the node, so on each split axis a face meets the lower half when it starts at or below
    mid and the upper half when it ends at or above it."""
    # children with bit k clear (lower on axis k) and set (upper)
    lower = (0x55, 0x33, 0x0F)
    for i in range(start, start + n):
        f = pool[i]
        b = 0xFF
        for k in range(3):
            # without branches (which side a box lies on is unpredictable): only the upper
            # children when it starts above mid, only the lower ones when it ends below it or
            # the axis is not split
            upper_only = np.int64(split[k] & (flo[f, k] > mid[k]))
            lower_only = np.int64((not split[k]) | (fhi[f, k] < mid[k]))
            b &= (0xFF ^ (lower[k] * upper_only)) & (lower[k] | (0xFF * (1 - lower_only)))
        bits[i] = b
        for child in range(8):
            counts[child] += (b >> child) & 1


@leaf
def _count_children(alo, ahi, blo, bhi, pool, a0, na, b0, nb, mid, split, count_a, count_b, bits, ordered):
    """`_child_bits` of a node's boxes of both sides (ordered: B's are A's, counted once):
    count_a, count_b per child, the bits per pool entry. Returns the copies of boxes the
    children would hold, both sides."""
    copies = 0
    for child in range(8):
        count_a[child] = 0
        count_b[child] = 0
    _child_bits(alo, ahi, pool, a0, na, mid, split, count_a, bits)
    if ordered:
        for child in range(8):
            count_b[child] = count_a[child]
    else:
        _child_bits(blo, bhi, pool, b0, nb, mid, split, count_b, bits)
    for child in range(8):
        copies += count_a[child] + count_b[child]
    return copies


@leaf
def _cubic_axes(lo, hi, split):
    """Of the axes `split`, keeps those at least 1 / ASPECT as long as the longest of them."""
    longest = 0.0
    for k in range(3):
        if split[k]:
            longest = max(longest, hi[k] - lo[k])
    for k in range(3):
        split[k] = split[k] and (hi[k] - lo[k]) * ASPECT >= longest


@leaf
def _straddles(flo, fhi, pool, start, n, mid, split, straddle):
    """Adds to straddle[k] the faces pool[start:start + n] that meet both halves of a node
    split at mid along axis k (those that start at or below mid and end at or above it), for
    the axes `split` (`_child_bits`' rule)."""
    for i in range(start, start + n):
        f = pool[i]
        for k in range(3):
            straddle[k] += np.int64(split[k] & (flo[f, k] <= mid[k]) & (fhi[f, k] >= mid[k]))


#: A node is crowded when testing its boxes pairwise would take more than CROWDED times the
#: tests of a full leaf ((leaf_size / 2) ** 2 pairs): a crowded leaf (at the depth limit, or
#: one that no split separates) is swept instead (`_sweep_leaf`), in time and memory about
#: linear in its boxes and the pairs that really overlap, where a pairwise test would take the
#: square of its boxes in both (issue 33: a 118,399-box leaf asked for a 224 GB pair buffer).
CROWDED = 16
#: A crowded node whose fullest child would keep at least 90 % of its boxes is split all the
#: same when its children hold at most SPLIT_COPIES / 2 copies of each box on average (the
#: boxes are concentrated in one child, not spanning them all): the split then makes progress
#: (the child's cell is an eighth of the node's) at a linear cost.
SPLIT_COPIES = 3
#: Per-call figures `_octree_pairs` keeps in its `stats` (for tests and benchmarks): the most
#: rows its pair buffer had, the most ids its pool had, the most entries (ids or floats) a
#: sweep's scratch had at once (a bound: 8 a box of the leaf, its axis's sorted ends included), the leaves swept, the crowded nodes split that the 90 % rule alone would have kept
#: whole, and the box pairs tested in leaves tested pairwise.
STAT_OUT_ROWS, STAT_POOL, STAT_SWEEP_SCRATCH, STAT_SWEPT, STAT_SPLIT_CROWDED, STAT_LEAF_TESTS = range(6)
N_STATS = 6
#: The adaptive octree (`self_space_pairs`, the final check's) splits a node only along the
#: axes that separate its boxes: those that more than STRADDLE of its boxes do not straddle
#: (a box across the middle goes to both halves: splitting an axis most boxes span, such as
#: the length of 100,000 strips of a face, only copies them, a million copies at depth 10),
#: and of those the ones at least 1 / ASPECT as long as the longest, so that cells stay about
#: cubic (split along every axis, a flat stock's cells become far thinner than its faces and
#: each face lands in many leaves: cameo's final check took 287 M pairwise tests, against 89 M
#: with cubic cells). A node with no such axis is a leaf. The Boolean's candidates
#: (`common_space_pairs`) split along every axis with room: its results depend on the order
#: of the pairs, which the octree's shape decides, and the milling goldens (tests/regression)
#: hold that order.
ASPECT = 2.0
STRADDLE = 0.5
#: The other octree (`common_space_pairs`) does so only in crowded nodes, along the axes more
#: than STRADDLE_CROWDED of their boxes straddle.
STRADDLE_CROWDED = 0.9


@njit(shared=True)
def _octree_pairs(alo, ahi, a_ids, blo, bhi, b_ids, root_lo, root_hi, leaf_size, max_depth, ordered, adaptive):
    """The overlapping pairs (a box of A, a box of B) among a_ids and b_ids, each once (see the
    module docstring); `ordered` (A and B the same set, b_ids a_ids): only those with the A id
    below the B id, each node's ids held once for both sides. `adaptive`: a node is split only along the axes that separate its boxes (see STRADDLE
    and ASPECT); else along every axis with room. Returns (pairs, stats): stats as `N_STATS`
    int64 (`STAT_OUT_ROWS` ...).

    Memory is linear in the boxes and the pairs found: a leaf tested pairwise holds at most
    CROWDED * (leaf_size / 2) ** 2 pairs of boxes (so room for all of them is a bounded
    reserve), and a crowded one is swept into the buffer grown as it fills (`_sweep_leaf`)."""
    stats = np.zeros(N_STATS, dtype=np.int64)
    crowded = max(np.int64(1), CROWDED * leaf_size * leaf_size // 4)
    cap = 1024
    out = np.empty((cap, 2), dtype=np.int64)
    n_out = 0
    # The nodes still to visit, last in first out (children pushed in order, the last visited
    # first): box, depth, and where their A and B ids lie in `pool`. A node's children append
    # their ids after all live ones; when a node is taken, every node pushed after it is done,
    # so the pool is cut back to the end of its ids.
    frames = 8 * (max_depth + 1) + 1
    f_lo = np.empty((frames, 3))
    f_hi = np.empty((frames, 3))
    f_info = np.empty((frames, 5), dtype=np.int64)  # depth, A start, A count, B start, B count
    # (ordered: B's ids are A's, held once; a node's B range is its A range)
    pool = np.empty(max(1024, 2 * (len(a_ids) + (0 if ordered else len(b_ids)))), dtype=np.int64)
    bits = np.empty(len(pool), dtype=np.uint8)  # per pool entry, the children its box meets
    copy_into(pool, 0, a_ids, len(a_ids))
    if not ordered:
        copy_into(pool, len(a_ids), b_ids, len(b_ids))
    for k in range(3):
        f_lo[0, k] = root_lo[k]
        f_hi[0, k] = root_hi[k]
    f_info[0, 0], f_info[0, 1], f_info[0, 2] = 0, 0, len(a_ids)
    f_info[0, 3], f_info[0, 4] = 0 if ordered else len(a_ids), len(b_ids)
    top = 1
    lo = np.empty(3)
    hi = np.empty(3)
    mid = np.empty(3)
    split = np.empty(3, dtype=np.bool_)
    room = np.empty(3, dtype=np.bool_)
    keep = np.empty(3, dtype=np.bool_)
    straddle = np.zeros(3, dtype=np.int64)  # per axis, the boxes across the node's middle
    count_a = np.zeros(8, dtype=np.int64)  # per child, the boxes of each side that meet it
    count_b = np.zeros(8, dtype=np.int64)
    fill_a = np.empty(8, dtype=np.int64)  # per child taken, where its ids go in the pool
    fill_b = np.empty(8, dtype=np.int64)
    while top > 0:
        top -= 1
        for k in range(3):
            lo[k] = f_lo[top, k]
            hi[k] = f_hi[top, k]
        depth, a0, na, b0, nb = f_info[top, 0], f_info[top, 1], f_info[top, 2], f_info[top, 3], f_info[top, 4]
        used = a0 + na if ordered else b0 + nb
        if na == 0 or nb == 0:
            continue
        is_crowded = na * nb > crowded
        is_leaf = na + nb <= leaf_size or depth >= max_depth
        # an axis without room to split (zero or one-ulp extent) keeps one child, so that the
        # half-open ownership rule still gives every point exactly one cell; adaptive: so does
        # an axis less than 1 / ASPECT of the longest
        for k in range(3):
            mid[k] = 0.5 * (lo[k] + hi[k])
            room[k] = lo[k] < mid[k] < hi[k]
            split[k] = room[k]
        if adaptive:
            _cubic_axes(lo, hi, split)
        copies = 0
        if not is_leaf:
            copies = _count_children(alo, ahi, blo, bhi, pool, a0, na, b0, nb, mid, split, count_a, count_b, bits,
                                     ordered)
            # and so does an axis more than `limit` of the boxes straddle (adaptive, or in a
            # crowded node): a box across the middle goes to both halves, so one can only be
            # when the copies beyond one a box pass the limit; the straddles are counted then
            limit = STRADDLE if adaptive else STRADDLE_CROWDED
            if (adaptive or is_crowded) and copies - (na + nb) > limit * (na + nb):
                straddle[:] = 0
                _straddles(alo, ahi, pool, a0, na, mid, room, straddle)
                boxes = na
                if not ordered:
                    _straddles(blo, bhi, pool, b0, nb, mid, room, straddle)
                    boxes += nb
                changed = False
                for k in range(3):
                    keep[k] = room[k] and straddle[k] <= limit * boxes
                    if not adaptive:
                        keep[k] = keep[k] and split[k]
                if adaptive:
                    _cubic_axes(lo, hi, keep)
                for k in range(3):
                    changed = changed or keep[k] != split[k]
                    split[k] = keep[k]
                if changed:
                    is_leaf = not (split[0] or split[1] or split[2])
                    if not is_leaf:
                        copies = _count_children(alo, ahi, blo, bhi, pool, a0, na, b0, nb, mid, split, count_a,
                                                 count_b, bits, ordered)
        if not is_leaf:
            # large triangles overlap every child: when a split would not separate the node's
            # triangles (the fullest child keeps nearly all of them), it only multiplies work;
            # unless the node is crowded and its boxes only lie in one child (then the split
            # shrinks their cell and the next ones separate them)
            fullest = 0
            for child in range(8):
                fullest = max(fullest, count_a[child] + count_b[child])
            if fullest * 10 >= 9 * (na + nb):
                if is_crowded and copies * 2 <= SPLIT_COPIES * (na + nb):
                    stats[STAT_SPLIT_CROWDED] += 1
                else:
                    is_leaf = True
        if is_leaf:
            if is_crowded:
                out, n_out = _sweep_leaf(alo, ahi, pool, a0, na, blo, bhi, b0, nb, lo, hi, root_hi, out, n_out,
                                         ordered, stats)
                cap = out.shape[0]
                stats[STAT_SWEPT] += 1
                continue
            # room for every pair of the leaf first (an array reassigned in the loop below
            # would be reloaded and reference counted at every write)
            if n_out + na * nb > cap:
                cap = max(2 * cap, n_out + na * nb)
                grown = np.empty((cap, 2), dtype=np.int64)
                copy_into(grown, 0, out, n_out)
                out = grown
            stats[STAT_LEAF_TESTS] += na * nb
            n_out = _leaf_pairs(alo, ahi, pool[a0:a0 + na], blo, bhi, pool[b0:b0 + nb], lo, hi, root_hi, out,
                                n_out, ordered)
            continue
        # the children with boxes of both sides, in order, each its A ids then its B ids after
        # the live ones (a child of an axis that is not split has no boxes)
        # (with a spare slot after each run of ids: the scatter writes every child's next slot
        # for every box, and a full run's next slot is that spare one; an untaken child's slot
        # is pool[end], past them all)
        end = used
        taken = 0  # bit c: child c is taken
        for child in range(8):
            if count_a[child] > 0 and count_b[child] > 0:
                taken |= 1 << child
                fill_a[child] = end
                if ordered:
                    fill_b[child] = end
                    end += count_a[child] + 1
                else:
                    fill_b[child] = end + count_a[child] + 1
                    end += count_a[child] + count_b[child] + 2
        for child in range(8):
            if not (taken >> child) & 1:
                fill_a[child] = end
                fill_b[child] = end
        if end >= len(pool):
            grown_pool = np.empty(2 * end, dtype=np.int64)
            copy_into(grown_pool, 0, pool, used)
            pool = grown_pool
            grown_bits = np.empty(2 * end, dtype=np.uint8)
            for i in range(used):
                grown_bits[i] = bits[i]
            bits = grown_bits
        for child in range(8):
            if not (taken >> child) & 1:
                continue
            for k in range(3):
                f_lo[top, k] = lo[k]
                f_hi[top, k] = hi[k]
                if split[k]:
                    if (child >> k) & 1:
                        f_lo[top, k] = mid[k]
                    else:
                        f_hi[top, k] = mid[k]
            f_info[top, 0], f_info[top, 1], f_info[top, 2] = depth + 1, fill_a[child], count_a[child]
            f_info[top, 3], f_info[top, 4] = fill_b[child], count_b[child]
            top += 1
        # one pass a side hands each box to its children (in order, so each child's ids keep
        # the node's order)
        _scatter_to_children(pool, bits, a0, na, fill_a, taken)
        if not ordered:
            _scatter_to_children(pool, bits, b0, nb, fill_b, taken)
    stats[STAT_OUT_ROWS] = max(stats[STAT_OUT_ROWS], out.shape[0])
    stats[STAT_POOL] = len(pool)
    return out[:n_out], stats


@leaf
def _scatter_to_children(pool, bits, start, n, fill, taken):
    """Copy each of pool[start:start + n] to pool[fill[c]], advancing fill[c], for every child
    c whose bit it has (`_child_bits`) and that is taken (bit c of `taken`); the children's ids
    lie after the node's own. Without branches (which children a box meets is unpredictable):
    every child's next slot is written, and advanced only for those (`_octree_pairs` leaves a
    spare slot after each run for the writes past its end)."""
    for i in range(start, start + n):
        b = np.int64(bits[i]) & taken
        f = pool[i]
        for child in range(8):
            pool[fill[child]] = f
            fill[child] += (b >> child) & 1


@leaf
def _leaf_pairs(alo, ahi, la, blo, bhi, lb, lo, hi, root_hi, out, n_out, ordered):
    """A leaf's overlapping pairs whose overlap's lower corner the leaf owns (a point belongs to
    the half-open cell [lo, hi), closed at the root's upper faces), with `ordered` only those
    whose A id is below their B id, into out from row n_out (room for all); returns the new row count. Branch-free: each pair's row is
    written and kept only when both tests hold, since which pairs overlap is unpredictable and
    a mispredicted branch per pair cost three times the tests."""
    lo0, lo1, lo2 = lo[0], lo[1], lo[2]
    hi0, hi1, hi2 = hi[0], hi[1], hi[2]
    # on an axis where the leaf reaches the root's upper face, that face is the leaf's too
    top0, top1, top2 = hi0 == root_hi[0], hi1 == root_hi[1], hi2 == root_hi[2]
    any_order = not ordered
    for i in range(len(la)):
        fa = la[i]
        al0, al1, al2 = alo[fa, 0], alo[fa, 1], alo[fa, 2]
        ah0, ah1, ah2 = ahi[fa, 0], ahi[fa, 1], ahi[fa, 2]
        for j in range(len(lb)):
            fb = lb[j]
            bl0, bl1, bl2 = blo[fb, 0], blo[fb, 1], blo[fb, 2]
            overlap = ((al0 <= bhi[fb, 0]) & (bl0 <= ah0) & (al1 <= bhi[fb, 1]) & (bl1 <= ah1)
                       & (al2 <= bhi[fb, 2]) & (bl2 <= ah2))
            c0, c1, c2 = max(al0, bl0), max(al1, bl1), max(al2, bl2)
            owned = ((c0 >= lo0) & ((c0 < hi0) | top0) & (c1 >= lo1) & ((c1 < hi1) | top1)
                     & (c2 >= lo2) & ((c2 < hi2) | top2))
            out[n_out, 0] = fa
            out[n_out, 1] = fb
            n_out += overlap & owned & (any_order | (fa < fb))
    return n_out


@inner
def _sweep_leaf(alo, ahi, pool, a0, na, blo, bhi, b0, nb, lo, hi, root_hi, out, n_out, ordered, stats):
    """A crowded leaf's pairs, those `_leaf_pairs` would give, by a sweep along one axis (the
    one `_leaf_axis` picks): the boxes in the order of their lower ends on it, each tested
    against the boxes of the other set still open there (with `ordered`, A and B the same set:
    against the boxes of the set still open). Only pairs the leaf owns are written: since a
    box is tested against those that start at or before it on the axis, the lower corner of
    their overlap lies at its lower end on that axis, so a box starting outside the cell's
    half-open extent there is only opened. Time about linear in the boxes and the pairs
    overlapping on the axis, memory in the boxes and the pairs written: into out from row
    n_out, grown (doubled) as it fills. Returns (out, n_out)."""
    ax = _leaf_axis(alo, ahi, pool, a0, na, blo, bhi, b0, nb, lo, hi, ordered)
    start = lo[ax]
    stop = hi[ax]
    last = stop == root_hi[ax]  # the cell owns its upper face there too
    keys_a = np.empty(na)
    for i in range(na):
        keys_a[i] = alo[pool[a0 + i], ax]
    order_a = stable_order(keys_a)
    open_a = np.empty(na, dtype=np.int64)
    n_open_a = 0
    if ordered:
        stats[STAT_SWEEP_SCRATCH] = max(stats[STAT_SWEEP_SCRATCH], 8 * na)
        for r in range(na):
            f = pool[a0 + order_a[r]]
            x = alo[f, ax]
            if x >= start and (x < stop or last):
                if n_out + n_open_a > out.shape[0]:
                    out = _grown_rows(out, n_out, n_open_a)
                n_open_a, n_out = _scan_owned(alo, ahi, f, alo, ahi, open_a, n_open_a, True, True, out, n_out, ax,
                                              lo, hi, root_hi)
            open_a[n_open_a] = f
            n_open_a += 1
        return out, n_out
    stats[STAT_SWEEP_SCRATCH] = max(stats[STAT_SWEEP_SCRATCH], 8 * (na + nb))
    keys_b = np.empty(nb)
    for j in range(nb):
        keys_b[j] = blo[pool[b0 + j], ax]
    order_b = stable_order(keys_b)
    open_b = np.empty(nb, dtype=np.int64)
    n_open_b = 0
    i = 0
    j = 0
    while i < na or j < nb:
        # a box of A goes first on an equal lower end: the box of B after it still sees it open
        if j >= nb or (i < na and alo[pool[a0 + order_a[i]], ax] <= blo[pool[b0 + order_b[j]], ax]):
            f = pool[a0 + order_a[i]]
            i += 1
            x = alo[f, ax]
            if x >= start and (x < stop or last):
                if n_out + n_open_b > out.shape[0]:
                    out = _grown_rows(out, n_out, n_open_b)
                n_open_b, n_out = _scan_owned(alo, ahi, f, blo, bhi, open_b, n_open_b, True, False, out, n_out, ax,
                                              lo, hi, root_hi)
            open_a[n_open_a] = f
            n_open_a += 1
        else:
            f = pool[b0 + order_b[j]]
            j += 1
            x = blo[f, ax]
            if x >= start and (x < stop or last):
                if n_out + n_open_a > out.shape[0]:
                    out = _grown_rows(out, n_out, n_open_a)
                n_open_a, n_out = _scan_owned(blo, bhi, f, alo, ahi, open_a, n_open_a, False, False, out, n_out, ax,
                                              lo, hi, root_hi)
            open_b[n_open_b] = f
            n_open_b += 1
    return out, n_out


@inner
def _grown_rows(out, n_out, more):
    """A copy of out's first n_out rows in a buffer of twice its rows and `more`."""
    grown = np.empty((2 * out.shape[0] + more, 2), dtype=np.int64)
    copy_into(grown, 0, out, n_out)
    return grown


@inner
def _leaf_axis(alo, ahi, pool, a0, na, blo, bhi, b0, nb, lo, hi, ordered):
    """The axis `_sweep_leaf` sweeps a leaf along: the one where the fewest pairs of its boxes
    (a box of A and one of B; ordered: two of A), cut to the cell, overlap, which are the pairs
    the sweep tests. Counted from the sorted ends: for each box of A, the boxes of B starting at
    or below its upper end less those ending below its lower end. Among the axes where the cell
    has an extent (0 when it has none). Boxes that coincide on an axis (a plane of coplanar
    faces, on the axis across it) all overlap there, however little of the cell they cover."""
    best = 0
    best_count = np.int64(-1)
    a_lo = np.empty(na)
    a_hi = np.empty(na)
    m = na if ordered else nb
    b_lo = np.empty(m)
    b_hi = np.empty(m)
    for k in range(3):
        if not hi[k] > lo[k]:
            continue
        for i in range(na):
            f = pool[a0 + i]
            a_lo[i] = max(alo[f, k], lo[k])
            a_hi[i] = min(ahi[f, k], hi[k])
        for j in range(m):
            if ordered:
                b_lo[j] = a_lo[j]
                b_hi[j] = a_hi[j]
            else:
                g = pool[b0 + j]
                b_lo[j] = max(blo[g, k], lo[k])
                b_hi[j] = min(bhi[g, k], hi[k])
        starts = _sorted_values(b_lo)
        ends = _sorted_values(b_hi)
        count = np.int64(0)
        for i in range(na):
            # B's boxes starting at or below a_hi[i], less those ending below a_lo[i]
            count += lower_bound(starts, 0, m, np.nextafter(a_hi[i], np.inf)) - lower_bound(ends, 0, m, a_lo[i])
        if best_count < 0 or count < best_count:
            best, best_count = k, count
    return best


@inner
def _sorted_values(values):
    """values in ascending order (through `stable_order`, whose merge sort is compiled anyway)."""
    order = stable_order(values)
    out = np.empty(len(values))
    for i in range(len(values)):
        out[i] = values[order[i]]
    return out


@leaf
def _scan_owned(lo_me, hi_me, f, lo_other, hi_other, opened, n_opened, f_is_a, ordered, out, n_out, ax, lo, hi,
                root_hi):
    """Box f, whose lower end on axis ax is at or after those of the open boxes and inside the
    cell's extent there, against the open boxes of the other set (`_sweep_leaf`): drops those
    closed before f's lower end and writes the overlapping pairs whose overlap's lower corner
    the cell [lo, hi) owns on the two other axes (closed at the root's upper faces) into out
    from row n_out (room for n_opened more): A's id first, with `ordered` the lower id first.
    Branch-free, as `_leaf_pairs`. Returns (open count, n_out)."""
    x = lo_me[f, ax]
    u = 1 if ax == 0 else 0  # the two other axes
    w = 1 if ax == 2 else 2
    lo_u, lo_w, hi_u, hi_w = lo[u], lo[w], hi[u], hi[w]
    top_u, top_w = hi_u == root_hi[u], hi_w == root_hi[w]
    fl_u, fh_u, fl_w, fh_w = lo_me[f, u], hi_me[f, u], lo_me[f, w], hi_me[f, w]
    kept = 0
    for k in range(n_opened):
        g = opened[k]
        still_open = hi_other[g, ax] >= x  # else closed before x: it meets no later box
        opened[kept] = g
        kept += still_open
        gl_u, gl_w = lo_other[g, u], lo_other[g, w]
        overlap = still_open & (fl_u <= hi_other[g, u]) & (gl_u <= fh_u) & (fl_w <= hi_other[g, w]) & (gl_w <= fh_w)
        c_u, c_w = max(fl_u, gl_u), max(fl_w, gl_w)
        owned = (c_u >= lo_u) & ((c_u < hi_u) | top_u) & (c_w >= lo_w) & ((c_w < hi_w) | top_w)
        if ordered:
            out[n_out, 0] = min(f, g)
            out[n_out, 1] = max(f, g)
        elif f_is_a:
            out[n_out, 0] = f
            out[n_out, 1] = g
        else:
            out[n_out, 0] = g
            out[n_out, 1] = f
        n_out += overlap & owned
    return kept, n_out


@leaf(inlined=True)
def _cell_range(lo, hi, f, origin, cell, dims, out):
    """The cells box f covers, clamped to the grid: out[0:3] low, out[3:6] high indices. The same
    formula for every coordinate keeps it monotone, so boxes that meet share a cell."""
    for k in range(3):
        top = float(dims[k] - 1)  # clamped as floats: a far box's index may not fit an integer
        out[k] = int(min(max(np.floor((lo[f, k] - origin[k]) / cell), 0.0), top))
        out[3 + k] = int(min(max(np.floor((hi[f, k] - origin[k]) / cell), 0.0), top))


@njit
def _near_boxes(lo, hi, q_lo, q_hi, origin, top, cell, dims):
    marked = np.zeros(dims[0] * dims[1] * dims[2], dtype=np.uint8)
    r = np.empty(6, dtype=np.int64)
    for f in range(q_lo.shape[0]):
        _cell_range(q_lo, q_hi, f, origin, cell, dims, r)
        for i in range(r[0], r[3] + 1):
            for j in range(r[1], r[4] + 1):
                for k in range(r[2], r[5] + 1):
                    marked[(i * dims[1] + j) * dims[2] + k] = 1
    near = np.zeros(lo.shape[0], dtype=np.bool_)
    for f in range(lo.shape[0]):
        if (lo[f, 0] > top[0] or lo[f, 1] > top[1] or lo[f, 2] > top[2] or hi[f, 0] < origin[0]
                or hi[f, 1] < origin[1] or hi[f, 2] < origin[2]):
            continue  # apart from the box of all the queries
        _cell_range(lo, hi, f, origin, cell, dims, r)
        found = False
        for i in range(r[0], r[3] + 1):
            for j in range(r[1], r[4] + 1):
                for k in range(r[2], r[5] + 1):
                    if marked[(i * dims[1] + j) * dims[2] + k]:
                        found = True
                        break
                if found:
                    break
            if found:
                break
        near[f] = found
    return near


@leaf
def _scan_open(lo_me, hi_me, f, lo_other, hi_other, opened, n_opened, f_is_a, out, n_out, ax):
    """Box f against the open boxes of the other set: drops those closed before f's lower end
    on the sweep's axis `ax` and writes the overlapping pairs into out from row n_out (A's id
    first; out has room for n_opened more). Returns (open count, n_out)."""
    x = lo_me[f, ax]
    u = 1 if ax == 0 else 0  # the two other axes
    w = 1 if ax == 2 else 2
    kept = 0
    for k in range(n_opened):
        g = opened[k]
        if hi_other[g, ax] < x:
            continue  # closed before x: it meets no later box
        opened[kept] = g
        kept += 1
        if (lo_me[f, u] <= hi_other[g, u] and lo_other[g, u] <= hi_me[f, u]
                and lo_me[f, w] <= hi_other[g, w] and lo_other[g, w] <= hi_me[f, w]):
            out[n_out, 0] = f if f_is_a else g
            out[n_out, 1] = g if f_is_a else f
            n_out += 1
    return kept, n_out


@njit(shared=True)
def _sweep_pairs(lo_a, hi_a, lo_b, hi_b, order_a, order_b, ax):
    """sweep_pairs along axis `ax` (0 for x) with the boxes' orders by their lower end on it
    given."""
    na = lo_a.shape[0]
    nb = lo_b.shape[0]
    open_a = np.empty(na, dtype=np.int64)
    open_b = np.empty(nb, dtype=np.int64)
    n_open_a = 0
    n_open_b = 0
    out = np.empty((max(na + nb, 16), 2), dtype=np.int64)
    n_out = 0
    i = 0
    j = 0
    while i < na or j < nb:
        # room for every open box first: an array reassigned inside the scan would be reloaded
        # (and reference counted) at every write, which costs ten times the scan
        if n_out + max(n_open_a, n_open_b) > out.shape[0]:
            grown = np.empty((2 * out.shape[0] + max(n_open_a, n_open_b), 2), dtype=np.int64)
            copy_into(grown, 0, out, n_out)
            out = grown
        # a box of A goes first on an equal lower end: the box of B after it still sees it open
        if j >= nb or (i < na and lo_a[order_a[i], ax] <= lo_b[order_b[j], ax]):
            f = order_a[i]
            i += 1
            n_open_b, n_out = _scan_open(lo_a, hi_a, f, lo_b, hi_b, open_b, n_open_b, True, out, n_out, ax)
            open_a[n_open_a] = f
            n_open_a += 1
        else:
            f = order_b[j]
            j += 1
            n_open_a, n_out = _scan_open(lo_b, hi_b, f, lo_a, hi_a, open_a, n_open_a, False, out, n_out, ax)
            open_b[n_open_b] = f
            n_open_b += 1
    return out[:n_out]
