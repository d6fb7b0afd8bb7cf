"""Gathering a cut's patch: the live faces whose boxes reach inside the sweep's 26-DOP (its box and
its support planes along the diagonals), as local rows with their open boundary; and the box
tests growth control's fans are checked with."""
from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from millsim.compile.jit import inner, leaf, njit
from millsim.engine.topology import outgoing_half_edges
from millsim.geometry.mesh import Mesh
from millsim.geometry.spatial import stable_order
from millsim.milling.cutter import GRID

#: The directions of the 26-DOP a cut's patch is gathered with: every sum of the axes times -1, 0
#: or 1 but zero. The sweep lies within its support plane along each, and a face whose box lies
#: beyond one of those planes cannot meet it: the patch is the faces whose boxes meet the sweep's
#: box and reach inside every plane (about three quarters of those the box alone gives: a ball
#: end's sweep is round where its box has corners). The cleanup and growth control keep the
#: patch's open boundary fixed and the faces they make are checked against the workpiece outside
#: the patch, so the patch needs no margin beyond the sweep.
DOP = np.array([d for d in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(d)])
#: The rows of DOP along -x, -y, -z and +x, +y, +z: its planes there are the sweep's box.
_DOP_LOW = np.array([int(np.flatnonzero((DOP == -np.eye(3)[k]).all(axis=1))[0]) for k in range(3)])
_DOP_HIGH = np.array([int(np.flatnonzero((DOP == np.eye(3)[k]).all(axis=1))[0]) for k in range(3)])
#: mm: how far the patch's planes lie beyond the sweep's, for a nudged sweep (NUDGES: one grid
#: step along each axis at most, so 3 steps along a diagonal); and DOP_ROUNDING beyond that for
#: the rounding of the floating-point plane tests (sums of three coordinates).
PATCH_REACH = 3 * GRID
DOP_ROUNDING = 1e-9


@dataclasses.dataclass(frozen=True)
class _Patch:
    """The part of the workpiece a cut works on: the live faces `ids` whose boxes reach inside
    the planes x . DOP[k] <= support[k] (the sweep's 26-DOP, PATCH_REACH beyond it), as rows
    `faces` of workpiece vertex ids `used`, and locally (`va` the vertices, `fa` the faces);
    `boundary` and `frozen` its open edges and their vertices (`_patch_boundary`); `centre` the
    tool's perturbation centre; `context` the live faces whose boxes meet the DOP's box
    [gather_lo, gather_hi] and are not in the patch, ascending: growth control's fans that stay in
    that box are checked against those without another grid walk. (A margin around the box
    gathered no fan in bear.nc's cuts: their fans reach up to dozens of cells past the sweep
    along the patch's long faces, and the margin doubled the faces the gathering walk met.)"""

    tool: Mesh
    ids: np.ndarray
    faces: np.ndarray
    used: np.ndarray
    va: np.ndarray
    fa: np.ndarray
    boundary: np.ndarray
    frozen: np.ndarray
    support: np.ndarray
    centre: np.ndarray
    context: np.ndarray
    gather_lo: np.ndarray
    gather_hi: np.ndarray


@njit
def _local_rows(F, ids, marks):
    """Faces `ids` locally (`_patch_rows`, `_with_outside`): (F[ids], the distinct vertices of
    those rows ascending, the rows as positions among them), what np.unique(F[ids],
    return_inverse=True) gives. marks: (n,) int64 over the vertex rows, -1 everywhere on entry
    and again on return; only the rows' vertices are touched, so the cost follows the patch,
    not the workpiece."""
    k = len(ids)
    rows = np.empty((k, 3), dtype=np.int64)
    found = np.empty(3 * k, dtype=np.int64)
    n = 0
    for r in range(k):
        for c in range(3):
            v = F[ids[r], c]
            rows[r, c] = v
            if marks[v] < 0:
                marks[v] = 0
                found[n] = v
                n += 1
    found = found[:n]
    order = stable_order(found)
    used = np.empty(n, dtype=np.int64)
    for i in range(n):
        used[i] = found[order[i]]
        marks[used[i]] = i
    local = np.empty((k, 3), dtype=np.int64)
    for r in range(k):
        for c in range(3):
            local[r, c] = marks[rows[r, c]]
    for i in range(n):
        marks[used[i]] = -1
    return rows, used, local


@njit
def _patch_rows(near, face_lo, face_hi, directions, support, F, marks):
    """`Workpiece._gather`'s steps on the faces `near` the sweep in one kernel: the patch's faces
    and the context (`_split_by_dop`), the patch as rows, distinct vertices and local rows
    (`_local_rows`), and its open boundary and the vertices on it (`_patch_boundary`: no edit of
    the cleanup may move them)."""
    ids, context = _split_by_dop(near, face_lo, face_hi, directions, support)
    faces, used, fa = _local_rows(F, ids, marks)
    boundary, frozen = _patch_boundary(fa, np.int64(len(used)))
    return ids, context, faces, used, fa, boundary, frozen


@njit
def _box_meets(lo, hi, box_lo, box_hi):
    """Do the closed boxes [lo, hi] and [box_lo, box_hi] ((3,) each) meet?"""
    for k in range(3):
        if lo[k] > box_hi[k] or hi[k] < box_lo[k]:
            return False
    return True


@njit
def _boxes_within(lo, hi, box_lo, box_hi):
    """Do all the boxes [lo[i], hi[i]] lie in the closed box [box_lo, box_hi]?"""
    for i in range(lo.shape[0]):
        for k in range(3):
            if lo[i, k] < box_lo[k] or hi[i, k] > box_hi[k]:
                return False
    return True


@njit
def _with_outside(V, F, fans, WV, WF, outside, marks):
    """(vertices, faces): the faces `fans` of the cut patch (V, F), then the workpiece's faces
    `outside` (WV, WF) on vertices of their own appended after V's (their distinct vertices
    ascending, `_local_rows`)."""
    _, used, local = _local_rows(WF, outside, marks)
    n = V.shape[0]
    out_v = np.empty((n + len(used), 3))
    for i in range(n):
        for k in range(3):
            out_v[i, k] = V[i, k]
    for i in range(len(used)):
        for k in range(3):
            out_v[n + i, k] = WV[used[i], k]
    out_f = np.empty((len(fans) + len(outside), 3), dtype=np.int64)
    for r in range(len(fans)):
        for k in range(3):
            out_f[r, k] = F[fans[r], k]
    for r in range(len(outside)):
        for k in range(3):
            out_f[len(fans) + r, k] = local[r, k] + n
    return out_v, out_f


@njit
def _sweep_bounds(V, directions, low, high):
    """A sweep's (support planes of its 26-DOP, PATCH_REACH beyond it; the box the patch is
    gathered from: the DOP's box and DOP_ROUNDING beyond; its perturbation centre,
    perturbation_centre's vertex centroid to the bit). low, high: the rows of `directions`
    along -x, -y, -z and +x, +y, +z."""
    support = _dop_support(V, directions)
    for d in range(len(support)):
        support[d] += PATCH_REACH
    gather_lo = np.empty(3)
    gather_hi = np.empty(3)
    centre = np.zeros(3)
    for k in range(3):
        gather_lo[k] = -support[low[k]] - DOP_ROUNDING
        gather_hi[k] = support[high[k]] + DOP_ROUNDING
    for i in range(V.shape[0]):  # summed row by row and divided, as numpy's mean along axis 0
        for k in range(3):
            centre[k] += V[i, k]
    for k in range(3):
        centre[k] /= V.shape[0]
    return support, gather_lo, gather_hi, centre


@njit
def _dop_support(V, directions):
    """(k,) the largest of V's points along each direction (the support planes of their hull)."""
    out = np.full(directions.shape[0], -np.inf)
    for i in range(V.shape[0]):
        for d in range(directions.shape[0]):
            out[d] = max(out[d], directions[d, 0] * V[i, 0] + directions[d, 1] * V[i, 1] + directions[d, 2] * V[i, 2])
    return out


@leaf(inlined=True)
def _beyond_a_plane(lo, hi, f, directions, support, nearest):
    """Does box f lie beyond one of the planes x . directions[d] <= support[d]: its nearest
    corner along some direction (nearest True: the box misses the planes' region), or its
    farthest (nearest False: the box reaches out of it)?"""
    for d in range(directions.shape[0]):
        total = 0.0
        for k in range(3):
            a = directions[d, k] * lo[f, k]
            b = directions[d, k] * hi[f, k]
            total += min(a, b) if nearest else max(a, b)
        if total > support[d]:
            return True
    return False


@njit
def _split_by_dop(ids, face_lo, face_hi, directions, support):
    """(the faces among `ids` whose closed boxes reach inside every plane x . directions[d] <=
    support[d], the others), both in the order of `ids`."""
    inner = np.empty(len(ids), dtype=np.int64)
    outer = np.empty(len(ids), dtype=np.int64)
    n_in = 0
    n_out = 0
    for r in range(len(ids)):
        f = ids[r]
        if not _beyond_a_plane(face_lo, face_hi, f, directions, support, True):
            inner[n_in] = f
            n_in += 1
        else:
            outer[n_out] = f
            n_out += 1
    return inner[:n_in], outer[:n_out]


@njit
def _meeting_any(ids, face_lo, face_hi, q_lo, q_hi):
    """The faces among `ids` whose closed boxes meet at least one box [q_lo[i], q_hi[i]], in
    the order of `ids`."""
    out = np.empty(len(ids), dtype=np.int64)
    n = 0
    for r in range(len(ids)):
        f = ids[r]
        for q in range(q_lo.shape[0]):
            if (face_lo[f, 0] <= q_hi[q, 0] and face_lo[f, 1] <= q_hi[q, 1] and face_lo[f, 2] <= q_hi[q, 2]
                    and face_hi[f, 0] >= q_lo[q, 0] and face_hi[f, 1] >= q_lo[q, 1] and face_hi[f, 2] >= q_lo[q, 2]):
                out[n] = f
                n += 1
                break
    return out[:n]


@njit
def _patch_boundary(faces, n):
    """The keys u * n + v of the directed edges u -> v of a patch whose twin is not in the
    patch, ascending, and the vertices on them, ascending (`_open_half_edges` and its ends in
    numpy are the reference)."""
    start, slot = outgoing_half_edges(faces, n)
    on = np.zeros(n, dtype=np.bool_)
    return _open_keys(n, start, _half_edge_ends(faces, slot), on), np.flatnonzero(on)


@inner(shared=True)
def _half_edge_ends(faces, slot):
    """The end vertex of each half-edge in the order of `slot` (`outgoing_half_edges`): the
    loops over a vertex's half-edges then compare vertex ids, with no division."""
    ends = np.empty(len(slot), dtype=np.int64)
    for j in range(len(slot)):
        f = slot[j] // 3
        k = slot[j] - 3 * f
        ends[j] = faces[f, 0 if k == 2 else k + 1]
    return ends


@inner
def _open_keys(n, start, ends, on):
    """The keys of the patch's directed edges without a twin, ascending, given its outgoing
    half-edges (`outgoing_half_edges`) and their ends (`_half_edge_ends`); marks their ends in
    `on` ((n,) bool)."""
    keys = np.empty(len(ends), dtype=np.int64)
    count = 0
    for u in range(n):
        first = count
        for j in range(start[u], start[u + 1]):
            v = ends[j]
            twin = False
            for i in range(start[v], start[v + 1]):
                if ends[i] == u:
                    twin = True
                    break
            if twin:
                continue
            key = u * n + v
            i = count  # insertion among u's keys, kept ascending
            while i > first and keys[i - 1] > key:
                keys[i] = keys[i - 1]
                i -= 1
            keys[i] = key
            count += 1
            on[u] = True
            on[v] = True
    return keys[:count].copy()


@njit
def _escaping(V, F, fresh, directions, support):
    """The faces `fresh` whose boxes reach beyond one of the planes x . directions[d] <=
    support[d]: (their ids, their boxes' lower and upper corners (k, 3))."""
    ids = np.empty(len(fresh), dtype=np.int64)
    t_lo = np.empty((len(fresh), 3))
    t_hi = np.empty((len(fresh), 3))
    n = 0
    for r in range(len(fresh)):
        f = fresh[r]
        for k in range(3):
            a, b, c = V[F[f, 0], k], V[F[f, 1], k], V[F[f, 2], k]
            t_lo[n, k] = min(a, b, c)
            t_hi[n, k] = max(a, b, c)
        if _beyond_a_plane(t_lo, t_hi, n, directions, support, False):
            ids[n] = f
            n += 1
    return ids[:n], t_lo[:n], t_hi[:n]


@njit
def _merged_boxes(lo, hi, pad):
    """Boxes covering the boxes [lo[i], hi[i]] ((k, 3) each), fewer of them: two are replaced
    by their union while its volume, every box grown by `pad` on each axis, is at most the
    two volumes together (greedy, in order). Returns (lo, hi) of the boxes kept."""
    m_lo = lo.copy()
    m_hi = hi.copy()
    n = lo.shape[0]
    alive = np.ones(n, dtype=np.bool_)
    merged = True
    while merged:
        merged = False
        for i in range(n):
            if not alive[i]:
                continue
            for j in range(i + 1, n):
                if not alive[j]:
                    continue
                own = 1.0
                other = 1.0
                union = 1.0
                for k in range(3):
                    own *= m_hi[i, k] - m_lo[i, k] + pad
                    other *= m_hi[j, k] - m_lo[j, k] + pad
                    union *= max(m_hi[i, k], m_hi[j, k]) - min(m_lo[i, k], m_lo[j, k]) + pad
                if union <= own + other:
                    for k in range(3):
                        m_lo[i, k] = min(m_lo[i, k], m_lo[j, k])
                        m_hi[i, k] = max(m_hi[i, k], m_hi[j, k])
                    alive[j] = False
                    merged = True
    keep = np.flatnonzero(alive)
    out_lo = np.empty((len(keep), 3))
    out_hi = np.empty((len(keep), 3))
    for r in range(len(keep)):
        for k in range(3):
            out_lo[r, k] = m_lo[keep[r], k]
            out_hi[r, k] = m_hi[keep[r], k]
    return out_lo, out_hi
