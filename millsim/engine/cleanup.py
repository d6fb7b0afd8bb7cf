"""Stage 7: remove the degenerate triangles an operation made, moving the surface by at most
the rounding of the constructed points.

The perturbed configuration is in general position, but its limit is not: where faces were
coplanar or touching, the result has triangles whose corners are collinear in the limit: caps
(one corner on the opposite edge) and needles (two corners at one point). Since crossing points
are rounded to doubles, "collinear in the limit" shows as "within a few units in the last place
of collinear", so degeneracy is judged against `ROUNDING_SLACK` times the coordinate magnitude,
far below any tolerance a user sets and far above the rounding of one crossing. Two local moves
remove them, keeping the mesh a closed, oriented 2-manifold:
  - collapse a needle's short edge onto its lower-id end (input vertices come before
    constructed ones), when the link condition holds and no triangle around it turns over;
  - flip a cap's long edge: the middle corner lies on it, so the two new triangles tile the
    neighbour; refused when either would turn over.
Where solids touch only at an edge or a point the link condition fails and the coincident
vertices stay duplicated, as in Manifold.

`cleanup` runs the edits compiled (cleanup_kernels.py); `cleanup_reference` is the same algorithm
in plain Python, the slow reference the tests compare it with face for face. Both take a vertex's
faces in ascending id order wherever that order decides which edit comes first or which new face
gets which id.
"""
import math

import numpy as np

from millsim.compile.jit import njit
from millsim.engine.cleanup_kernels import (
    CLEANED,
    NOTHING_TO_DO,
    OVERFLOW,
    cleanup_kernel,
)
from millsim.engine.cleanup_kernels import is_degenerate as _is_degenerate
from millsim.engine.topology import half_edge_status, vertex_faces
from millsim.geometry.mesh import Mesh
from millsim.geometry.predicates import orient2d

# Degeneracy threshold relative to the largest coordinate magnitude (2**-40 ~ 9e-13): a crossing
# point is rounded by about 2**-52 relative, so limit-degenerate triangles fall far inside it.
ROUNDING_SLACK = 2.0 ** -40
MAX_ROUNDS = 64


def slack_of(vertices: np.ndarray) -> float:
    return float(slack_kernel(np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)))


@njit(shared=True)
def slack_kernel(V):
    """`slack_of`: ROUNDING_SLACK times the largest magnitude of a coordinate, or of 1."""
    scale = 0.0
    for i in range(V.shape[0]):
        for k in range(3):
            scale = max(scale, abs(V[i, k]))
    return ROUNDING_SLACK * max(scale, 1.0)


@njit(shared=True)
def frozen_mask_of(ids, n):
    """(n,) bool: True at the vertex ids among `ids` below n (others are left out)."""
    mask = np.zeros(n, dtype=np.bool_)
    for v in ids:
        if 0 <= v < n:
            mask[v] = True
    return mask


@njit(shared=True)
def cleanup_room(F):
    """The faces `cleanup_with_room` first makes room for: an edit adds about two faces, and a
    cut makes far fewer edits than it has faces."""
    return np.int64(2 * len(F) + 64)


@njit(shared=True)
def cleanup_with_room(V, F, first_new_vertex, frozen, slack, max_rounds, capacity):
    """`cleanup_kernel` with room for `capacity` faces, four times as much again while its
    edits overflow it: (status, faces, faces left degenerate)."""
    while True:
        status, faces, n_left = cleanup_kernel(V, F, first_new_vertex, frozen, slack, max_rounds, np.int64(capacity))
        if status != OVERFLOW:
            return status, faces, n_left
        capacity *= 4


def degenerate_mask(vertices: np.ndarray, faces: np.ndarray, slack: float) -> np.ndarray:
    """(m,) bool: triangles whose height over their longest edge, or whose longest edge, is
    within `slack` (exactly collinear ones included)."""
    t = vertices[faces]
    e = np.stack([t[:, 1] - t[:, 0], t[:, 2] - t[:, 1], t[:, 0] - t[:, 2]], axis=1)
    length = np.linalg.norm(e, axis=2)
    longest = length.max(axis=1)
    twice_area = np.linalg.norm(np.cross(e[:, 0], -e[:, 2]), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        height = np.where(longest > 0, twice_area / longest, 0.0)
    return (height <= slack) | (longest <= slack)


@njit
def _zero_area_kernel(V, F, out):
    for f in range(F.shape[0]):
        p, q, r = F[f, 0], F[f, 1], F[f, 2]  # scalars, not row views: a view costs a refcount
        out[f] = (orient2d(V[p, 0], V[p, 1], V[q, 0], V[q, 1], V[r, 0], V[r, 1]) == 0
                  and orient2d(V[p, 1], V[p, 2], V[q, 1], V[q, 2], V[r, 1], V[r, 2]) == 0
                  and orient2d(V[p, 2], V[p, 0], V[q, 2], V[q, 0], V[r, 2], V[r, 0]) == 0)


def zero_area_mask(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) bool: triangles whose corners are exactly collinear (decided exactly)."""
    out = np.zeros(len(faces), dtype=np.bool_)
    if len(faces):
        _zero_area_kernel(np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(faces), out)
    return out


class _Surface:
    """Faces with a vertex -> faces incidence built once (CSR) and kept up to date for the
    vertices the edits touch."""

    def __init__(self, vertices, faces):
        self.v = vertices
        self.base = faces
        self.faces = {}
        self.alive = np.ones(len(faces), dtype=np.bool_).tolist()
        self.n_base = len(faces)
        self._start, self._items = vertex_faces(faces, len(vertices))
        self._inc = {}
        self.frozen = frozenset()
        self._heights = {}  # corner triple -> _height (the positions never move during a cleanup)

    def height(self, tri):
        h = self._heights.get(tri)
        if h is None:
            h = self._heights[tri] = _height(self.v, tri)
        return h

    def face(self, f):
        t = self.faces.get(f)
        if t is None:
            row = self.base[f]
            t = (int(row[0]), int(row[1]), int(row[2]))
            self.faces[f] = t
        return t

    def incident(self, v):
        s = self._inc.get(v)
        if s is None:
            s = {int(f) for f in self._items[self._start[v]:self._start[v + 1]] if self.alive[f]}
            self._inc[v] = s
        return s

    def add(self, tri):
        for x in tri:
            self.incident(x)
        f = len(self.alive)
        self.alive.append(True)
        self.faces[f] = tri
        for x in tri:
            self._inc[x].add(f)
        return f

    def remove(self, f):
        for x in self.face(f):
            self.incident(x).discard(f)
        self.alive[f] = False

    def faces_on_edge(self, a, b):
        return [f for f in sorted(self.incident(a)) if b in self.face(f)]

    def neighbours(self, v):
        out = set()
        for f in self.incident(v):
            out.update(self.face(f))
        out.discard(v)
        return out

    def to_array_all(self):
        """(len(alive), 3) faces by id, dead ones included (for kernels with an alive mask)."""
        out = np.empty((len(self.alive), 3), dtype=np.int64)
        out[:self.n_base] = self.base
        for f, t in self.faces.items():
            out[f] = t
        return out

    def alive_ids(self):
        """Face ids in the order of to_array()."""
        alive = np.asarray(self.alive, dtype=np.bool_)
        base = np.flatnonzero(alive[:self.n_base])
        extra = [f for f in range(self.n_base, len(self.alive)) if alive[f]]
        return np.concatenate([base, np.array(extra, dtype=np.int64)])

    def to_array(self):
        alive = np.asarray(self.alive, dtype=np.bool_)
        out = [self.base[alive[:self.n_base]]]
        extra = [self.faces[f] for f in range(self.n_base, len(self.alive)) if alive[f]]
        out.append(np.array(extra, dtype=np.int64).reshape(-1, 3))
        return np.concatenate(out)


def _sub(p, q):
    return (p[0] - q[0], p[1] - q[1], p[2] - q[2])


def _cross(u, w):
    return (u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0])


def _norm(u):
    return math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])


def _normal(V, tri):
    a, b, c = V[tri[0]], V[tri[1]], V[tri[2]]
    return _cross(_sub(b, a), _sub(c, a))


def _height(V, tri):
    a, b, c = V[tri[0]], V[tri[1]], V[tri[2]]
    longest = max(_norm(_sub(b, a)), _norm(_sub(c, b)), _norm(_sub(a, c)))
    return _norm(_cross(_sub(b, a), _sub(c, a))) / longest if longest > 0 else 0.0


def _turns_over(S, V, old, new, slack):
    """Would replacing triangle `old` by `new` turn it over? Degenerate triangles (old or new,
    within slack) never block: their normals mean nothing, and the new ones are fixed later."""
    if S.height(old) <= slack or S.height(new) <= slack:
        return False
    n_old, n_new = _normal(V, old), _normal(V, new)
    return n_old[0] * n_new[0] + n_old[1] * n_new[1] + n_old[2] * n_new[2] <= 0.0


def _opposite(tri, a, b):
    for x in tri:
        if x != a and x != b:
            return x
    return None


def _try_collapse(S, V, a, b, slack):
    """Merge b into a (the two are within slack). Returns True if done."""
    if a in S.frozen or b in S.frozen:
        return False
    on_edge = S.faces_on_edge(a, b)
    if len(on_edge) != 2:
        return False
    opp = {_opposite(S.face(f), a, b) for f in on_edge}
    if len(opp) != 2 or S.neighbours(a) & S.neighbours(b) != opp:
        return False
    # ascending ids: the re-made faces get their new ids in this order
    moved = [f for f in sorted(S.incident(b)) if f not in on_edge]
    for f in moved:
        old = S.face(f)
        new = tuple(a if x == b else x for x in old)
        if _turns_over(S, V, old, new, slack):
            return False
    for f in on_edge:
        S.remove(f)
    for f in moved:
        tri = tuple(a if x == b else x for x in S.face(f))
        S.remove(f)
        S.add(tri)
    return True


def _try_flip(S, V, f, a, b, m, slack):
    """Flip edge a-b of face f (which runs a -> b) whose third corner m lies on segment ab."""
    others = [g for g in S.faces_on_edge(a, b) if g != f]
    if len(others) != 1:
        return False
    g = others[0]
    d = _opposite(S.face(g), a, b)
    if d is None or d == m or d in S.neighbours(m) or (d in S.frozen and m in S.frozen):
        return False
    new1, new2 = (a, d, m), (d, b, m)
    if _turns_over(S, V, S.face(g), new1, slack) or _turns_over(S, V, S.face(g), new2, slack):
        return False
    S.remove(f)
    S.remove(g)
    S.add(new1)
    S.add(new2)
    return True


def _fix(S, V, f, slack):
    """Try to remove degenerate face f. Returns True if the mesh changed."""
    tri = S.face(f)
    p = [V[x] for x in tri]
    lengths = [_norm(_sub(p[(k + 1) % 3], p[k])) for k in range(3)]
    # needles: collapse the shortest edge when it is within slack
    k = int(np.argmin(lengths))
    if lengths[k] <= slack:
        u, w = tri[k], tri[(k + 1) % 3]
        lo, hi = (u, w) if u < w else (w, u)
        if _try_collapse(S, V, lo, hi, slack) or _try_collapse(S, V, hi, lo, slack):
            return True
    # caps: flip the longest edge; its opposite corner projects inside it
    k = int(np.argmax(lengths))
    a, b, m = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
    ab = _sub(V[b], V[a])
    am = _sub(V[m], V[a])
    t = (am[0] * ab[0] + am[1] * ab[1] + am[2] * ab[2]) / max(ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2], 1e-300)
    if 0.0 < t < 1.0 and _try_flip(S, V, f, a, b, m, slack):
        return True
    return False


def fold_pairs(V, F, slack):
    """(k, 2) faces (f, g) sharing an edge whose third corners coincide within slack: a
    zero-volume flap, folded back onto itself along the edge."""
    if len(F) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    n = np.int64(len(V))
    start = F.reshape(-1)
    end = np.roll(F, -1, axis=1).reshape(-1)
    third = np.roll(F, -2, axis=1).reshape(-1)
    key = start * n + end
    order = np.argsort(key)
    twin = end * n + start
    pos = np.minimum(np.searchsorted(key[order], twin), len(key) - 1)
    found = key[order][pos] == twin
    other = np.where(found, order[pos], -1)
    half = np.flatnonzero(found & (np.arange(len(key)) < np.where(found, other, 0)))
    d = np.abs(V[third[half]] - V[third[other[half]]]).max(axis=1)
    hit = half[d <= slack]
    return np.stack([hit // 3, other[hit] // 3], axis=1) if len(hit) else np.zeros((0, 2), dtype=np.int64)


def _try_unfold(S, f, g):
    """Remove the fold f, g (sharing edge a-b, third corners c and d at one point) and merge d
    into c, zipping the four edges around it pairwise."""
    if not (S.alive[f] and S.alive[g]):
        return False
    tf, tg = S.face(f), S.face(g)
    shared = set(tf) & set(tg)
    if len(shared) != 2:
        return False
    c = next(x for x in tf if x not in shared)
    d = next(x for x in tg if x not in shared)
    if c == d or c in S.frozen or d in S.frozen:
        return False
    lo, hi = (c, d) if c < d else (d, c)
    if hi in S.neighbours(lo) or (S.neighbours(lo) & S.neighbours(hi)) != shared:
        return False
    S.remove(f)
    S.remove(g)
    for h in sorted(S.incident(hi)):  # ascending ids, as in _try_collapse
        tri = tuple(lo if x == hi else x for x in S.face(h))
        S.remove(h)
        S.add(tri)
    return True


def _degenerate_pass(S, V, slack, work):
    """Collapse needles and flip caps until none can be fixed; returns the faces left."""
    for _ in range(MAX_ROUNDS):
        n_before = len(S.alive)
        changed = False
        retry = []
        for f in work:
            if not S.alive[f] or S.height(S.face(f)) > slack:
                continue
            if _fix(S, V, f, slack):
                changed = True
            else:
                retry.append(f)
        fresh = [f for f in range(n_before, len(S.alive)) if S.alive[f] and S.height(S.face(f)) <= slack]
        work = retry + fresh
        if not changed or not work:
            break
    return [f for f in work if S.alive[f] and S.height(S.face(f)) <= slack]


@njit
def _fold_kernel(V, F, scan, alive, start, items, slack):
    """Candidate folds among faces `scan` (see _find_folds), with the CSR incidence."""
    out = np.empty((4 * len(scan) + 4, 2), dtype=np.int64)
    n = 0
    for idx in range(len(scan)):
        f = scan[idx]
        if not alive[f] or _is_degenerate(V, F, f, slack):
            continue
        for k in range(3):
            a = F[f, k]
            b = F[f, (k + 1) % 3]
            c = F[f, (k + 2) % 3]
            for j in range(start[b], start[b + 1]):
                g = items[j]
                if g == f or not alive[g]:
                    continue
                d = -1
                for kk in range(3):
                    if F[g, kk] == b and F[g, (kk + 1) % 3] == a:
                        d = F[g, (kk + 2) % 3]
                if d < 0:
                    continue
                close = True
                for i in range(3):
                    if abs(V[c, i] - V[d, i]) > slack:
                        close = False
                if close and n < len(out) and not _is_degenerate(V, F, g, slack):
                    out[n, 0] = f
                    out[n, 1] = g
                    n += 1
    return out[:n]


def _find_folds(S, V, slack, faces):
    """Pairs of live faces with area, sharing an edge, whose third corners coincide within
    slack (a flap folded back onto itself); `faces` are the ones to look around."""
    F = S.to_array_all()
    alive = np.asarray(S.alive, dtype=np.bool_)
    start, items = vertex_faces(F, len(V))
    pairs = _fold_kernel(V, F, np.asarray(faces, dtype=np.int64), alive, start, items, slack)
    seen = set()
    out = []
    for f, g in pairs:
        key = (min(f, g), max(f, g))
        if key not in seen:
            seen.add(key)
            out.append((int(f), int(g)))
    return out


def cleanup(mesh: Mesh, resolve_pinches: bool = True, frozen=None, first_new_vertex: int = 0) -> Mesh:
    """Remove degenerate triangles by collapses and flips (see module docstring); `cleanup_sources`
    without the sources."""
    return cleanup_sources(mesh, resolve_pinches, frozen, first_new_vertex)[0]


def cleanup_sources(mesh: Mesh, resolve_pinches: bool = True, frozen=None, first_new_vertex: int = 0):
    """Remove degenerate triangles by collapses and flips (see module docstring).

    Returns (the cleaned Mesh, sources): sources (k,) int64 gives for each face of the result
    the row of `mesh.faces` it is (untouched), or -1 for a face the edits made; None when that
    is not known (pinches were split). The mesh is `mesh` itself when there was nothing to do.

    first_new_vertex : faces whose vertex ids are all below it are inputs of the operation
    (valid already) and are only looked at as neighbours.

    frozen : vertex ids on the open boundary of a patch (the milling fast path): their other
    faces are not in view, so no collapse touches them and no flip joins two of them.

    The edits run compiled (cleanup_kernels); the result is cleanup_reference's, face for face.
    """
    if len(mesh.faces) == 0:
        return mesh, np.arange(0)
    V = mesh.vertices
    slack = slack_of(V)
    if frozen is None:
        frozen_mask = np.zeros(len(V), dtype=np.bool_)
    else:
        ids = np.ascontiguousarray(frozen if isinstance(frozen, np.ndarray) else list(frozen), dtype=np.int64)
        frozen_mask = frozen_mask_of(ids.reshape(-1), np.int64(len(V)))
    status, faces, n_left = cleanup_with_room(V, mesh.faces, np.int64(first_new_vertex), frozen_mask, slack,
                                              np.int64(MAX_ROUNDS), cleanup_room(mesh.faces))
    if status == NOTHING_TO_DO:
        return mesh, np.arange(len(mesh.faces))
    if status != CLEANED:  # a face repeats a corner: the kernels assume none does
        return cleanup_reference(mesh, resolve_pinches, frozen, first_new_vertex), None
    result, pinched = _finish(V, faces, n_left > 0, frozen, resolve_pinches, slack, cleanup)
    return result, (None if pinched else surviving_rows(mesh.faces, faces))


@njit(shared=True)
def surviving_rows(F, out):
    """For faces `out` made from F by edits that keep the rows they leave alone in order and
    append what they make (the cleanup and simplify kernels), each row's row in F, or -1."""
    source = np.full(len(out), -1, dtype=np.int64)
    j = 0
    for i in range(len(out)):
        while j < len(F) and not (F[j, 0] == out[i, 0] and F[j, 1] == out[i, 1] and F[j, 2] == out[i, 2]):
            j += 1
        if j == len(F):
            break
        source[i] = j
        j += 1
    return source


def cleanup_reference(mesh: Mesh, resolve_pinches: bool = True, frozen=None, first_new_vertex: int = 0) -> Mesh:
    """`cleanup` in Python, the slow and plain reference for the compiled path (same arguments,
    same result). Where the order of a vertex's faces decides which edit comes first or which
    new face gets which id, they are taken in ascending id order."""
    if len(mesh.faces) == 0:
        return mesh
    V = mesh.vertices
    slack = slack_of(V)
    F = mesh.faces
    # only faces with a vertex the operation made can be degenerate or folded
    scan = np.flatnonzero(F.max(axis=1) >= first_new_vertex) if first_new_vertex else np.arange(len(F))
    bad = scan[degenerate_mask(V, F[scan], slack)]
    S = _Surface(V, F)
    if len(bad) == 0 and not _find_folds(S, V, slack, scan):
        return mesh
    if frozen is not None:
        S.frozen = frozenset(int(v) for v in frozen)
    work = _degenerate_pass(S, V, slack, [int(f) for f in bad])
    touched = [int(f) for f in scan]
    for _ in range(MAX_ROUNDS):
        # a flap folded back onto itself (two faces with area, on one edge, third corners at
        # one point) is not degenerate face by face: unfold it, then clean what that exposes
        touched = [f for f in touched if S.alive[f]] + list(range(S.n_base, len(S.alive)))
        folds = _find_folds(S, V, slack, touched)
        n_before = len(S.alive)
        if not any([_try_unfold(S, f, g) for f, g in folds]):
            break
        fresh = [f for f in range(n_before, len(S.alive)) if S.alive[f] and S.height(S.face(f)) <= slack]
        work = _degenerate_pass(S, V, slack, work + fresh)
    return _finish(V, S.to_array(), bool(work), frozen, resolve_pinches, slack, cleanup_reference)[0]


def _finish(V, faces, left, frozen, resolve_pinches, slack, again):
    """(the cleaned Mesh from the faces left, (k, 3) int64, whether pinches were split): where
    degenerate faces are `left` and resolve_pinches, the pinches split and the result cleaned
    once more by `again`. Unless pinched, the faces keep their rows."""
    if frozen is not None:
        # ids stay (the caller maps them back into the workpiece); vertex copies are appended
        result = Mesh(V, faces)
        if left and resolve_pinches:
            frozen = frozenset(int(v) for v in frozen)
            pinched = split_pinches(result.vertices, result.faces, slack, frozen, compact=False)
            if pinched is not None:
                return again(pinched, resolve_pinches=False, frozen=frozen), True
        return result, False
    result = Mesh(V, faces).compact()
    if left and resolve_pinches:
        # What is left are needles whose collapse would pinch the surface: solids that touch
        # along an edge or at a point. Merge them anyway, then split the pinch into manifold fans.
        pinched = split_pinches(result.vertices, result.faces, slack)
        if pinched is not None:
            return again(pinched, resolve_pinches=False), True
    return result, False


def split_pinches(V, F, slack, frozen=frozenset(), compact=True):
    """Merge the short edges of degenerate triangles, drop what collapses, then make every edge
    and vertex manifold again: faces around an edge with more than two are paired across the
    material between them (so touching solids come apart, as in Manifold), and each vertex
    gets one copy per fan. Returns a Mesh, or None if the pairing is not well defined."""
    deg = np.flatnonzero(degenerate_mask(V, F, slack))
    parent = np.arange(len(V))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for f in deg:
        for k in range(3):
            a, b = int(F[f, k]), int(F[f, (k + 1) % 3])
            if _norm(_sub(V[a], V[b])) <= slack:
                if a in frozen or b in frozen:
                    return None  # the patch boundary cuts this pinch: its other side is not in view
                ra, rb = find(a), find(b)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(i) for i in range(len(V))])
    G = roots[F]
    G = G[(G[:, 0] != G[:, 1]) & (G[:, 1] != G[:, 2]) & (G[:, 2] != G[:, 0])]
    # faces that became the same triangle twice, once each way, cancel
    key = {}
    for i, t in enumerate(G):
        key.setdefault(tuple(sorted(t)), []).append(i)
    drop = set()
    for ids in key.values():
        if len(ids) == 2:
            t0, t1 = G[ids[0]], G[ids[1]]
            r = list(t1)
            k = r.index(t0[0])
            if (r[k], r[(k + 1) % 3], r[(k + 2) % 3]) != tuple(t0):  # opposite orientation
                drop.update(ids)
        elif len(ids) > 2:
            return None
    G = np.array([t for i, t in enumerate(G) if i not in drop], dtype=np.int64).reshape(-1, 3)
    # pair the faces around every edge
    around = {}
    for f, t in enumerate(G):
        for k in range(3):
            a, b = int(t[k]), int(t[(k + 1) % 3])
            lo, hi = (a, b) if a < b else (b, a)
            around.setdefault((lo, hi), []).append((f, a == lo, int(t[(k + 2) % 3])))
    partner = {}
    for (lo, hi), items in around.items():
        if len(items) == 1 and (lo in frozen or hi in frozen):
            continue  # the open boundary of a patch
        if len(items) == 2:
            (f0, d0, _), (f1, d1, _) = items
            if d0 == d1:
                return None
            partner[(f0, lo, hi)] = f1
            partner[(f1, lo, hi)] = f0
            continue
        if len(items) % 2:
            return None
        axis = np.asarray(_sub(V[hi], V[lo]), dtype=float)
        axis /= np.linalg.norm(axis)
        ref = np.cross(axis, [1.0, 0, 0])
        if np.linalg.norm(ref) < 0.5:
            ref = np.cross(axis, [0, 1.0, 0])
        ref /= np.linalg.norm(ref)
        other = np.cross(axis, ref)
        angles = []
        for f, forward, x in items:
            d = V[x] - V[lo]
            angles.append(math.atan2(float(d @ other), float(d @ ref)))
        order = [items[i] for i in np.argsort(angles)]
        n = len(order)
        start = next((i for i in range(n) if not order[i][1]), None)
        if start is None:
            return None
        for j in range(0, n, 2):
            f0, d0, _ = order[(start + j) % n]
            f1, d1, _ = order[(start + j + 1) % n]
            if d0 or not d1:  # must alternate: backward face, then forward face (material between)
                return None
            partner[(f0, lo, hi)] = f1
            partner[(f1, lo, hi)] = f0
    # one vertex copy per fan
    faces_of = {}
    for f, t in enumerate(G):
        for v in t:
            faces_of.setdefault(int(v), []).append(f)
    positions = [V]
    next_id = len(V)
    H = G.copy()
    for v, fs in faces_of.items():
        if v in frozen:
            continue  # a star the patch boundary cuts has several fans in the patch by nature
        group = {f: f for f in fs}

        def gfind(f):
            while group[f] != f:
                group[f] = group[group[f]]
                f = group[f]
            return f

        for f in fs:
            t = G[f]
            for k in range(3):
                a, b = int(t[k]), int(t[(k + 1) % 3])
                if v not in (a, b):
                    continue
                lo, hi = (a, b) if a < b else (b, a)
                g = partner.get((f, lo, hi))
                if g is not None and g in group:
                    ra, rb = gfind(f), gfind(g)
                    if ra != rb:
                        group[rb] = ra
        fans = {}
        for f in fs:
            fans.setdefault(gfind(f), []).append(f)
        for extra in list(fans.values())[1:]:
            positions.append(V[v][None, :])
            for f in extra:
                H[f][H[f] == v] = next_id
            next_id += 1
    H, extra_points = _separate_paired_edges(V, G, H, around, partner, next_id)
    positions.extend(extra_points)
    out = Mesh(np.concatenate(positions), H)
    if not compact:
        return out
    out = out.compact()
    if half_edge_status(out.faces, len(out.vertices))[0] != 0:
        return None
    return out


def _separate_paired_edges(V, G, H, around, partner, next_id):
    """Give each pair of faces around an edge with more than two an edge of its own.

    The vertex copies of split_pinches separate the pairs of such an edge when a copy of one of
    its ends belongs to each pair. A zero-width slit (a convex B whose edge lies on A's face from
    inside, cut with B grown) ends in one fan at both ends: its two lips stay one edge twice. Each
    of its pairs then gets the edge's midpoint as a vertex of its own (its two faces split
    there), so that the lips run a-m-b with every copy of m at one position, as the copies of a
    touching vertex are (all pairs of that edge get a copy: a lip left a-b would touch the other's
    m inside its edge). Returns (the faces, the new vertices' positions)."""
    groups = {}
    for (lo, hi), items in around.items():
        if len(items) <= 2:
            continue
        for f, forward, _ in items:
            if not forward:
                continue  # each pair is taken once, from its face running lo -> hi
            g = partner.get((f, lo, hi))
            if g is not None:
                groups.setdefault((_copy_of(G, H, f, lo), _copy_of(G, H, f, hi)), []).append((f, g, lo, hi))
    split = [pair for pairs in groups.values() if len(pairs) > 1 for pair in pairs]
    if not split:
        return H, []
    rows = [H]
    points = []
    dropped = []
    for f, g, lo, hi in split:
        m = next_id
        next_id += 1
        points.append(((V[lo] + V[hi]) * 0.5)[None, :])
        for face in (f, g):
            t = H[face]
            for k in range(3):
                a, b = G[face, k], G[face, (k + 1) % 3]
                if {int(a), int(b)} == {lo, hi}:
                    rows.append(np.array(_split_edge(t, k, m), dtype=np.int64))
                    break
            dropped.append(face)
    keep = np.ones(len(H), dtype=np.bool_)
    keep[dropped] = False
    rows[0] = H[keep]
    return np.concatenate(rows), points


def _split_edge(t, k, m):
    """Triangle t split at vertex m inside its edge t[k] -> t[k + 1]: the two triangles, same
    orientation."""
    p, q, r = t[k], t[(k + 1) % 3], t[(k + 2) % 3]
    return [[p, m, r], [m, q, r]]


def _copy_of(G, H, f, v):
    """The id face f gives (in H, after the vertex copies) to its corner v of G."""
    k = int(np.flatnonzero(G[f] == v)[0])
    return int(H[f, k])


def split_contacts(mesh: Mesh, pairs: np.ndarray, max_rounds: int = 8):
    """Give the contacts of touching solids shared positions: where a corner of a face in one
    of the improper `pairs` lies exactly inside an edge or inside another such face (solids
    touching at a vertex, or along an edge that lies in a face), that edge or face gets a vertex
    copy at the corner's position, so that the contact becomes corners at one position, as
    Manifold leaves it. Every split is exact (the new triangles tile the old one). Returns the
    Mesh, or None when no such corner was found; the caller checks the result again."""
    V = mesh.vertices.copy()
    F = mesh.faces.copy()
    alive = np.ones(len(F), dtype=np.bool_)
    suspects = sorted({int(f) for f in np.asarray(pairs).reshape(-1)})
    changed = False
    for _ in range(max_rounds):
        edit = None
        for g in suspects:
            for f in suspects:
                if f == g:
                    continue
                for v in F[f]:
                    where = _contact_place(V, F[g], V[v])
                    if where is not None:
                        edit = (g, where, V[v])
                        break
                if edit:
                    break
            if edit:
                break
        if edit is None:
            break
        changed = True
        g, where, p = edit
        m = len(V)
        V = np.concatenate([V, p[None, :]])
        if where == 3:  # inside the face: three triangles around the copy
            a, b, c = F[g]
            rows = [[a, b, m], [b, c, m], [c, a, m]]
            gone = [g]
        else:  # inside an edge: both faces on it split there
            u, w = F[g, where], F[g, (where + 1) % 3]
            twin = np.flatnonzero(alive & np.any((F == w) & (np.roll(F, -1, axis=1) == u), axis=1))
            if len(twin) != 1:
                return None
            rows, gone = [], [g, int(twin[0])]
            for h, (s, e) in ((g, (u, w)), (int(twin[0]), (w, u))):
                k = next(k for k in range(3) if F[h, k] == s and F[h, (k + 1) % 3] == e)
                rows += _split_edge(F[h], k, m)
        alive[gone] = False
        first = len(F)
        F = np.concatenate([F, np.array(rows, dtype=np.int64)])
        alive = np.concatenate([alive, np.ones(len(rows), dtype=np.bool_)])
        suspects = [f for f in suspects if alive[f]] + list(range(first, len(F)))
    if not changed:
        return None
    return Mesh(V, F[alive])


def _contact_place(P, tri, p):
    """Where point p lies on the closed triangle tri (exactly): k for the inside of its edge
    k -> k + 1, 3 for its inside, None when off it or at one of its corners' positions."""
    from millsim.geometry.predicates import orient3d

    a, b, c = (P[i] for i in tri)
    if any(np.array_equal(p, q) for q in (a, b, c)):
        return None
    if orient3d(a, b, c, p) != 0:
        return None
    normal = np.abs(np.cross(b - a, c - a))
    i, j = [(1, 2), (2, 0), (0, 1)][int(np.argmax(normal))]
    area = orient2d(a[i], a[j], b[i], b[j], c[i], c[j])
    if area == 0:
        return None
    sides = [orient2d(q[i], q[j], r[i], r[j], p[i], p[j]) * area for q, r in ((a, b), (b, c), (c, a))]
    if min(sides) < 0:
        return None
    zeros = [k for k in range(3) if sides[k] == 0]
    if not zeros:
        return 3
    return zeros[0] if len(zeros) == 1 else None
