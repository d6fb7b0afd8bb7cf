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
import numpy as np

from millsim.geometry.mesh import Mesh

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


def zero_area_mask(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) bool: triangles whose corners are exactly collinear (decided exactly)."""
    from millsim.geometry.predicates import orient2d

    t = vertices[faces]
    c = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    scale = np.abs(t).max(axis=(1, 2))
    maybe = np.flatnonzero(np.abs(c).max(axis=1) <= 64 * np.finfo(float).eps * np.maximum(scale, 1e-300) ** 2)
    mask = np.zeros(len(faces), dtype=bool)
    for f in maybe:
        p, q, r = t[f]
        mask[f] = (orient2d(p[0], p[1], q[0], q[1], r[0], r[1]) == 0
                   and orient2d(p[1], p[2], q[1], q[2], r[1], r[2]) == 0
                   and orient2d(p[2], p[0], q[2], q[0], r[2], r[0]) == 0)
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


def _normal(V, tri):
    a, b, c = V[tri[0]], V[tri[1]], V[tri[2]]
    return np.cross(b - a, c - a)


def _height(V, tri):
    a, b, c = V[tri[0]], V[tri[1]], V[tri[2]]
    longest = max(np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c))
    return np.linalg.norm(np.cross(b - a, c - a)) / longest if longest > 0 else 0.0


def _turns_over(V, old, new, slack):
    """Would replacing triangle `old` by `new` turn it over? Degenerate triangles (old or new,
    within slack) never block: their normals mean nothing, and the new ones are fixed later."""
    if _height(V, old) <= slack or _height(V, new) <= slack:
        return False
    return float(np.dot(_normal(V, old), _normal(V, new))) <= 0.0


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
    opp = {_opposite(S.faces[f], a, b) for f in on_edge}
    if len(opp) != 2 or S.neighbours(a) & S.neighbours(b) != opp:
        return False
    moved = [f for f in S.incident(b) if f not in on_edge]
    for f in moved:
        old = S.faces[f]
        new = tuple(a if x == b else x for x in old)
        if _turns_over(V, old, new, slack):
            return False
    for f in on_edge:
        S.remove(f)
    for f in moved:
        tri = tuple(a if x == b else x for x in S.faces[f])
        S.remove(f)
        S.add(tri)
    return True


def _try_flip(S, V, f, a, b, m, slack):
    """Flip edge a-b of face f (which runs a -> b) whose third corner m lies on segment ab."""
    others = [g for g in S.faces_on_edge(a, b) if g != f]
    if len(others) != 1:
        return False
    g = others[0]
    d = _opposite(S.faces[g], a, b)
    if d is None or d == m or d in S.neighbours(m):
        return False
    new1, new2 = (a, d, m), (d, b, m)
    if _turns_over(V, S.faces[g], new1, slack) or _turns_over(V, S.faces[g], new2, slack):
        return False
    S.remove(f)
    S.remove(g)
    S.add(new1)
    S.add(new2)
    return True


def _fix(S, V, f, slack):
    """Try to remove degenerate face f. Returns True if the mesh changed."""
    tri = S.faces[f]
    p = [V[x] for x in tri]
    lengths = [np.linalg.norm(p[(k + 1) % 3] - p[k]) for k in range(3)]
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
    ab = V[b] - V[a]
    t = float(np.dot(V[m] - V[a], ab) / max(np.dot(ab, ab), 1e-300))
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
        n_before = len(S.faces)
        changed = False
        retry = []
        for f in work:
            if not S.alive[f]:
                continue
            if not degenerate_mask(V, np.array([S.faces[f]]), slack)[0]:
                continue
            if _fix(S, V, f, slack):
                changed = True
            else:
                retry.append(f)
        fresh = [f for f in range(n_before, len(S.faces)) if S.alive[f]]
        if fresh:
            fresh_faces = np.array([S.faces[f] for f in fresh])
            fresh = [f for f, bad_f in zip(fresh, degenerate_mask(V, fresh_faces, slack)) if bad_f]
        work = retry + fresh
        if not changed or not work:
            break
    faces = np.array([S.faces[f] for f in range(len(S.faces)) if S.alive[f]], dtype=np.int64).reshape(-1, 3)
    return Mesh(V, faces).compact()
