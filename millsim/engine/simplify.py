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

from millsim.compile.jit import inner, leaf, njit
from millsim.geometry.predicates import orient2d
from millsim.geometry.spatial import copy_into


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


# ------------------------------------------------------------------ compiled kernel
# The same removals as `simplify` above (which stays as the readable reference the tests compare
# against), on flat arrays: faces in a growable table, each vertex's faces in a singly linked
# list of corner slots (dead faces are skipped, not unlinked), the queue a stack.

MAX_RING = 48  # vertices with more faces than this are left alone


@leaf
def _fan_normal_k(V, v, ring, lo, hi, closed, k):
    """Unit area-weighted normal (a 3-tuple) of the fan v-ring[lo..hi] (closed: all of
    ring[:k]), or zeros."""
    n0 = 0.0
    n1 = 0.0
    n2 = 0.0
    count = k if closed else hi - lo
    i = lo % k if k > 0 else 0
    for t in range(count):
        j = i + 1 if i + 1 < k else 0  # (lo + t + 1) % k, without a division per triangle
        a = ring[i]
        b = ring[j]
        i = j
        ux = V[a, 0] - V[v, 0]
        uy = V[a, 1] - V[v, 1]
        uz = V[a, 2] - V[v, 2]
        wx = V[b, 0] - V[v, 0]
        wy = V[b, 1] - V[v, 1]
        wz = V[b, 2] - V[v, 2]
        n0 += uy * wz - uz * wy
        n1 += uz * wx - ux * wz
        n2 += ux * wy - uy * wx
    length = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    if length > 0.0 and math.isfinite(length):
        return n0 / length, n1 / length, n2 / length
    return 0.0, 0.0, 0.0


@leaf(inlined=True)
def _deviation_k(V, v, ids, k, n):
    """The largest distance of the vertices ids[:k] from the plane through v normal to n."""
    d = 0.0
    for i in range(k):
        x = ids[i]
        e = abs((V[x, 0] - V[v, 0]) * n[0] + (V[x, 1] - V[v, 1]) * n[1] + (V[x, 2] - V[v, 2]) * n[2])
        if e > d:
            d = e
    return d


@leaf
def _clip_k(V, v, poly, k, n, closed, out, n_out, work):
    """Ear-clip poly[:k] in the projection along n (see _clip_side); appends triangles to out
    from row n_out. Returns the new row count, or -1. work: scratch of k rows at least."""
    axis = 0
    if abs(n[1]) > abs(n[axis]):
        axis = 1
    if abs(n[2]) > abs(n[axis]):
        axis = 2
    if n[axis] > 0:
        kx, ky = (axis + 1) % 3, (axis + 2) % 3
    else:
        kx, ky = (axis + 2) % 3, (axis + 1) % 3
    m = k if closed else k - 1
    for i in range(m):
        a = poly[i]
        b = poly[(i + 1) % k]
        if orient2d(V[v, kx], V[v, ky], V[a, kx], V[a, ky], V[b, kx], V[b, ky]) <= 0:
            return -1
    for i in range(k):
        work[i] = poly[i]
    size = k
    while size > 3:
        cut = -1
        for i in range(size):
            a = work[(i - 1) % size]
            b = work[i]
            c = work[(i + 1) % size]
            if orient2d(V[a, kx], V[a, ky], V[b, kx], V[b, ky], V[c, kx], V[c, ky]) <= 0:
                continue
            blocked = False
            for j in range(size):
                x = work[j]
                if x == a or x == b or x == c:
                    continue
                if (orient2d(V[a, kx], V[a, ky], V[b, kx], V[b, ky], V[x, kx], V[x, ky]) >= 0
                        and orient2d(V[b, kx], V[b, ky], V[c, kx], V[c, ky], V[x, kx], V[x, ky]) >= 0
                        and orient2d(V[c, kx], V[c, ky], V[a, kx], V[a, ky], V[x, kx], V[x, ky]) >= 0):
                    blocked = True
                    break
            if not blocked:
                cut = i
                break
        if cut < 0:
            return -1
        out[n_out, 0] = work[(cut - 1) % size]
        out[n_out, 1] = work[cut]
        out[n_out, 2] = work[(cut + 1) % size]
        n_out += 1
        for j in range(cut, size - 1):
            work[j] = work[j + 1]
        size -= 1
    a, b, c = work[0], work[1], work[2]
    if orient2d(V[a, kx], V[a, ky], V[b, kx], V[b, ky], V[c, kx], V[c, ky]) <= 0:
        return -1
    out[n_out, 0] = a
    out[n_out, 1] = b
    out[n_out, 2] = c
    return n_out + 1


@njit
def _removal_k(V, v, ring, band, out):
    """Flat, then crease removal of v (see _flat_removal, _crease_removal): the number of new
    triangles written to out and the deviation, or (-1, 0). (`_removal_in` with its scratch.)"""
    k = len(ring)
    return _removal_in(V, v, ring, k, band, out, np.empty(k + 2, dtype=np.int64), np.empty(k + 2, dtype=np.int64),
                       np.empty(k + 2, dtype=np.int64))


@leaf
def _removal_in(V, v, ring, k, band, out, work, side1, side2):
    """`_removal_k` on ring[:k], with scratch work, side1, side2 of k + 2 rows at least: a leaf,
    for the kernel's loop over the candidates (no allocation, no reference counts)."""
    n = _fan_normal_k(V, v, ring, 0, k, True, k)
    if n[0] != 0.0 or n[1] != 0.0 or n[2] != 0.0:
        dev = _deviation_k(V, v, ring, k, n)
        if dev <= band:
            count = _clip_k(V, v, ring, k, n, True, out, 0, work)
            if count > 0:
                return count, dev
    for i in range(k):
        u = ring[i]
        dux = V[u, 0] - V[v, 0]
        duy = V[u, 1] - V[v, 1]
        duz = V[u, 2] - V[v, 2]
        stop = k - 1 if i == 0 else k
        for j in range(i + 2, stop):
            w = ring[j]
            dwx = V[w, 0] - V[v, 0]
            dwy = V[w, 1] - V[v, 1]
            dwz = V[w, 2] - V[v, 2]
            if dux * dwx + duy * dwy + duz * dwz >= 0.0:
                continue
            ex = V[w, 0] - V[u, 0]
            ey = V[w, 1] - V[u, 1]
            ez = V[w, 2] - V[u, 2]
            el = math.sqrt(ex * ex + ey * ey + ez * ez)
            cx = ey * (-duz) - ez * (-duy)
            cy = ez * (-dux) - ex * (-duz)
            cz = ex * (-duy) - ey * (-dux)
            dev = math.sqrt(cx * cx + cy * cy + cz * cz) / el
            if not dev <= band:
                continue
            # side1 = ring[i..j], side2 = ring[j..] then ring[..i]
            k1 = j + 1 - i
            for t in range(k1):
                side1[t] = ring[i + t]
            k2 = 0
            for t in range(j, k):
                side2[k2] = ring[t]
                k2 += 1
            for t in range(i + 1):
                side2[k2] = ring[t]
                k2 += 1
            n1 = _fan_normal_k(V, v, side1, 0, k1 - 1, False, k1)
            n2 = _fan_normal_k(V, v, side2, 0, k2 - 1, False, k2)
            if (n1[0] == 0.0 and n1[1] == 0.0 and n1[2] == 0.0) or (n2[0] == 0.0 and n2[1] == 0.0 and n2[2] == 0.0):
                continue
            dev = max(dev, _deviation_k(V, v, side1, k1, n1), _deviation_k(V, v, side2, k2, n2))
            if dev > band:
                continue
            c1 = _clip_k(V, v, side1, k1, n1, False, out, 0, work)
            if c1 < 0:
                continue
            c2 = _clip_k(V, v, side2, k2, n2, False, out, c1, work)
            if c2 < 0:
                continue
            return c2, dev
    return -1, 0.0


@njit(shared=True)
def _simplify_kernel(V, F, candidates, frozen, tol):
    m = F.shape[0]
    n = V.shape[0]
    cap = 2 * m + 64
    T = np.empty((cap, 3), dtype=np.int64)
    copy_into(T, 0, F, m)
    alive = np.zeros(cap, dtype=np.bool_)
    for f in range(m):
        alive[f] = True
    moved = np.zeros(cap)
    head = np.full(n, -1, dtype=np.int64)
    nxt = np.full(3 * cap, -1, dtype=np.int64)
    for f in range(m):
        for c in range(3):
            s = 3 * f + c
            nxt[s] = head[T[f, c]]
            head[T[f, c]] = s
    nf = m
    stack = np.empty(n + 3 * cap, dtype=np.int64)
    queued = np.zeros(n, dtype=np.bool_)
    top = 0
    for i in range(len(candidates)):
        v = candidates[i]
        if not frozen[v] and not queued[v]:
            stack[top] = v
            top += 1
            queued[v] = True
    fan = np.empty(MAX_RING + 1, dtype=np.int64)
    rank = np.empty(cap, dtype=np.int64)  # a face's row after a compaction
    first = np.empty(MAX_RING + 1, dtype=np.int64)
    second = np.empty(MAX_RING + 1, dtype=np.int64)
    new = np.empty((2 * MAX_RING, 3), dtype=np.int64)
    ring = np.empty(MAX_RING + 2, dtype=np.int64)  # v's ring, and `_removal_in`'s scratch
    work = np.empty(MAX_RING + 2, dtype=np.int64)
    side1 = np.empty(MAX_RING + 2, dtype=np.int64)
    side2 = np.empty(MAX_RING + 2, dtype=np.int64)
    while top > 0:
        top -= 1
        v = stack[top]
        queued[v] = False
        # the fan of v: its live faces, each as (next corner, corner after)
        deg = 0
        s = head[v]
        ok = True
        while s >= 0:
            f = s // 3
            if alive[f]:
                if deg == MAX_RING:
                    ok = False
                    break
                c = s % 3
                fan[deg] = f
                first[deg] = T[f, (c + 1) % 3]
                second[deg] = T[f, (c + 2) % 3]
                deg += 1
            s = nxt[s]
        if not ok or deg < 3:
            continue
        ring[0] = first[0]
        cur = 0
        for t in range(1, deg + 1):
            found = -1
            for q in range(deg):
                if first[q] == second[cur]:
                    found = q
                    break
            if found < 0:
                ok = False
                break
            if t == deg:
                ok = found == 0
                break
            if found == 0:
                ok = False
                break
            ring[t] = first[found]
            cur = found
        if not ok:
            continue
        budget = 0.0
        for q in range(deg):
            if moved[fan[q]] > budget:
                budget = moved[fan[q]]
        if budget >= tol:
            continue
        count, dev = _removal_in(V, v, ring, deg, 0.5 * (tol - budget), new, work, side1, side2)
        if count < 0:
            continue
        # new interior edges must not exist already, nor join two frozen vertices
        fine = True
        for r in range(count):
            for c in range(3):
                a = new[r, c]
                b = new[r, (c + 1) % 3]
                interior = False
                for r2 in range(count):
                    for c2 in range(3):
                        if new[r2, c2] == b and new[r2, (c2 + 1) % 3] == a:
                            interior = True
                if not interior:
                    continue
                if frozen[a] and frozen[b]:
                    fine = False
                s = head[a]
                while s >= 0 and fine:
                    g = s // 3
                    if alive[g] and (T[g, 0] == b or T[g, 1] == b or T[g, 2] == b):
                        fine = False
                    s = nxt[s]
        if not fine:
            continue
        if nf + count > cap:
            # the table is full of dead faces: keep the live ones in order, in place, relink.
            # A removal makes deg - 2 faces of deg, so the live faces never outnumber the
            # input's m, and cap = 2 m + 64 leaves room for any fan after this (the arrays are
            # never rebound: an array a loop may rebind costs reference counting at every turn)
            kept = 0
            for f in range(nf):
                if alive[f]:
                    rank[f] = kept  # the fan's faces move with the others
                    for c in range(3):
                        T[kept, c] = T[f, c]
                    moved[kept] = moved[f]
                    kept += 1
            for f in range(nf):
                alive[f] = f < kept
            nf = kept
            if nf + count > cap:
                break  # (cannot happen, see above) the faces so far stand
            for sl in range(len(nxt)):
                nxt[sl] = -1
            for v in range(n):
                head[v] = -1
            for f in range(nf):
                for c in range(3):
                    sl = 3 * f + c
                    nxt[sl] = head[T[f, c]]
                    head[T[f, c]] = sl
            for q in range(deg):
                fan[q] = rank[fan[q]]
        for q in range(deg):
            alive[fan[q]] = False
        for r in range(count):
            for c in range(3):
                T[nf, c] = new[r, c]
            alive[nf] = True
            moved[nf] = budget + 2.0 * dev
            for c in range(3):
                sl = 3 * nf + c
                nxt[sl] = head[T[nf, c]]
                head[T[nf, c]] = sl
            nf += 1
        for q in range(deg):
            x = ring[q]
            if not frozen[x] and not queued[x]:
                stack[top] = x
                top += 1
                queued[x] = True
    return T[:nf][alive[:nf]]


def simplify_fast(V: np.ndarray, F: np.ndarray, candidates, tol: float, frozen=None) -> np.ndarray:
    """`simplify` through the compiled kernel (vertices with more than MAX_RING faces are left
    alone). frozen : (n,) bool mask or an iterable of vertex ids."""
    if tol <= 0 or len(F) == 0:
        return F
    V = np.ascontiguousarray(V, dtype=np.float64)
    mask = np.zeros(len(V), dtype=np.bool_)
    if frozen is not None:
        ids = np.fromiter((int(x) for x in frozen), dtype=np.int64) if not isinstance(frozen, np.ndarray) else frozen
        if ids.dtype == np.bool_:
            mask = ids.copy()
        elif len(ids):
            mask[ids] = True
    cand = np.ascontiguousarray(np.asarray(candidates, dtype=np.int64))
    return _simplify_kernel(V, np.ascontiguousarray(F, dtype=np.int64), cand, mask, float(tol))
