"""The workpiece's spatial index: a uniform grid over the stock's box, updated, never rebuilt.

Each cell keeps a singly linked list of the faces whose boxes meet it, in flat arrays (`head`
per cell; `item` and `link` per entry), so inserting a cut's faces and querying a cut's box are
compiled loops. A face is deleted lazily: killing it only clears its `alive` flag, and the next
query that walks one of its cells unlinks the entry and puts it on a free list for the next
insert. Cuts remove material where earlier cuts did, so the dead entries are met and recycled
by the cuts that follow them; the lists hold about the live faces.

Every face of a workpiece lies in the stock's closed box (a difference stays inside its first
operand), so the grid covering that box covers every face. Faces spanning `LARGE_FACE_CELLS`
cells or more on an axis (a raster's long strips) would flood the grid: they are listed in a
second, coarser grid, and the few spanning that many of its cells too (a big stock's own sides)
are kept in a set that every query walks.
"""
from __future__ import annotations

import numpy as np

from millsim.compile.jit import inner, leaf, njit
from millsim.geometry.spatial import _cell_range

LARGE_FACE_CELLS = 4
#: Upper bound on the number of cells: a tiny cutter over a large stock gets coarser cells.
MAX_CELLS = 1 << 22


#: The coarse level's cell, in fine cells: faces too long for the fine cells go there.
COARSE = 4 * LARGE_FACE_CELLS


class _Level:
    """One uniform grid of cell lists over the stock's box (see the module docstring)."""

    def __init__(self, origin: np.ndarray, extent: np.ndarray, cell: float):
        self.origin = origin
        self.cell = cell
        self.dims = (np.floor(extent / cell) + 1).astype(np.int64)
        self.head = np.full(int(np.prod(self.dims)), -1, dtype=np.int64)
        self.item = np.empty(1024, dtype=np.int64)
        self.link = np.empty(1024, dtype=np.int64)
        self.used = 0        # entries ever handed out (the arrays' filled prefix)
        self.free = -1       # first recycled entry

    def cells(self, lo, hi):
        last = self.dims - 1
        a = np.clip(np.floor((lo - self.origin) / self.cell), 0, last).astype(np.int64)
        b = np.clip(np.floor((hi - self.origin) / self.cell), 0, last).astype(np.int64)
        return a, b



class FaceGrid:
    """origin, top : the stock box's corners;  cell : the wanted cell edge (mm).

    Two levels: faces spanning fewer than LARGE_FACE_CELLS cells on every axis are listed in
    the fine cells, longer ones in cells COARSE times larger (a raster's long strips), and the
    few longer still (the stock's own sides) in the set `large`."""

    def __init__(self, origin: np.ndarray, top: np.ndarray, cell: float):
        origin = np.asarray(origin, dtype=np.float64)
        extent = np.maximum(np.asarray(top, dtype=np.float64) - origin, 0.0)
        cell = float(cell)
        while np.prod(np.floor(extent / cell) + 1) > MAX_CELLS:
            cell *= 2.0
        self.origin = origin
        self.cell = cell
        self.levels = (_Level(origin, extent, cell), _Level(origin, extent, cell * COARSE))
        self.stamp = np.zeros(1024, dtype=np.int64)  # per face: the last query that took it
        self.query_count = 0
        self.large: set[int] = set()
        self._large_ids = np.zeros(0, dtype=np.int64)  # the set as an array (None: to be made again)

    @property
    def head(self):
        return self.levels[0].head

    @property
    def used(self):
        return sum(level.used for level in self.levels)

    def insert(self, ids: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        """Add faces `ids` with boxes lo, hi ((k, 3) each)."""
        if len(ids) == 0:
            return
        ids = np.ascontiguousarray(ids, dtype=np.int64)
        fine, coarse = self.levels
        # one kernel: each face's level (0 fine, 1 coarse, 2 large) and cells there, the
        # entries each level needs (its arrays grown), then one insertion pass per level
        (fine.item, fine.link, fine.used, fine.free, coarse.item, coarse.link, coarse.used, coarse.free, large,
         top) = _insert_faces(ids, np.ascontiguousarray(lo, dtype=np.float64), np.ascontiguousarray(hi, dtype=np.float64),
                              fine.origin, np.float64(fine.cell), fine.dims, fine.head, fine.item, fine.link, fine.used,
                              fine.free, np.float64(coarse.cell), coarse.dims, coarse.head, coarse.item, coarse.link,
                              coarse.used, coarse.free, LARGE_FACE_CELLS)
        if top > len(self.stamp):
            self.stamp = np.concatenate([self.stamp, np.zeros(max(top, 2 * len(self.stamp)) - len(self.stamp),
                                                               dtype=np.int64)])
        if len(large):
            self.large.update(large.tolist())
            self._large_ids = None

    def query_many(self, los, his, alive: np.ndarray, face_lo, face_hi, exclude) -> np.ndarray:
        """The live faces not in `exclude` whose closed boxes (face_lo, face_hi by id) meet at
        least one of the boxes [los[i], his[i]] ((k, 3) each), each once, ascending."""
        out = self._query(los, his, alive, face_lo, face_hi, exclude)
        out.sort()
        return out

    def remove(self, ids: np.ndarray) -> None:
        """Forget faces `ids`; the caller has cleared their alive flags (grid entries go lazily)."""
        if self.large:
            count = len(self.large)
            self.large.difference_update(ids.tolist())
            if len(self.large) != count:
                self._large_ids = None

    def query(self, lo, hi, alive: np.ndarray, face_lo=None, face_hi=None) -> np.ndarray:
        """Live faces in the cells the box [lo, hi] meets, and the large faces: a superset of
        the faces whose boxes meet it, each once, unsorted. Given the faces' boxes (face_lo,
        face_hi: (m, 3) by face id), exactly the faces whose closed boxes meet [lo, hi]."""
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        return self._query(lo[None, :], hi[None, :], alive, face_lo, face_hi, ())

    def _query(self, los, his, alive, face_lo, face_hi, exclude) -> np.ndarray:
        """The live faces not in `exclude` in the cells the boxes [los[i], his[i]] meet, and the
        large faces, each once, unsorted; given the faces' boxes, only those that meet a box."""
        self.query_count += 1
        mark = self.query_count
        self.stamp[np.asarray(exclude, dtype=np.int64)] = mark  # taken already: never listed
        exact = face_lo is not None
        if not exact:
            face_lo = face_hi = np.zeros((0, 3))
        los = np.ascontiguousarray(los, dtype=np.float64)
        his = np.ascontiguousarray(his, dtype=np.float64)
        fine, coarse = self.levels
        if self._large_ids is None:
            self._large_ids = np.fromiter(self.large, dtype=np.int64, count=len(self.large))
        found, fine.free, coarse.free = _walk_levels(
            fine.head, fine.item, fine.link, fine.free, np.float64(fine.cell), fine.dims,
            coarse.head, coarse.item, coarse.link, coarse.free, np.float64(coarse.cell), coarse.dims,
            self.origin, alive, self.stamp, mark, exact, face_lo, face_hi, los, his, self._large_ids)
        return found


@njit
def _levels_and_cells(lo, hi, origin, cell, dims, coarse_cell, coarse_dims, threshold):
    """Per box (k, 3) each: its level (0: fewer than `threshold` fine cells on every axis, 1: as
    many coarse cells at most, 2: longer still, a large face) and its cell range there
    (a, b: (k, 3), the same floating-point steps as _Level.cells); and the grid entries each
    level needs, (3,) int64 (for level 2, the number of large faces)."""
    k = lo.shape[0]
    level = np.empty(k, dtype=np.int8)
    a = np.empty((k, 3), dtype=np.int64)
    b = np.empty((k, 3), dtype=np.int64)
    need = np.zeros(3, dtype=np.int64)
    r = np.empty(6, dtype=np.int64)
    for i in range(k):
        level[i] = 2
        for grid_level in range(2):
            if grid_level == 0:
                _cell_range(lo, hi, i, origin, cell, dims, r)
            else:
                _cell_range(lo, hi, i, origin, coarse_cell, coarse_dims, r)
            if r[3] - r[0] < threshold and r[4] - r[1] < threshold and r[5] - r[2] < threshold:
                level[i] = grid_level
                for d in range(3):
                    a[i, d] = r[d]
                    b[i, d] = r[3 + d]
                need[grid_level] += (r[3] - r[0] + 1) * (r[4] - r[1] + 1) * (r[5] - r[2] + 1)
                break
        if level[i] == 2:
            need[2] += 1
    return level, a, b, need


@njit
def _insert_faces(ids, lo, hi, origin, cell0, dims0, head0, item0, link0, used0, free0, cell1, dims1, head1, item1,
                  link1, used1, free1, threshold):
    """`FaceGrid.insert` in one call: faces `ids` with boxes lo, hi ((k, 3), by position) into
    the fine level (0) and the coarse one (1), each level's entry arrays grown first when they
    lack room (to twice their size, or to what they need). Returns (the levels' item, link,
    used and free, in that order: level 0's, then level 1's; the ids of the large faces, for
    the caller's set; one past the highest id)."""
    level, a, b, need = _levels_and_cells(lo, hi, origin, cell0, dims0, cell1, dims1, threshold)
    item0, link0 = _room_for(item0, link0, used0, need[0])
    item1, link1 = _room_for(item1, link1, used1, need[1])
    if need[0] > 0:
        used0, free0 = _insert_at_level(head0, item0, link0, used0, free0, ids, a, b, dims0, level, np.int8(0))
    if need[1] > 0:
        used1, free1 = _insert_at_level(head1, item1, link1, used1, free1, ids, a, b, dims1, level, np.int8(1))
    large = np.empty(need[2], dtype=np.int64)
    n = 0
    top = 0
    for r in range(len(ids)):
        top = max(top, ids[r] + 1)
        if level[r] == 2:
            large[n] = ids[r]
            n += 1
    return item0, link0, used0, free0, item1, link1, used1, free1, large, top


@inner
def _room_for(item, link, used, need):
    """A level's entry arrays with room for `need` more entries after its `used` ones: the same
    arrays, or new ones of max(twice their size, used + need) holding their used entries."""
    if used + need <= len(item):
        return item, link
    size = max(2 * len(item), used + need)
    grown_item = np.empty(size, dtype=np.int64)
    grown_link = np.empty(size, dtype=np.int64)
    for e in range(used):
        grown_item[e] = item[e]
        grown_link[e] = link[e]
    return grown_item, grown_link


@njit
def _insert_at_level(head, item, link, used, free, ids, a, b, dims, level, k):
    """Link the faces `ids` whose `level` is k into the cells a..b of theirs (recycled entries
    first); returns the new (used, free)."""
    for r in range(len(ids)):
        if level[r] != k:
            continue
        f = ids[r]
        for i in range(a[r, 0], b[r, 0] + 1):
            for j in range(a[r, 1], b[r, 1] + 1):
                for kk in range(a[r, 2], b[r, 2] + 1):
                    c = (i * dims[1] + j) * dims[2] + kk
                    if free >= 0:
                        e = free
                        free = link[e]
                    else:
                        e = used
                        used += 1
                    item[e] = f
                    link[e] = head[c]
                    head[c] = e
    return used, free


@njit
def _walk_levels(head0, item0, link0, free0, cell0, dims0, head1, item1, link1, free1, cell1, dims1, origin, alive,
                 stamp, mark, exact, face_lo, face_hi, los, his, large):
    """The live faces in the cells of the boxes [los[q], his[q]] of both levels (the fine one's
    first), then the `large` faces (live, in no level), each once (stamped `mark`; faces stamped
    beforehand are left out), unsorted; with `exact`, only those whose box (face_lo, face_hi by
    id) meets one of the boxes. Dead faces' entries met on the way are unlinked and put on their
    level's free list. Returns (the faces, the levels' new free list heads)."""
    # room for every face at once: growing an array inside the loop would make numba reload
    # (and reference count) it at every write; np.empty touches no memory it does not write
    out = np.empty(len(stamp), dtype=np.int64)
    r = np.empty(6, dtype=np.int64)
    n, free0 = _walk(head0, item0, link0, free0, alive, origin, cell0, dims0, stamp, mark, exact, face_lo, face_hi,
                     los, his, out, 0, r)
    n, free1 = _walk(head1, item1, link1, free1, alive, origin, cell1, dims1, stamp, mark, exact, face_lo, face_hi,
                     los, his, out, n, r)
    for f in large:
        if stamp[f] == mark:
            continue
        meets = not exact
        for q in range(los.shape[0]):
            if meets:
                break
            meets = _meets_query(face_lo, face_hi, f, los, his, q)
        if meets:
            stamp[f] = mark
            out[n] = f
            n += 1
    return out[:n].copy(), free0, free1


@leaf
def _walk(head, item, link, free, alive, origin, cell, dims, stamp, mark, exact, face_lo, face_hi, los, his, out, n, r):
    """One level's part of `_walk_levels`: its faces into out from row n; returns (the new
    row count, the new free list head). r: (6,) int64 scratch."""
    for q in range(los.shape[0]):
        _cell_range(los, his, q, origin, cell, dims, r)
        for i in range(r[0], r[3] + 1):
            for j in range(r[1], r[4] + 1):
                for k in range(r[2], r[5] + 1):
                    c = (i * dims[1] + j) * dims[2] + k
                    prev = -1
                    e = head[c]
                    while e >= 0:
                        following = link[e]
                        f = item[e]
                        if not alive[f]:
                            # a dead face's entry: unlink it and recycle it
                            if prev < 0:
                                head[c] = following
                            else:
                                link[prev] = following
                            link[e] = free
                            free = e
                        else:
                            # stamped once taken: with several boxes, a face one box misses
                            # stays open for the others
                            if stamp[f] != mark and (not exact or _meets_query(face_lo, face_hi, f, los, his, q)):
                                stamp[f] = mark
                                out[n] = f
                                n += 1
                            prev = e
                        e = following
    return n, free


@leaf(inlined=True)
def _meets_query(face_lo, face_hi, f, los, his, q):
    """Does face f's closed box (face_lo, face_hi by id) meet the query box [los[q], his[q]]?"""
    return (face_lo[f, 0] <= his[q, 0] and face_lo[f, 1] <= his[q, 1] and face_lo[f, 2] <= his[q, 2]
            and face_hi[f, 0] >= los[q, 0] and face_hi[f, 1] >= los[q, 1] and face_hi[f, 2] >= los[q, 2])
