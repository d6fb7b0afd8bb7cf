"""Growth control: remove the vertices a cut made needlessly, moving the surface by at most `tol`.

A milled surface is made of the planar facets of many sweeps. Each cut leaves vertices on the
surfaces it crosses; later cuts remove most of what they bound, but not the vertices: a flat
region ends up fanned around points that no longer bound anything, and straight creases carry
vertices where old curves crossed them. Two local removals undo that (seed paper section 4
names the growth as its open problem):

  - a *flat* vertex: it and its ring lie within tol / 2 of one plane, and every incident face
    faces the plane's side. The ring, projected on the plane, is a simple polygon star-shaped
    from the vertex (each incident face keeps its orientation in the projection, checked
    exactly on the projected coordinates), so ear clipping it gives a valid triangulation;
  - a *crease* vertex: its ring splits at two ring vertices u, w into two sides, each flat as
    above in its own plane, and the vertex lies within tol / 2 of the line u-w. Both sides are
    ear-clipped with u-w as their closing edge.

Every point of the old and the new surface lies within tol / 2 of the same plane, so the surface
moves by at most tol. A removal is refused when a new edge already exists (the surface would stop
being a 2-manifold), when it joins two vertices of a patch's open boundary (their other faces
are not in view), or when a new triangle would be degenerate. The caller checks the result
exactly (the milling fast path checks every cut's patch) and falls back to the unsimplified
result when that check fails.
"""
import math

import numpy as np

from millsim.geometry.predicates import orient2d


def simplify(V: np.ndarray, F: np.ndarray, candidates, tol: float, frozen=frozenset()) -> np.ndarray:
    """Remove flat and crease vertices among `candidates` (vertex ids), within `tol` (mm).

    V : (n, 3) float64;  F : (m, 3) int64, a closed or open oriented 2-manifold;
    frozen : vertex ids never removed and never joined to each other (an open patch's boundary).
    Returns the new (k, 3) faces; the vertex ids are unchanged (removed vertices go unreferenced).
    How far the surface has moved is tracked per face across removals, so repeated removals in
    one region stay within tol together.
    """
    if tol <= 0 or len(F) == 0:
        return F
    mesh = _Fans(F, len(V))
    queue = [int(v) for v in candidates if int(v) not in frozen]
    queued = set(queue)
    while queue:
        v = queue.pop()
        queued.discard(v)
        ring = mesh.ring(v)
        if ring is None:
            continue
        budget = tol - mesh.moved_around(v)
        if budget <= 0.0:
            continue
        found = _flat_removal(V, v, ring, 0.5 * budget) or _crease_removal(V, v, ring, 0.5 * budget)
        if found is None or not mesh.can_add(found[0], frozen):
            continue
        new, deviation = found
        mesh.replace_fan(v, new, mesh.moved_around(v) + 2.0 * deviation)
        for x in ring:
            if x not in frozen and x not in queued:
                queue.append(x)
                queued.add(x)
    return mesh.faces()


class _Fans:
    """Faces keyed by id with directed-edge and vertex incidence, for fan replacements."""

    def __init__(self, F, n):
        self.tri = {f: (int(a), int(b), int(c)) for f, (a, b, c) in enumerate(F.tolist())}
        self.moved = {}  # face -> how far the surface under it may have moved (0 if absent)
        self.edge = {}
        self.at = [[] for _ in range(n)]
        for f, t in self.tri.items():
            self._link(f, t)
        self.next_id = len(F)

    def _link(self, f, t):
        for k in range(3):
            self.edge[(t[k], t[(k + 1) % 3])] = f
            self.at[t[k]].append(f)

    def _unlink(self, f):
        t = self.tri.pop(f)
        for k in range(3):
            del self.edge[(t[k], t[(k + 1) % 3])]
            self.at[t[k]].remove(f)

    def ring(self, v):
        """The ring of v in counter-clockwise order (as its faces run), or None when v's faces
        do not form one closed fan (a boundary or a pinched vertex)."""
        faces = self.at[v]
        if len(faces) < 3:
            return None
        nxt = {}
        for f in faces:
            t = self.tri[f]
            k = t.index(v)
            nxt[t[(k + 1) % 3]] = t[(k + 2) % 3]
        if len(nxt) != len(faces):
            return None
        start = next(iter(nxt))
        ring = [start]
        while True:
            x = nxt.get(ring[-1])
            if x is None:
                return None
            if x == start:
                break
            ring.append(x)
            if len(ring) > len(faces):
                return None
        return ring if len(ring) == len(faces) else None

    def moved_around(self, v):
        """How far the surface around v has moved already (the largest over its faces)."""
        return max((self.moved.get(f, 0.0) for f in self.at[v]), default=0.0)

    def can_add(self, new, frozen):
        """Are the new faces' interior edges new to the mesh (and not between two frozen
        vertices)? Their boundary edges are the ring's, which exist once each way already."""
        own = set()
        for t in new:
            for k in range(3):
                own.add((t[k], t[(k + 1) % 3]))
        for a, b in own:
            if (b, a) in own:  # an edge inside the new fan: it must not exist elsewhere
                if (a, b) in self.edge or (b, a) in self.edge:
                    return False
                if a in frozen and b in frozen:
                    return False
        return True

    def replace_fan(self, v, new, moved):
        for f in list(self.at[v]):
            self._unlink(f)
            self.moved.pop(f, None)
        for t in new:
            f = self.next_id
            self.next_id += 1
            self.tri[f] = t
            self.moved[f] = moved
            self._link(f, t)

    def faces(self):
        return np.array(list(self.tri.values()), dtype=np.int64).reshape(-1, 3)


def _flat_removal(V, v, ring, band):
    """(new faces, deviation) for the ring of a flat vertex v, or None. The deviation is the
    largest distance of the ring from the plane through v (at most band)."""
    n = _fan_normal(V, v, ring)
    if n is None:
        return None
    deviation = float(np.abs((V[ring] - V[v]) @ n).max())
    if deviation > band:
        return None
    tris = _clip_side(V, v, ring, n, closed=True)
    return None if tris is None else (tris, deviation)


def _crease_removal(V, v, ring, band):
    """(new faces, deviation) when v sits on a straight crease between two flat sides, or None.
    The deviation is the largest distance of v from the line u-w and of each side from its
    plane through v (at most band)."""
    k = len(ring)
    p = V[v]
    for i in range(k):
        u = ring[i]
        du = V[u] - p
        lu = float(np.linalg.norm(du))
        if lu == 0.0:
            continue
        for j in range(i + 2, k - (1 if i == 0 else 0)):
            w = ring[j]
            dw = V[w] - p
            lw = float(np.linalg.norm(dw))
            if lw == 0.0 or float(du @ dw) >= 0.0:
                continue
            # distance of v from the line u-w
            uw = V[w] - V[u]
            deviation = float(np.linalg.norm(np.cross(uw, p - V[u]))) / float(np.linalg.norm(uw))
            if deviation > band:
                continue
            out = []
            for side in (ring[i:j + 1], ring[j:] + ring[:i + 1]):
                n = _fan_normal(V, v, side, open_fan=True)
                if n is None:
                    out = None
                    break
                deviation = max(deviation, float(np.abs((V[side] - p) @ n).max()))
                tris = None if deviation > band else _clip_side(V, v, side, n, closed=False)
                if tris is None:
                    out = None
                    break
                out.extend(tris)
            if out is not None:
                return out, deviation
    return None


def _fan_normal(V, v, ring, open_fan=False):
    """Area-weighted unit normal of the fan v-ring (closed unless open_fan), or None."""
    p = V[v]
    q = V[ring] - p
    m = len(ring) if not open_fan else len(ring) - 1
    n = np.zeros(3)
    for i in range(m):
        n += np.cross(q[i], q[(i + 1) % len(ring)])
    length = float(np.linalg.norm(n))
    if length == 0.0 or not math.isfinite(length):
        return None
    return n / length


def _clip_side(V, v, ring, n, closed):
    """Ear-clip the polygon `ring` (closed: the whole ring of v; open: one side, closed by the
    segment from its last vertex back to its first) in the projection along n's largest axis.
    The fan v-ring must be positively oriented in the projection, face by face (exact), so the
    polygon is star-shaped from v. Returns the triangles or None."""
    axis = int(np.argmax(np.abs(n)))
    keep = [(axis + 1) % 3, (axis + 2) % 3] if n[axis] > 0 else [(axis + 2) % 3, (axis + 1) % 3]
    P = {x: (float(V[x][keep[0]]), float(V[x][keep[1]])) for x in list(ring) + [v]}
    m = len(ring) if closed else len(ring) - 1
    pv = P[v]
    for i in range(m):
        a, b = P[ring[i]], P[ring[(i + 1) % len(ring)]]
        if orient2d(pv[0], pv[1], a[0], a[1], b[0], b[1]) <= 0:
            return None
    poly = list(ring)
    out = []
    while len(poly) > 3:
        cut = -1
        for i in range(len(poly)):
            a, b, c = poly[i - 1], poly[i], poly[(i + 1) % len(poly)]
            pa, pb, pc = P[a], P[b], P[c]
            if orient2d(pa[0], pa[1], pb[0], pb[1], pc[0], pc[1]) <= 0:
                continue
            blocked = False
            for x in poly:
                if x in (a, b, c):
                    continue
                px = P[x]
                if (orient2d(pa[0], pa[1], pb[0], pb[1], px[0], px[1]) >= 0
                        and orient2d(pb[0], pb[1], pc[0], pc[1], px[0], px[1]) >= 0
                        and orient2d(pc[0], pc[1], pa[0], pa[1], px[0], px[1]) >= 0):
                    blocked = True
                    break
            if not blocked:
                cut = i
                break
        if cut < 0:
            return None
        a, b, c = poly[cut - 1], poly[cut], poly[(cut + 1) % len(poly)]
        out.append((a, b, c))
        del poly[cut]
    pa, pb, pc = (P[x] for x in poly)
    if orient2d(pa[0], pa[1], pb[0], pb[1], pc[0], pc[1]) <= 0:
        return None
    out.append(tuple(poly))
    return out
