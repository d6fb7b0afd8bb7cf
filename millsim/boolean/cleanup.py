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
"""
import math

import numpy as np

from millsim.geometry.mesh import Mesh
from millsim.geometry.predicates import orient2d
from millsim.jit import njit
from millsim.boolean.topology import vertex_faces

# Degeneracy threshold relative to the largest coordinate magnitude (2**-40 ~ 9e-13): a crossing
# point is rounded by about 2**-52 relative, so limit-degenerate triangles fall far inside it.
ROUNDING_SLACK = 2.0 ** -40
MAX_ROUNDS = 64


def slack_of(vertices: np.ndarray) -> float:
    scale = float(np.abs(vertices).max()) if len(vertices) else 1.0
    return ROUNDING_SLACK * max(scale, 1.0)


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
        p = V[F[f, 0]]
        q = V[F[f, 1]]
        r = V[F[f, 2]]
        out[f] = (orient2d(p[0], p[1], q[0], q[1], r[0], r[1]) == 0
                  and orient2d(p[1], p[2], q[1], q[2], r[1], r[2]) == 0
                  and orient2d(p[2], p[0], q[2], q[0], r[2], r[0]) == 0)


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
        return [f for f in self.incident(a) if b in self.face(f)]

    def neighbours(self, v):
        out = set()
        for f in self.incident(v):
            out.update(self.face(f))
        out.discard(v)
        return out

    def to_array(self):
        alive = np.asarray(self.alive, dtype=np.bool_)
        out = [self.base[alive[:self.n_base]]]
        extra = [self.faces[f] for f in range(self.n_base, len(self.alive)) if alive[f]]
        out.append(np.array(extra, dtype=np.int64).reshape(-1, 3))
        changed = [f for f in range(self.n_base) if not alive[f]]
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


def _turns_over(V, old, new, slack):
    """Would replacing triangle `old` by `new` turn it over? Degenerate triangles (old or new,
    within slack) never block: their normals mean nothing, and the new ones are fixed later."""
    if _height(V, old) <= slack or _height(V, new) <= slack:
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
    on_edge = S.faces_on_edge(a, b)
    if len(on_edge) != 2:
        return False
    opp = {_opposite(S.face(f), a, b) for f in on_edge}
    if len(opp) != 2 or S.neighbours(a) & S.neighbours(b) != opp:
        return False
    moved = [f for f in S.incident(b) if f not in on_edge]
    for f in moved:
        old = S.face(f)
        new = tuple(a if x == b else x for x in old)
        if _turns_over(V, old, new, slack):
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
    if d is None or d == m or d in S.neighbours(m):
        return False
    new1, new2 = (a, d, m), (d, b, m)
    if _turns_over(V, S.face(g), new1, slack) or _turns_over(V, S.face(g), new2, slack):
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


def cleanup(mesh: Mesh) -> Mesh:
    """Remove degenerate triangles by collapses and flips (see module docstring)."""
    if len(mesh.faces) == 0:
        return mesh
    V = mesh.vertices
    slack = slack_of(V)
    bad = np.flatnonzero(degenerate_mask(V, mesh.faces, slack))
    if len(bad) == 0:
        return mesh
    S = _Surface(V, mesh.faces)
    work = [int(f) for f in bad]
    for _ in range(MAX_ROUNDS):
        n_before = len(S.alive)
        changed = False
        retry = []
        for f in work:
            if not S.alive[f] or _height(V, S.face(f)) > slack:
                continue
            if _fix(S, V, f, slack):
                changed = True
            else:
                retry.append(f)
        fresh = [f for f in range(n_before, len(S.alive)) if S.alive[f] and _height(V, S.face(f)) <= slack]
        work = retry + fresh
        if not changed or not work:
            break
    return Mesh(V, S.to_array()).compact()
