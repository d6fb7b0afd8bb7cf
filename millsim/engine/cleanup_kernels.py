"""Compiled stage 7: the collapse, flip and unfold loops of `cleanup.cleanup_reference` on arrays.

The kernels make the reference's decisions with the same arithmetic in the same order, so both
give the same faces in the same order (tests/test_cleanup.py compares them).

Faces are named by id in the order they are made: the input's faces first, then each added face
the next id. A face never changes; removing it only clears its `alive` flag. Every vertex keeps
the list of all faces ever made on it, ascending (new ids are the largest, so appending keeps it
sorted), and "the live faces around v" skip the dead ones: the ascending order in which the
reference iterates them. The surface under edit is five arrays (capacity c faces, n vertices):

  faces : (c, 3) int64  corner ids; the rows below meta[MADE] are in use
  alive : (c,) bool
  nxt   : (3 c,) int64  corner 3 f + k (corner k of face f) -> the next corner in the same
                        vertex's list, -1 at its end
  vert  : (n, 4) int64  per vertex: FIRST and LAST corner of its list (-1 if empty), MARK
                        (scratch for neighbour tests, compared with a fresh stamp), FROZEN (1: no
                        edit may move it)
  meta  : (3,) int64    MADE faces, the last STAMP given out, FULL (1 once an edit found no
                        room: the kernel reports OVERFLOW, the caller runs it again with more)

They are passed one by one, never in a tuple: numba counts references to every member of a tuple
at each call, which would cost more than the edits. For the same reason the live faces around v
are visited by walking its list in place rather than copied out:

    corner = vert[v, FIRST]
    while corner >= 0:
        f = corner // 3
        corner = nxt[corner]
        if alive[f]:
            ...
"""
import math

import numpy as np

from millsim.compile.jit import inner as _inner
from millsim.compile.jit import leaf as _leaf
from millsim.compile.jit import njit

# status of cleanup_kernel
NOTHING_TO_DO = 0  # no degenerate face and no fold among the faces looked at: the input stands
CLEANED = 1
REPEATED_CORNER = 2  # a face names one vertex twice: outside these kernels' assumptions
OVERFLOW = 3  # more faces were made than the capacity given

FIRST, LAST, MARK, FROZEN = 0, 1, 2, 3  # columns of vert
MADE, STAMP, FULL = 0, 1, 2  # entries of meta


@_leaf(inlined=True)
def _link(faces, nxt, vert, f):
    """Append face f to the lists of its three corners."""
    for k in range(3):
        v = faces[f, k]
        corner = 3 * f + k
        nxt[corner] = -1
        if vert[v, LAST] < 0:
            vert[v, FIRST] = corner
        else:
            nxt[vert[v, LAST]] = corner
        vert[v, LAST] = corner


@_leaf
def _add(faces, alive, nxt, vert, meta, a, b, c):
    """Make face (a, b, c) with the next id; without room, only set meta[FULL]."""
    f = meta[MADE]
    if f == faces.shape[0]:
        meta[FULL] = 1
        return
    faces[f, 0] = a
    faces[f, 1] = b
    faces[f, 2] = c
    alive[f] = True
    _link(faces, nxt, vert, f)
    meta[MADE] = f + 1


@_leaf(inlined=True)
def _has(faces, f, v):
    return faces[f, 0] == v or faces[f, 1] == v or faces[f, 2] == v


@_leaf(inlined=True)
def _opposite(faces, f, a, b):
    """The first corner of face f that is neither a nor b, or -1."""
    for k in range(3):
        if faces[f, k] != a and faces[f, k] != b:
            return faces[f, k]
    return -1


@_leaf(inlined=True)
def _length(V, p, q):
    """|V[q] - V[p]|."""
    dx, dy, dz = V[q, 0] - V[p, 0], V[q, 1] - V[p, 1], V[q, 2] - V[p, 2]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@_leaf(inlined=True)
def _height(V, a, b, c):
    """Height of triangle (a, b, c) over its longest edge, 0 if that has no length: the
    reference's _height, operation for operation."""
    longest = max(_length(V, a, b), _length(V, b, c), _length(V, c, a))
    if not longest > 0:
        return 0.0
    ux, uy, uz = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
    wx, wy, wz = V[c, 0] - V[a, 0], V[c, 1] - V[a, 1], V[c, 2] - V[a, 2]
    nx, ny, nz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
    return math.sqrt(nx * nx + ny * ny + nz * nz) / longest


@_leaf
def _turns_over(V, old, new, slack):
    """Would triangle `old` turn over when replaced by `new` (corner id triples)? Degenerate
    ones never block (the reference's _turns_over)."""
    if _height(V, old[0], old[1], old[2]) <= slack or _height(V, new[0], new[1], new[2]) <= slack:
        return False
    # their normals (b - a) x (c - a)
    a, b, c = old
    ux, uy, uz = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
    wx, wy, wz = V[c, 0] - V[a, 0], V[c, 1] - V[a, 1], V[c, 2] - V[a, 2]
    ox, oy, oz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
    a, b, c = new
    ux, uy, uz = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
    wx, wy, wz = V[c, 0] - V[a, 0], V[c, 1] - V[a, 1], V[c, 2] - V[a, 2]
    nx, ny, nz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
    return ox * nx + oy * ny + oz * nz <= 0.0


@njit(forceinline=True)
def is_degenerate(V, F, f, slack):
    """degenerate_mask for face f of F (m, 3) int64 (the same formula: height over the longest
    edge, or the longest edge, within slack). Inlined into the kernels' loops (see
    millsim.compile.jit.leaf's `inlined`)."""
    longest = 0.0
    for k in range(3):
        a = F[f, k]
        b = F[f, (k + 1) % 3]
        d = math.sqrt((V[b, 0] - V[a, 0]) ** 2 + (V[b, 1] - V[a, 1]) ** 2 + (V[b, 2] - V[a, 2]) ** 2)
        if d > longest:
            longest = d
    if longest <= slack:
        return True
    p, q, r = F[f, 0], F[f, 1], F[f, 2]
    ux, uy, uz = V[q, 0] - V[p, 0], V[q, 1] - V[p, 1], V[q, 2] - V[p, 2]
    wx, wy, wz = V[r, 0] - V[p, 0], V[r, 1] - V[p, 1], V[r, 2] - V[p, 2]
    cx, cy, cz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
    return math.sqrt(cx * cx + cy * cy + cz * cz) / longest <= slack


@_leaf
def _link_ok(faces, alive, nxt, vert, meta, a, b, x0, x1, adjacent):
    """The link condition for merging b into a: no vertex but x0 and x1 (known to be common
    neighbours) neighbours both, and b neighbours a only if `adjacent`."""
    meta[STAMP] += 1
    corner = vert[b, FIRST]
    while corner >= 0:
        f = corner // 3
        corner = nxt[corner]
        if alive[f]:
            for k in range(3):
                vert[faces[f, k], MARK] = meta[STAMP]
    corner = vert[a, FIRST]
    while corner >= 0:
        f = corner // 3
        corner = nxt[corner]
        if alive[f]:
            for k in range(3):
                x = faces[f, k]
                if x == b:
                    if not adjacent:
                        return False
                elif x != a and x != x0 and x != x1 and vert[x, MARK] == meta[STAMP]:
                    return False
    return True


@_leaf
def _merge(faces, alive, nxt, vert, meta, keep, gone):
    """Re-make every live face around `gone` with `keep` in its place, in ascending order (as
    the reference's sorted() lists them); none of them may have `keep` already."""
    corner = vert[gone, FIRST]  # the faces made have keep, not gone: this list only loses faces
    while corner >= 0:
        f = corner // 3
        corner = nxt[corner]
        if alive[f]:
            t0, t1, t2 = faces[f, 0], faces[f, 1], faces[f, 2]
            alive[f] = False
            _add(faces, alive, nxt, vert, meta, keep if t0 == gone else t0, keep if t1 == gone else t1,
                 keep if t2 == gone else t2)


@_leaf
def _collapse(V, faces, alive, nxt, vert, meta, a, b, slack):
    """Merge vertex b into a (the reference's _try_collapse). Returns True if done."""
    if vert[a, FROZEN] or vert[b, FROZEN]:
        return False
    e0 = -1  # the faces on edge a-b: the live faces around a that have b
    e1 = -1
    n_edge = 0
    corner = vert[a, FIRST]
    while corner >= 0:
        f = corner // 3
        corner = nxt[corner]
        if alive[f] and _has(faces, f, b):
            if n_edge == 0:
                e0 = f
            else:
                e1 = f
            n_edge += 1
    if n_edge != 2:
        return False
    o0 = _opposite(faces, e0, a, b)
    o1 = _opposite(faces, e1, a, b)
    if o0 < 0 or o1 < 0 or o0 == o1:
        return False
    if not _link_ok(faces, alive, nxt, vert, meta, a, b, o0, o1, True):
        return False
    # none of the faces that move from b to a (the live ones on b but not a) may turn over
    corner = vert[b, FIRST]
    while corner >= 0:
        f = corner // 3
        corner = nxt[corner]
        if alive[f] and not _has(faces, f, a):
            t0, t1, t2 = faces[f, 0], faces[f, 1], faces[f, 2]
            new = (a if t0 == b else t0, a if t1 == b else t1, a if t2 == b else t2)
            if _turns_over(V, (t0, t1, t2), new, slack):
                return False
    alive[e0] = False
    alive[e1] = False
    _merge(faces, alive, nxt, vert, meta, a, b)
    return True


@_leaf
def _flip(V, faces, alive, nxt, vert, meta, f, a, b, m, slack):
    """Flip edge a-b of face f whose third corner m lies on it (the reference's _try_flip)."""
    g = -1
    n_other = 0
    corner = vert[a, FIRST]
    while corner >= 0:
        h = corner // 3
        corner = nxt[corner]
        if alive[h] and h != f and _has(faces, h, b):
            g = h
            n_other += 1
    if n_other != 1:
        return False
    d = _opposite(faces, g, a, b)
    if d < 0 or d == m or (vert[d, FROZEN] and vert[m, FROZEN]):
        return False
    corner = vert[m, FIRST]
    while corner >= 0:
        h = corner // 3
        corner = nxt[corner]
        if alive[h] and _has(faces, h, d):  # d is a neighbour of m already
            return False
    old = (faces[g, 0], faces[g, 1], faces[g, 2])
    if _turns_over(V, old, (a, d, m), slack) or _turns_over(V, old, (d, b, m), slack):
        return False
    alive[f] = False
    alive[g] = False
    _add(faces, alive, nxt, vert, meta, a, d, m)
    _add(faces, alive, nxt, vert, meta, d, b, m)
    return True


@_leaf
def _fix(V, faces, alive, nxt, vert, meta, f, slack):
    """Try to remove degenerate face f (the reference's _fix). Returns True if anything changed."""
    l0 = _length(V, faces[f, 0], faces[f, 1])  # edge k runs from corner k to corner k + 1
    l1 = _length(V, faces[f, 1], faces[f, 2])
    l2 = _length(V, faces[f, 2], faces[f, 0])
    # the first shortest and the first longest, as np.argmin and np.argmax pick them
    short = 0 if l0 <= l1 and l0 <= l2 else 1 if l1 <= l2 else 2
    long = 0 if l0 >= l1 and l0 >= l2 else 1 if l1 >= l2 else 2
    if min(l0, l1, l2) <= slack:
        u, w = faces[f, short], faces[f, (short + 1) % 3]
        lo, hi = (u, w) if u < w else (w, u)
        if _collapse(V, faces, alive, nxt, vert, meta, lo, hi, slack) or \
                _collapse(V, faces, alive, nxt, vert, meta, hi, lo, slack):
            return True
    # a cap: flip the longest edge when the opposite corner projects inside it
    a, b, m = faces[f, long], faces[f, (long + 1) % 3], faces[f, (long + 2) % 3]
    abx, aby, abz = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
    amx, amy, amz = V[m, 0] - V[a, 0], V[m, 1] - V[a, 1], V[m, 2] - V[a, 2]
    along = (amx * abx + amy * aby + amz * abz) / max(abx * abx + aby * aby + abz * abz, 1e-300)
    return 0.0 < along < 1.0 and _flip(V, faces, alive, nxt, vert, meta, f, a, b, m, slack)


@_leaf
def _unfold(faces, alive, nxt, vert, meta, f, g):
    """Remove the fold f, g and merge their third corners (the reference's _try_unfold)."""
    if not (alive[f] and alive[g]):
        return False
    c = -1  # f's corner off g, and the two they share
    s0 = -1
    s1 = -1
    for k in range(3):
        x = faces[f, k]
        if not _has(faces, g, x):
            c = x
        elif s0 < 0:
            s0 = x
        else:
            s1 = x
    if c < 0 or s1 < 0:  # they do not share exactly two corners
        return False
    d = _opposite(faces, g, s0, s1)
    if c == d or vert[c, FROZEN] or vert[d, FROZEN]:
        return False
    lo, hi = (c, d) if c < d else (d, c)
    # hi is no neighbour of lo, and their common neighbours are the ends of the shared edge
    if not _link_ok(faces, alive, nxt, vert, meta, lo, hi, s0, s1, False):
        return False
    alive[f] = False
    alive[g] = False
    _merge(faces, alive, nxt, vert, meta, lo, hi)
    return True


@_inner
def _degenerate_pass(V, faces, alive, nxt, vert, meta, work, slack, max_rounds):
    """Collapse needles and flip caps among faces `work` (k,) int64 until none can be fixed
    (the reference's _degenerate_pass); returns the degenerate faces left, in its order."""
    for _ in range(max_rounds):
        n_before = meta[MADE]
        changed = False
        retry = np.empty(len(work), dtype=np.int64)
        n_retry = 0
        for f in work:
            if not alive[f] or _height(V, faces[f, 0], faces[f, 1], faces[f, 2]) > slack:
                continue
            if _fix(V, faces, alive, nxt, vert, meta, f, slack):
                changed = True
            else:
                retry[n_retry] = f
                n_retry += 1
            if meta[FULL]:
                return work[:0]
        following = np.empty(n_retry + meta[MADE] - n_before, dtype=np.int64)
        for i in range(n_retry):
            following[i] = retry[i]
        n = n_retry
        for f in range(n_before, meta[MADE]):
            if alive[f] and _height(V, faces[f, 0], faces[f, 1], faces[f, 2]) <= slack:
                following[n] = f
                n += 1
        work = following[:n]
        if not changed or n == 0:
            break
    left = np.empty(len(work), dtype=np.int64)
    n = 0
    for f in work:
        if alive[f] and _height(V, faces[f, 0], faces[f, 1], faces[f, 2]) <= slack:
            left[n] = f
            n += 1
    return left[:n]


@_inner
def _find_folds(V, faces, alive, nxt, vert, scan, slack):
    """(k, 2) int64 pairs (f, g) of live faces with area, f in `scan` (j,) int64, sharing an
    edge whose third corners coincide within slack; each unordered pair once, first found first
    (the reference's _find_folds, with its _fold_kernel's cap of 4 j + 4 candidates)."""
    out = np.empty((4 * len(scan) + 4, 2), dtype=np.int64)
    n_found = 0  # candidates, repeats included, as the reference's cap counts them
    n = 0
    for f in scan:
        if not alive[f]:
            continue
        flat = -1  # is f degenerate (1) or not (0): asked only once a close face is found
        for k in range(3):
            a = faces[f, k]
            b = faces[f, (k + 1) % 3]
            c = faces[f, (k + 2) % 3]
            corner = vert[b, FIRST]
            while corner >= 0:
                g = corner // 3
                corner = nxt[corner]
                if not alive[g]:
                    continue
                d = -1
                for kk in range(3):
                    if faces[g, kk] == b and faces[g, (kk + 1) % 3] == a:
                        d = faces[g, (kk + 2) % 3]
                if g == f or d < 0:
                    continue
                close = abs(V[c, 0] - V[d, 0]) <= slack and abs(V[c, 1] - V[d, 1]) <= slack \
                    and abs(V[c, 2] - V[d, 2]) <= slack
                if close and flat < 0:
                    flat = 1 if is_degenerate(V, faces, f, slack) else 0
                if flat == 1:
                    break  # a degenerate f has no fold
                if close and n_found < len(out) and not is_degenerate(V, faces, g, slack):
                    n_found += 1
                    repeat = False  # folds are rare and few: a linear search costs nothing
                    for i in range(n):
                        if (out[i, 0] == f and out[i, 1] == g) or (out[i, 0] == g and out[i, 1] == f):
                            repeat = True
                    if not repeat:
                        out[n, 0] = f
                        out[n, 1] = g
                        n += 1
            if flat == 1:
                break
    return out[:n]


@njit(shared=True)
def cleanup_kernel(V, F, first_new_vertex, frozen, slack, max_rounds, capacity):
    """All of cleanup_reference's edits, from picking the faces to look at to the faces left.

    V : (n, 3) float64, F : (m, 3) int64, frozen : (n,) bool; the faces looked at are those
    with a vertex id at least `first_new_vertex` (all when it is 0); room for `capacity` >= m
    faces, input ones included.

    Returns (status, faces, n_left): status NOTHING_TO_DO (the input stands), CLEANED (faces:
    (k, 3) int64, the live faces in id order; n_left: how many degenerate faces the edits could
    not remove), REPEATED_CORNER or OVERFLOW (faces empty).
    """
    m = F.shape[0]
    n_vertices = V.shape[0]
    none = np.empty((0, 3), dtype=np.int64)
    faces = np.empty((max(capacity, m), 3), dtype=np.int64)
    alive = np.empty(faces.shape[0], dtype=np.bool_)
    nxt = np.empty(3 * faces.shape[0], dtype=np.int64)
    vert = np.zeros((n_vertices, 4), dtype=np.int64)
    meta = np.zeros(3, dtype=np.int64)
    for v in range(n_vertices):
        vert[v, FIRST] = -1
        vert[v, LAST] = -1
        vert[v, FROZEN] = frozen[v]
    scan = np.empty(m, dtype=np.int64)
    bad = np.empty(m, dtype=np.int64)
    n_scan = 0
    n_bad = 0
    for f in range(m):
        a, b, c = F[f, 0], F[f, 1], F[f, 2]
        if a == b or b == c or c == a:
            return REPEATED_CORNER, none, 0
        faces[f, 0] = a  # the input's faces keep their ids
        faces[f, 1] = b
        faces[f, 2] = c
        alive[f] = True
        _link(faces, nxt, vert, f)
        if max(a, b, c) >= first_new_vertex:
            scan[n_scan] = f
            n_scan += 1
            if is_degenerate(V, F, f, slack):
                bad[n_bad] = f
                n_bad += 1
    meta[MADE] = m
    scan = scan[:n_scan]
    if n_bad == 0 and len(_find_folds(V, faces, alive, nxt, vert, scan, slack)) == 0:
        return NOTHING_TO_DO, none, 0
    work = _degenerate_pass(V, faces, alive, nxt, vert, meta, bad[:n_bad], slack, max_rounds)
    touched = scan
    for _ in range(max_rounds):
        if meta[FULL]:
            return OVERFLOW, none, 0
        # a flap folded back onto itself: unfold it, then clean what that exposes
        following = np.empty(len(touched) + meta[MADE] - m, dtype=np.int64)
        n = 0
        for f in touched:
            if alive[f]:
                following[n] = f
                n += 1
        for f in range(m, meta[MADE]):  # every added face, dead or not, as the reference lists them
            following[n] = f
            n += 1
        touched = following[:n]
        folds = _find_folds(V, faces, alive, nxt, vert, touched, slack)
        n_before = meta[MADE]
        unfolded = False
        for i in range(len(folds)):
            if _unfold(faces, alive, nxt, vert, meta, folds[i, 0], folds[i, 1]):
                unfolded = True
        if not unfolded:
            break
        if meta[FULL]:
            return OVERFLOW, none, 0
        more = np.empty(len(work) + meta[MADE] - n_before, dtype=np.int64)
        for i in range(len(work)):
            more[i] = work[i]
        n = len(work)
        for f in range(n_before, meta[MADE]):
            if alive[f] and _height(V, faces[f, 0], faces[f, 1], faces[f, 2]) <= slack:
                more[n] = f
                n += 1
        work = _degenerate_pass(V, faces, alive, nxt, vert, meta, more[:n], slack, max_rounds)
    if meta[FULL]:
        return OVERFLOW, none, 0
    out = np.empty((meta[MADE], 3), dtype=np.int64)
    n = 0
    for f in range(meta[MADE]):
        if alive[f]:
            out[n, 0] = faces[f, 0]
            out[n, 1] = faces[f, 1]
            out[n, 2] = faces[f, 2]
            n += 1
    return CLEANED, out[:n], len(work)
