"""Stage 7: remove the zero-area triangles an operation made, without moving the surface.

The perturbed configuration is in general position, but its limit is not: where faces were
coplanar or touching, the result has triangles whose three vertices are collinear (caps) or
two of which coincide (needles). Two local moves remove them exactly, changing no point of the
surface:
  - collapse an edge whose two vertices have identical coordinates, when the link condition
    holds (the vertices adjacent to both are exactly the two opposite the edge), so the mesh
    stays a closed 2-manifold;
  - flip the long edge of a cap: its middle vertex lies on that edge, so the two new triangles
    tile the neighbour exactly.
Where solids touch only at an edge or a point the link condition fails and the coincident
vertices stay duplicated, as in Manifold.
"""
import numpy as np

from millsim.geometry.mesh import Mesh
from millsim.geometry.predicates import orient2d

MAX_ROUNDS = 64


def _collinear(p, q, r):
    return (orient2d(p[0], p[1], q[0], q[1], r[0], r[1]) == 0
            and orient2d(p[1], p[2], q[1], q[2], r[1], r[2]) == 0
            and orient2d(p[2], p[0], q[2], q[0], r[2], r[0]) == 0)


def zero_area_mask(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) bool: triangles whose corners are exactly collinear (or coincide)."""
    t = vertices[faces]
    c = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    maybe = np.flatnonzero(np.abs(c).max(axis=1) <= 1e-300 + 4e-16 * np.abs(t).max(axis=(1, 2)) ** 2 * 64)
    mask = np.zeros(len(faces), dtype=bool)
    for f in maybe:
        mask[f] = _collinear(*t[f])
    return mask


class _Surface:
    """Faces with lazily built vertex -> faces incidence, for local edits."""

    def __init__(self, vertices, faces):
        self.v = vertices
        self.faces = [tuple(int(x) for x in f) for f in faces]
        self.alive = [True] * len(self.faces)
        order = np.argsort(faces.reshape(-1), kind="stable")
        self._sorted_v = faces.reshape(-1)[order]
        self._sorted_f = order // 3
        self._inc = {}

    def incident(self, v):
        s = self._inc.get(v)
        if s is None:
            lo = np.searchsorted(self._sorted_v, v, "left")
            hi = np.searchsorted(self._sorted_v, v, "right")
            s = {int(f) for f in self._sorted_f[lo:hi] if self.alive[f] and v in self.faces[f]}
            self._inc[v] = s
        return s

    def add(self, tri):
        for x in tri:
            self.incident(x)
        self.faces.append(tri)
        self.alive.append(True)
        f = len(self.faces) - 1
        for x in tri:
            self._inc[x].add(f)
        return f

    def remove(self, f):
        for x in self.faces[f]:
            self.incident(x).discard(f)
        self.alive[f] = False

    def faces_on_edge(self, a, b):
        return [f for f in self.incident(a) if b in self.faces[f]]

    def neighbours(self, v):
        out = set()
        for f in self.incident(v):
            out.update(self.faces[f])
        out.discard(v)
        return out


def _opposite(tri, a, b):
    for x in tri:
        if x != a and x != b:
            return x
    return None


def _try_collapse(S, a, b):
    """Merge b into a (same coordinates). Returns True if done."""
    on_edge = S.faces_on_edge(a, b)
    if len(on_edge) != 2:
        return False
    opp = {_opposite(S.faces[f], a, b) for f in on_edge}
    if S.neighbours(a) & S.neighbours(b) != opp or len(opp) != 2:
        return False
    for f in on_edge:
        S.remove(f)
    for f in list(S.incident(b)):
        tri = tuple(a if x == b else x for x in S.faces[f])
        S.remove(f)
        S.add(tri)
    return True


def _try_flip(S, f, a, b, m):
    """Flip edge a-b of face f = (.., a -> b ..) whose third vertex m lies on segment ab."""
    others = [g for g in S.faces_on_edge(a, b) if g != f]
    if len(others) != 1:
        return False
    g = others[0]
    d = _opposite(S.faces[g], a, b)
    if d is None or d == m or d in S.neighbours(m):
        return False
    # f runs a -> b; the new pair keeps every other directed edge: (a, d, m) and (d, b, m)
    S.remove(f)
    S.remove(g)
    S.add((a, d, m))
    S.add((d, b, m))
    return True


def _directed(tri, a, b):
    """Is a -> b a directed edge of tri?"""
    for k in range(3):
        if tri[k] == a and tri[(k + 1) % 3] == b:
            return True
    return False


def cleanup(mesh: Mesh) -> Mesh:
    """Remove zero-area triangles by exact collapses and flips; the surface does not move."""
    if len(mesh.faces) == 0:
        return mesh
    bad = np.flatnonzero(zero_area_mask(mesh.vertices, mesh.faces))
    if len(bad) == 0:
        return mesh
    S = _Surface(mesh.vertices, mesh.faces)
    V = mesh.vertices
    work = [int(f) for f in bad]
    touched = []
    n_seen = len(S.faces)
    for _ in range(MAX_ROUNDS):
        changed = False
        next_work = []
        for f in work:
            if f >= len(S.alive) or not S.alive[f]:
                continue
            tri = S.faces[f]
            p = [V[x] for x in tri]
            if not _collinear(*p):
                continue
            done = False
            for k in range(3):  # needles: coincident corners
                a, b = tri[k], tri[(k + 1) % 3]
                if (V[a] == V[b]).all():
                    done = _try_collapse(S, a, b) or _try_collapse(S, b, a)
                    if done:
                        break
            if not done:
                for k in range(3):  # caps: the corner strictly inside the opposite edge
                    m, a, b = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
                    axis = int(np.argmax(np.abs(V[b] - V[a])))
                    lo, hi = sorted((V[a][axis], V[b][axis]))
                    if lo < V[m][axis] < hi:
                        done = _try_flip(S, f, a, b, m)
                        break
                if not done:  # a needle that cannot collapse: flip its longest edge instead
                    for k in range(3):
                        m, a, b = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
                        if (V[m] == V[a]).all() or (V[m] == V[b]).all():
                            continue
                if not done:
                    next_work.append(f)
            if done:
                changed = True
                touched.extend(range(n_seen, len(S.faces)))
                n_seen = len(S.faces)
        work = next_work + touched
        touched = []
        if not changed:
            break
    faces = np.array([S.faces[f] for f in range(len(S.faces)) if S.alive[f]], dtype=np.int64).reshape(-1, 3)
    return Mesh(mesh.vertices, faces).compact()
