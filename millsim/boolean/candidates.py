"""Stage 1-2: the common space of two meshes and an octree over it giving candidate face pairs.

Seed paper section 2.1.1: only triangles that overlap AABB(A) n AABB(B) take part, and an octree
of that box (leaves of about `LEAF_SIZE` triangles, depth at most `MAX_DEPTH`) yields each pair of
triangles whose boxes overlap exactly once. Boxes are closed and the tests exact: a perturbed
contact between touching boxes is still found, so the box need not be grown by a tolerance.
"""
import numpy as np

from millsim.jit import njit

LEAF_SIZE = 48
MAX_DEPTH = 10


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


def common_box(lo_a, hi_a, lo_b, hi_b):
    """The closed box AABB(A) n AABB(B) as (lo, hi), or None when the boxes are disjoint."""
    lo = np.maximum(lo_a.min(axis=0), lo_b.min(axis=0))
    hi = np.minimum(hi_a.max(axis=0), hi_b.max(axis=0))
    if np.any(lo > hi):
        return None
    return lo, hi


def faces_in_box(lo, hi, box_lo, box_hi) -> np.ndarray:
    """Indices of the faces whose closed boxes meet the closed box [box_lo, box_hi]."""
    return np.flatnonzero(np.all(lo <= box_hi, axis=1) & np.all(hi >= box_lo, axis=1))


@njit
def _owned(p, lo, hi, root_hi):
    # A point belongs to the half-open cell [lo, hi), closed at the root's upper faces.
    for k in range(3):
        if p[k] < lo[k]:
            return False
        if p[k] >= hi[k] and hi[k] != root_hi[k]:
            return False
    return True


@njit
def _count_in_child(flo, fhi, ids, lo, hi, mid, child):
    """How many of the faces `ids` meet the given child of the node [lo, hi] split at mid."""
    cnt = 0
    for i in range(len(ids)):
        f = ids[i]
        inside = True
        for k in range(3):
            if lo[k] < mid[k] < hi[k]:
                c_lo = mid[k] if (child >> k) & 1 else lo[k]
                c_hi = hi[k] if (child >> k) & 1 else mid[k]
                if flo[f, k] > c_hi or fhi[f, k] < c_lo:
                    inside = False
                    break
        if inside:
            cnt += 1
    return cnt


@njit
def _octree_pairs(alo, ahi, a_ids, blo, bhi, b_ids, root_lo, root_hi, leaf_size, max_depth):
    cap = 1024
    out = np.empty((cap, 2), dtype=np.int64)
    n_out = 0
    stack_lo = [root_lo.copy()]
    stack_hi = [root_hi.copy()]
    stack_depth = [0]
    stack_a = [a_ids.copy()]
    stack_b = [b_ids.copy()]
    corner = np.empty(3)
    while len(stack_lo) > 0:
        lo = stack_lo.pop()
        hi = stack_hi.pop()
        depth = stack_depth.pop()
        la = stack_a.pop()
        lb = stack_b.pop()
        if len(la) == 0 or len(lb) == 0:
            continue
        is_leaf = len(la) + len(lb) <= leaf_size or depth >= max_depth
        if not is_leaf:
            # large triangles overlap every child: when a split would not separate the node's
            # triangles (the fullest child keeps nearly all of them), it only multiplies work
            mid = 0.5 * (lo + hi)
            fullest = 0
            for child in range(8):
                cnt = _count_in_child(alo, ahi, la, lo, hi, mid, child) + _count_in_child(blo, bhi, lb, lo, hi, mid, child)
                if cnt > fullest:
                    fullest = cnt
            if fullest * 10 >= 9 * (len(la) + len(lb)):
                is_leaf = True
        if is_leaf:
            for i in range(len(la)):
                fa = la[i]
                for j in range(len(lb)):
                    fb = lb[j]
                    overlap = True
                    for k in range(3):
                        if alo[fa, k] > bhi[fb, k] or blo[fb, k] > ahi[fa, k]:
                            overlap = False
                            break
                    if not overlap:
                        continue
                    for k in range(3):
                        corner[k] = max(alo[fa, k], blo[fb, k])
                    if not _owned(corner, lo, hi, root_hi):
                        continue
                    if n_out == cap:
                        cap *= 2
                        grown = np.empty((cap, 2), dtype=np.int64)
                        grown[:n_out] = out[:n_out]
                        out = grown
                    out[n_out, 0] = fa
                    out[n_out, 1] = fb
                    n_out += 1
            continue
        mid = 0.5 * (lo + hi)
        for child in range(8):
            # an axis without room to split (zero or one-ulp extent) keeps one child, so that
            # the half-open ownership rule still gives every point exactly one cell
            skip = False
            for k in range(3):
                if (child >> k) & 1 and not (lo[k] < mid[k] < hi[k]):
                    skip = True
            if skip:
                continue
            clo = lo.copy()
            chi = hi.copy()
            for k in range(3):
                if not (lo[k] < mid[k] < hi[k]):
                    continue
                if (child >> k) & 1:
                    clo[k] = mid[k]
                else:
                    chi[k] = mid[k]
            sel_a = np.empty(len(la), dtype=np.int64)
            na = 0
            for i in range(len(la)):
                f = la[i]
                if (alo[f, 0] <= chi[0] and ahi[f, 0] >= clo[0] and alo[f, 1] <= chi[1]
                        and ahi[f, 1] >= clo[1] and alo[f, 2] <= chi[2] and ahi[f, 2] >= clo[2]):
                    sel_a[na] = f
                    na += 1
            if na == 0:
                continue
            sel_b = np.empty(len(lb), dtype=np.int64)
            nb = 0
            for i in range(len(lb)):
                f = lb[i]
                if (blo[f, 0] <= chi[0] and bhi[f, 0] >= clo[0] and blo[f, 1] <= chi[1]
                        and bhi[f, 1] >= clo[1] and blo[f, 2] <= chi[2] and bhi[f, 2] >= clo[2]):
                    sel_b[nb] = f
                    nb += 1
            if nb == 0:
                continue
            stack_lo.append(clo)
            stack_hi.append(chi)
            stack_depth.append(depth + 1)
            stack_a.append(sel_a[:na].copy())
            stack_b.append(sel_b[:nb].copy())
    return out[:n_out]


def candidate_pairs(lo_a, hi_a, lo_b, hi_b, leaf_size=LEAF_SIZE, max_depth=MAX_DEPTH) -> np.ndarray:
    """(k, 2) int64 pairs (face of A, face of B) whose closed boxes overlap, each pair once.

    lo_a, hi_a : (ma, 3) float64 face boxes of A;  lo_b, hi_b : (mb, 3) of B
    """
    box = common_box(lo_a, hi_a, lo_b, hi_b)
    if box is None:
        return np.zeros((0, 2), dtype=np.int64)
    a_ids = faces_in_box(lo_a, hi_a, *box)
    b_ids = faces_in_box(lo_b, hi_b, *box)
    if len(a_ids) == 0 or len(b_ids) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    return _octree_pairs(lo_a, hi_a, a_ids, lo_b, hi_b, b_ids, box[0].astype(np.float64),
                         box[1].astype(np.float64), leaf_size, max_depth)
