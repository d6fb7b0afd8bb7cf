"""Polygon triangulation for the retriangulation stage: ear clipping in the perturbed plane.

Polygons here are small (the pieces of one intersected triangle), so O(n^2) ear clipping is
fine. Their vertices are limit positions (crossing points rounded to doubles), which may
coincide or be collinear where the perturbed configuration is degenerate in the limit. So every
orientation is taken in the perturbed configuration, to first order: the limit positions decide
when their orientation is clear of rounding; otherwise the first-order motion of the points
under the homothety, then under the translation, decides (the order of the symbolic
perturbation). The triangles are then valid in the perturbed configuration and, in the limit,
never overlap: at worst they have zero area, which the cleanup stage removes.
"""
import numpy as np

from millsim.compile.jit import inner, leaf, njit

# Orientations whose magnitude is below this fraction of (scale * edge lengths) are ties in the
# limit geometry: crossing points are rounded by about 2**-52 of the coordinate magnitude.
TIE_SLACK = 2.0 ** -44


class PerturbedPlane:
    """2-D positions of a face's vertices with their first-order perturbation motion.

    ids : sequence of global vertex ids;  pos, d_eps, d_tau : (n, 2) float64
    """

    def __init__(self, ids, pos, d_eps, d_tau, scale):
        self.index = {int(v): k for k, v in enumerate(ids)}
        self.pos = pos
        self.d_eps = d_eps
        self.d_tau = d_tau
        self.scale = max(float(scale), 1e-300)

    def drop_last(self, vid):
        del self.index[int(vid)]
        self.pos = self.pos[:-1]
        self.d_eps = self.d_eps[:-1]
        self.d_tau = self.d_tau[:-1]

    def add_vertex(self, vid, rows):
        """A new vertex at the mean of the given rows (positions and motions)."""
        self.index[int(vid)] = len(self.pos)
        self.pos = np.vstack([self.pos, self.pos[rows].mean(axis=0)])
        self.d_eps = np.vstack([self.d_eps, self.d_eps[rows].mean(axis=0)])
        self.d_tau = np.vstack([self.d_tau, self.d_tau[rows].mean(axis=0)])

    def orient(self, i, j, k):
        """Sign of the perturbed orientation of vertices i, j, k (global ids)."""
        a, b, c, u, w, clear, size = self._limit(i, j, k)
        if clear:
            return clear
        for D in (self.d_eps, self.d_tau):
            du = D[b] - D[a]
            dw = D[c] - D[a]
            first = (u[0] * dw[1] - u[1] * dw[0]) + (du[0] * w[1] - du[1] * w[0])
            dsize = abs(du[0]) + abs(du[1]) + abs(dw[0]) + abs(dw[1])
            if abs(first) > TIE_SLACK * (self.scale * dsize + size * (dsize + self.scale)):
                return 1 if first > 0 else -1
        du = self.d_eps[b] - self.d_eps[a]
        dw = self.d_eps[c] - self.d_eps[a]
        second = du[0] * dw[1] - du[1] * dw[0]
        if second != 0.0:
            return 1 if second > 0 else -1
        return 0

    def orient_limit(self, i, j, k):
        """The sign of the orientation of vertices i, j, k in the limit: 0 when within the
        rounding ties (`orient` without the perturbation's terms)."""
        return self._limit(i, j, k)[5]

    def _limit(self, i, j, k):
        """(rows a, b, c of i, j, k; u = b - a, w = c - a; the limit's sign, 0 within the
        rounding ties; the size the tie is measured against)."""
        a, b, c = self.index[i], self.index[j], self.index[k]
        P = self.pos
        u = P[b] - P[a]
        w = P[c] - P[a]
        det = u[0] * w[1] - u[1] * w[0]
        size = abs(u[0]) + abs(u[1]) + abs(w[0]) + abs(w[1])
        sign = (1 if det > 0 else -1) if abs(det) > TIE_SLACK * self.scale * size else 0
        return a, b, c, u, w, sign, size

    def same(self, i, j):
        a, b = self.index[i], self.index[j]
        return (np.array_equal(self.pos[a], self.pos[b]) and np.array_equal(self.d_eps[a], self.d_eps[b])
                and np.array_equal(self.d_tau[a], self.d_tau[b]))

    def _key(self, v):
        """Perturbed lexicographic position of vertex v: limit x, y, then their motions."""
        i = self.index[v]
        return (self.pos[i][0], self.pos[i][1], self.d_eps[i][0], self.d_eps[i][1],
                self.d_tau[i][0], self.d_tau[i][1], v)

    def orientation(self, ring):
        """+1 if the simple polygon `ring` runs counter-clockwise in the perturbed plane: the
        turn at its lexicographically lowest vertex decides."""
        n = len(ring)
        k = min(range(n), key=lambda j: self._key(ring[j]))
        return self.orient(ring[k - 1], ring[k], ring[(k + 1) % n])

    def inside_polygon(self, v, ring):
        """Is vertex v inside the polygon `ring` (ids)? Winding by perturbed orientations."""
        winding = 0
        n = len(ring)
        for k in range(n):
            a, b = ring[k], ring[(k + 1) % n]
            if a == v or b == v:
                return False
            ya_le = self._below_or_equal(a, v)
            yb_le = self._below_or_equal(b, v)
            if ya_le and not yb_le:
                if self.orient(a, b, v) > 0:
                    winding += 1
            elif not ya_le and yb_le:
                if self.orient(a, b, v) < 0:
                    winding -= 1
        return winding != 0

    def distance_to_polygon(self, ring, polygon):
        """Smallest distance between the limit positions of two rings (a last resort)."""
        P = self.pos
        pts = P[[self.index[i] for i in ring]]
        best = np.inf
        n = len(polygon)
        for k in range(n):
            a = P[self.index[polygon[k]]]
            b = P[self.index[polygon[(k + 1) % n]]]
            ab = b - a
            t = np.clip(((pts - a) @ ab) / max(float(ab @ ab), 1e-300), 0.0, 1.0)
            d = np.linalg.norm(pts - (a + t[:, None] * ab[None, :]), axis=1).min()
            best = min(best, float(d))
        return best

    def _below_or_equal(self, a, v):
        """Is y(a) <= y(v) in the perturbed plane (ties by the motions, then by id)?"""
        ia, iv = self.index[a], self.index[v]
        for arr in (self.pos, self.d_eps, self.d_tau):
            if arr[ia][1] != arr[iv][1]:
                return arr[ia][1] < arr[iv][1]
        return a <= v


def ear_clip(ids, plane: PerturbedPlane, taken=None, new_vertex=None):
    """Triangulate a simple counter-clockwise polygon of the perturbed plane.

    ids : list of vertex ids in order (a vertex may repeat where a hole is bridged);
    taken : set of undirected edges (i, j), i < j, existing elsewhere: no new diagonal repeats
    one, and the new diagonals are added to it.
    Returns a list of (i, j, k) id triples, counter-clockwise.
    """
    if taken is None:
        taken = set()
    poly = list(ids)
    out = []
    splits = 0
    while len(poly) > 3:
        n = len(poly)
        best = -1
        for strict in (True, False):
            for i in range(n):
                a, b, c = poly[i - 1], poly[i], poly[(i + 1) % n]
                if a == c or ((a, c) if a < c else (c, a)) in taken:
                    continue
                turn = plane.orient(a, b, c)
                if turn < 0 or (strict and turn == 0):
                    continue
                ok = True
                if turn > 0:
                    for j in range(n):
                        v = poly[j]
                        if v == a or v == b or v == c:
                            continue
                        if (plane.orient(a, b, v) >= 0 and plane.orient(b, c, v) >= 0
                                and plane.orient(c, a, v) >= 0):
                            ok = False
                            break
                if ok:
                    best = i
                    break
            if best >= 0:
                break
        if best < 0:
            if new_vertex is not None:
                # every ear repeats an edge that exists elsewhere: fan from a new vertex, placed
                # where the fan is valid in the perturbed plane (the mean of the corners, or of
                # a convex corner's triangle)
                rings = [poly] + [[poly[i - 1], poly[i], poly[(i + 1) % n]] for i in range(n)
                                  if plane.orient(poly[i - 1], poly[i], poly[(i + 1) % n]) > 0]
                s = None
                for ring in rings:
                    s = new_vertex(ring, plane)
                    if all(plane.orient(poly[i], poly[(i + 1) % n], s) >= 0 for i in range(n)):
                        break
                    new_vertex.discard(s, plane)
                    s = None
                if s is None:
                    # the corners' mean, taken when no side of the polygon clearly faces away
                    # from it in the limit (a fan that is only a tie off valid has zero area
                    # where it is wrong, which the cleanup removes)
                    s = new_vertex(poly, plane)
                    if any(plane.orient_limit(poly[i], poly[(i + 1) % n], s) < 0 for i in range(n)):
                        new_vertex.discard(s, plane)
                        s = None
                ear = _free_ear(poly, plane, taken) if s is None else -1
                if ear >= 0:
                    # no fan is valid even in the limit (the polygon is not star-shaped, or it
                    # touches itself): clip an ear that only a corner at its apex's position
                    # blocked, or, when the registry holds its diagonal, split it at a vertex inside
                    a, b, c = poly[ear - 1], poly[ear], poly[(ear + 1) % n]
                    if ((a, c) if a < c else (c, a)) not in taken:
                        taken.add((a, c) if a < c else (c, a))
                        out.append((a, b, c))
                        del poly[ear]
                        continue
                    if splits < len(ids):
                        s = new_vertex([a, b, c], plane)
                        out.extend([(a, b, s), (b, c, s)])
                        for v in (a, b, c):
                            taken.add((v, s) if v < s else (s, v))
                        poly[ear] = s
                        splits += 1
                        continue
                    s = None
                if s is None:
                    s = new_vertex(poly, plane)
                for i in range(len(poly)):
                    a, b = poly[i], poly[(i + 1) % len(poly)]
                    out.append((a, b, s))
                    taken.add((a, s) if a < s else (s, a))
                return out
            best = 0  # no ear even in the perturbed plane: leave it to the checks downstream
        a, b, c = poly[best - 1], poly[best], poly[(best + 1) % n]
        taken.add((a, c) if a < c else (c, a))
        out.append((a, b, c))
        del poly[best]
    if len(poly) == 3:
        out.append(tuple(poly))
    return out


def _free_ear(poly, plane, taken):
    """The first strictly convex corner of `poly` whose triangle holds no other corner, where a
    corner at the same perturbed position as the triangle's apex does not count (a polygon
    that touches itself there): first among those whose diagonal the registry `taken` does not
    hold, then among all (-1 if none)."""
    n = len(poly)
    for free_only in (True, False):
        for i in range(n):
            a, b, c = poly[i - 1], poly[i], poly[(i + 1) % n]
            if a == c or (free_only and ((a, c) if a < c else (c, a)) in taken) or plane.orient(a, b, c) <= 0:
                continue
            if not any(plane.orient(a, b, v) >= 0 and plane.orient(b, c, v) >= 0 and plane.orient(c, a, v) >= 0
                       for v in poly if v not in (a, b, c) and not plane.same(v, b)):
                return i
    return -1


def _segments_cross(plane, p1, p2, q1, q2):
    """Do segments p1p2 and q1q2 cross properly in the perturbed plane?"""
    d1 = plane.orient(q1, q2, p1)
    d2 = plane.orient(q1, q2, p2)
    d3 = plane.orient(p1, p2, q1)
    d4 = plane.orient(p1, p2, q2)
    return d1 * d2 < 0 and d3 * d4 < 0


@njit
def _bridge_crosses(P, DE, DT, scale, a, b, rows, ids, x, y):
    """Does the segment between rows a and b (vertices x and y) cross properly one of the edges
    rows (k, 2) (vertices ids (k, 2)) that has neither x nor y among its ends, in the perturbed
    plane (P, DE, DT, scale as `_orient_rows` takes them)? `_segments_cross` over the edges."""
    for e in range(rows.shape[0]):
        if ids[e, 0] == x or ids[e, 1] == x or ids[e, 0] == y or ids[e, 1] == y:
            continue
        q1, q2 = rows[e, 0], rows[e, 1]
        d1 = _orient_rows(P, DE, DT, scale, q1, q2, a)
        d2 = _orient_rows(P, DE, DT, scale, q1, q2, b)
        d3 = _orient_rows(P, DE, DT, scale, a, b, q1)
        d4 = _orient_rows(P, DE, DT, scale, a, b, q2)
        if d1 * d2 < 0 and d3 * d4 < 0:
            return True
    return False


def bridge_holes(outer, holes, plane: PerturbedPlane):
    """Merge counter-clockwise `outer` with clockwise `holes` into one weakly simple polygon."""
    poly = list(outer)
    pos = plane.pos
    key = lambda i: pos[plane.index[i]][0]
    P, DE, DT = (np.ascontiguousarray(x, dtype=np.float64) for x in (plane.pos, plane.d_eps, plane.d_tau))
    for hole in sorted(holes, key=lambda h: -max(key(i) for i in h)):
        h_start = max(range(len(hole)), key=lambda k: key(hole[k]))
        hv = hole[h_start]
        ph = pos[plane.index[hv]]
        edges = [(poly[i], poly[(i + 1) % len(poly)]) for i in range(len(poly))]
        for h in holes:
            edges += [(h[i], h[(i + 1) % len(h)]) for i in range(len(h))]
        order = sorted(range(len(poly)), key=lambda k: float(np.sum((pos[plane.index[poly[k]]] - ph) ** 2)))
        chosen = order[0]
        # the first vertex, nearest first, whose bridge to hv crosses no edge (`_bridge_crosses`:
        # `_segments_cross` over the edges, compiled)
        ids = np.array(edges, dtype=np.int64).reshape(-1, 2)
        rows = np.array([plane.index[i] for i in ids.reshape(-1).tolist()], dtype=np.int64).reshape(-1, 2)
        for k in order:
            v = poly[k]
            if _bridge_crosses(P, DE, DT, plane.scale, np.int64(plane.index[hv]), np.int64(plane.index[v]), rows, ids,
                               np.int64(hv), np.int64(v)):
                continue
            chosen = k
            break
        ring = hole[h_start:] + hole[:h_start]
        poly = poly[:chosen + 1] + ring + [hv] + poly[chosen:]
    return poly


# ------------------------------------------------------------------ compiled fast path

@leaf(inlined=True)
def _orient_rows(P, DE, DT, scale, a, b, c):
    """PerturbedPlane.orient on row indices (the same rule, compiled): the plain sign inlined
    into the caller's loop, a tie decided by `_orient_rows_tie`."""
    ux = P[b, 0] - P[a, 0]
    uy = P[b, 1] - P[a, 1]
    wx = P[c, 0] - P[a, 0]
    wy = P[c, 1] - P[a, 1]
    det = ux * wy - uy * wx
    size = abs(ux) + abs(uy) + abs(wx) + abs(wy)
    if abs(det) > TIE_SLACK * scale * size:
        return 1 if det > 0 else -1
    return _orient_rows_tie(DE, DT, scale, a, b, c, ux, uy, wx, wy, size)


@leaf
def _orient_rows_tie(DE, DT, scale, a, b, c, ux, uy, wx, wy, size):
    """_orient_rows past its plain sign, given its differences u = b - a, w = c - a and their
    size: the perturbation's terms, in order."""
    for level in range(2):
        D = DE if level == 0 else DT
        dux = D[b, 0] - D[a, 0]
        duy = D[b, 1] - D[a, 1]
        dwx = D[c, 0] - D[a, 0]
        dwy = D[c, 1] - D[a, 1]
        first = (ux * dwy - uy * dwx) + (dux * wy - duy * wx)
        dsize = abs(dux) + abs(duy) + abs(dwx) + abs(dwy)
        if abs(first) > TIE_SLACK * (scale * dsize + size * (dsize + scale)):
            return 1 if first > 0 else -1
    dux = DE[b, 0] - DE[a, 0]
    duy = DE[b, 1] - DE[a, 1]
    dwx = DE[c, 0] - DE[a, 0]
    dwy = DE[c, 1] - DE[a, 1]
    second = dux * dwy - duy * dwx
    if second > 0.0:
        return 1
    if second < 0.0:
        return -1
    return 0


def ear_clip_fast(ids, plane: PerturbedPlane, taken, adjacency, new_vertex=None):
    """ear_clip through the compiled kernel (`_clip_one`); the same result rules. `adjacency`
    maps a vertex to the set of vertices it shares a registered edge with (kept in step with
    `taken`). One piece at a time: the per-piece reference of `clip_pieces`."""
    rows = np.array([plane.index[v] for v in ids], dtype=np.int64)
    row_id = np.empty(len(plane.pos), dtype=np.int64)
    for v, r in plane.index.items():
        row_id[r] = v
    present = set(ids)
    # the registered edges among the polygon's vertices (its own sides included)
    registry = new_edge_registry(np.array(
        [min(v, w) * int(ID_SPAN) + max(v, w) for v in present for w in adjacency.get(v, ()) if w in present],
        dtype=np.int64), np.int64(len(ids)))
    out = np.empty((max(len(ids) - 2, 1), 3), dtype=np.int64)
    count, left = _clip_one(plane.pos, plane.d_eps, plane.d_tau, plane.scale, rows, row_id, registry, out, 0)
    if left > 0:
        tris = ear_clip(ids, plane, taken, new_vertex)
    else:
        tris = [tuple(int(v) for v in t) for t in row_id[out[:count]]]
    for a, b, c in tris:
        for p, q in ((a, b), (b, c), (c, a)):
            # every edge goes into both (the slow path has put its own into `taken` already, and
            # an edge in `taken` but not in `adjacency` would be free again for the next piece)
            taken.add((p, q) if p < q else (q, p))
            adjacency.setdefault(p, set()).add(q)
            adjacency.setdefault(q, set()).add(p)
    return tris


# ------------------------------------------------------------------ batched fast path

#: Edge keys of the batched registry: min(i, j) * ID_SPAN + max(i, j) for vertex ids below it.
ID_SPAN = np.int64(1) << np.int64(31)


@njit(inline="always")
def _edge_key(a, b):
    return (a * ID_SPAN + b) if a < b else (b * ID_SPAN + a)


@njit
def new_edge_registry(keys, room=0):
    """A registry of undirected edges (see `clip_pieces`) holding the given keys (>= 0), with
    room for `room` more: an open-addressing hash set in an int64 array (-1 empty) whose size
    is a power of two at least twice what it will hold. numba's typed dict took a tenth of a
    millisecond to fill with a cut's few hundred edges."""
    size = 16
    while size < 2 * (len(keys) + room):
        size *= 2
    table = np.full(size, -1, dtype=np.int64)
    for k in keys:
        _register(table, k)
    return table


@njit
def side_registry(rows, starts, row_id, room):
    """new_edge_registry holding every side of the pieces (piece k's polygon is
    rows[starts[k]:starts[k + 1]], as rows whose vertex ids row_id gives), with room for
    `room` more keys."""
    table = new_edge_registry(np.zeros(0, dtype=np.int64), len(rows) + room)
    for k in range(len(starts) - 1):
        lo, hi = starts[k], starts[k + 1]
        for i in range(lo, hi):
            j = i + 1 if i + 1 < hi else lo
            _register(table, _edge_key(row_id[rows[i]], row_id[rows[j]]))
    return table


@leaf(inlined=True)
def _slot(table, key):
    """The slot of `key` in the registry, or of the empty entry where it would go."""
    mask = len(table) - 1
    h = (key ^ (key >> 29)) * 0x5DEECE66D
    i = (h ^ (h >> 32)) & mask
    while table[i] != -1 and table[i] != key:
        i = (i + 1) & mask
    return i


@leaf(inlined=True)
def _registered(table, key):
    return table[_slot(table, key)] == key


@leaf(inlined=True)
def _register(table, key):
    table[_slot(table, key)] = key


@njit
def _clip_one(P, DE, DT, scale, poly, row_id, taken, out, m0):
    """`ear_clip` for one piece, compiled, on plane rows: a diagonal is refused when `taken`
    (keys of the rows' vertex ids, `_edge_key`) holds it, and the new ones are added. Clips
    `poly` (rows, consumed in place) and writes the triangles (rows) into out from row m0.
    Returns (their number, 0) when done, or (their number, n) when no ear is left: then
    poly[:n] is what remains (n > 3) and its diagonals stay registered, as in `ear_clip`."""
    return _clip_in(P, DE, DT, scale, poly, len(poly), row_id, taken, out, m0)


@leaf
def _clip_in(P, DE, DT, scale, poly, n, row_id, taken, out, m0):
    """`_clip_one` on poly[:n]: a leaf, for `clip_pieces`' loop over the pieces (a call of the
    njit function cost two atomic reference counts for each of its seven arrays)."""
    m = m0
    while n > 3:
        best = -1
        for strict in range(2):
            for i in range(n):
                a = poly[(i - 1) % n]
                b = poly[i]
                c = poly[(i + 1) % n]
                if a == c or _registered(taken, _edge_key(row_id[a], row_id[c])):
                    continue
                turn = _orient_rows(P, DE, DT, scale, a, b, c)
                if turn < 0 or (strict == 0 and turn == 0):
                    continue
                ok = True
                if turn > 0:
                    for j in range(n):
                        v = poly[j]
                        if v == a or v == b or v == c:
                            continue
                        if (_orient_rows(P, DE, DT, scale, a, b, v) >= 0
                                and _orient_rows(P, DE, DT, scale, b, c, v) >= 0
                                and _orient_rows(P, DE, DT, scale, c, a, v) >= 0):
                            ok = False
                            break
                if ok:
                    best = i
                    break
            if best >= 0:
                break
        if best < 0:
            return m - m0, n
        a = poly[(best - 1) % n]
        b = poly[best]
        c = poly[(best + 1) % n]
        _register(taken, _edge_key(row_id[a], row_id[c]))
        out[m, 0] = a
        out[m, 1] = b
        out[m, 2] = c
        m += 1
        for k in range(best, n - 1):
            poly[k] = poly[k + 1]
        n -= 1
    out[m, 0] = poly[0]
    out[m, 1] = poly[1]
    out[m, 2] = poly[2]
    return m + 1 - m0, 0


@leaf
def _place_mean(P, DE, DT, row_id, X, steiner, ring, r, vid, xyz):
    """Row r becomes vertex vid at the mean of the rows `ring` (position and motions, summed in
    order as numpy's mean does), and xyz its 3-D position, the mean of theirs (a Steiner
    vertex's, id N + i, is steiner[i], for N = len(X))."""
    k = len(ring)
    for d in range(2):
        sp = 0.0
        se = 0.0
        st = 0.0
        for t in range(k):
            sp += P[ring[t], d]
            se += DE[ring[t], d]
            st += DT[ring[t], d]
        P[r, d] = sp / k
        DE[r, d] = se / k
        DT[r, d] = st / k
    n = X.shape[0]
    for d in range(3):
        sx = 0.0
        for t in range(k):
            g = row_id[ring[t]]
            sx += X[g, d] if g < n else steiner[g - n, d]
        xyz[d] = sx / k
    row_id[r] = vid


@inner
def _valid_fan(P, DE, DT, scale, poly, row_id, X, steiner, r, vid, xyz):
    """Place row r (vertex vid) where a fan over `poly` is valid in the perturbed plane: the mean
    of the corners, else of the first convex corner's triangle for which it is. False if none."""
    n = len(poly)
    for c in range(-1, n):
        if c < 0:
            ring = poly
        else:
            ring = np.empty(3, dtype=np.int64)
            ring[0] = poly[(c - 1) % n]
            ring[1] = poly[c]
            ring[2] = poly[(c + 1) % n]
            if _orient_rows(P, DE, DT, scale, ring[0], ring[1], ring[2]) <= 0:
                continue
        _place_mean(P, DE, DT, row_id, X, steiner, ring, r, vid, xyz)
        valid = True
        for i in range(n):
            if _orient_rows(P, DE, DT, scale, poly[i], poly[(i + 1) % n], r) < 0:
                valid = False
                break
        if valid:
            return True
    return False


@inner
def _write_fan(poly, r, vid, row_id, taken, out, m):
    """The fan from row r (vertex vid) over `poly`, from row m of out; returns its size."""
    n = len(poly)
    for i in range(n):
        out[m + i, 0] = poly[i]
        out[m + i, 1] = poly[(i + 1) % n]
        out[m + i, 2] = r
        _register(taken, _edge_key(row_id[poly[i]], vid))
    return n


@leaf
def _limit_valid_fan(P, scale, poly, r):
    """Does no side of `poly` clearly face away from row r in the limit (`orient_limit`)?"""
    n = len(poly)
    for i in range(n):
        a = poly[i]
        b = poly[(i + 1) % n]
        ux = P[b, 0] - P[a, 0]
        uy = P[b, 1] - P[a, 1]
        wx = P[r, 0] - P[a, 0]
        wy = P[r, 1] - P[a, 1]
        det = ux * wy - uy * wx
        if det < 0.0 and -det > TIE_SLACK * scale * (abs(ux) + abs(uy) + abs(wx) + abs(wy)):
            return False
    return True


@leaf(inlined=True)
def _same_rows(P, DE, DT, u, v):
    return (P[u, 0] == P[v, 0] and P[u, 1] == P[v, 1] and DE[u, 0] == DE[v, 0] and DE[u, 1] == DE[v, 1]
            and DT[u, 0] == DT[v, 0] and DT[u, 1] == DT[v, 1])


@inner
def _free_ear_rows(P, DE, DT, scale, poly, row_id, taken):
    """`_free_ear` on plane rows."""
    n = len(poly)
    for free_only in range(2):
        for i in range(n):
            a = poly[(i - 1) % n]
            b = poly[i]
            c = poly[(i + 1) % n]
            if a == c or (free_only == 0 and _registered(taken, _edge_key(row_id[a], row_id[c]))):
                continue
            if _orient_rows(P, DE, DT, scale, a, b, c) <= 0:
                continue
            ok = True
            for j in range(n):
                v = poly[j]
                if v == a or v == b or v == c or _same_rows(P, DE, DT, v, b):
                    continue
                if (_orient_rows(P, DE, DT, scale, a, b, v) >= 0 and _orient_rows(P, DE, DT, scale, b, c, v) >= 0
                        and _orient_rows(P, DE, DT, scale, c, a, v) >= 0):
                    ok = False
                    break
            if ok:
                return i
    return -1


@inner
def _finish_piece(P, DE, DT, scale, poly, left, row_id, taken, out, m, n_rows, X, steiner, n_steiner):
    """The slow path of `ear_clip` for a piece the registry left without an ear (poly[:left]
    remains): a fan from a Steiner vertex where one is valid, or from the corners' mean when it
    is valid in the limit; else an ear that only a corner at its apex's position blocked is
    clipped, or split at a Steiner vertex inside it when the registry holds its diagonal, and
    the clipping goes on; else the fan from the corners' mean all the same.
    Returns (triangles written from row m, rows used, Steiner vertices made)."""
    count = 0
    rows_used = 0
    splits = 0
    limit = len(poly)  # the piece's corners: as many splits at most
    while left > 0:
        r = n_rows + rows_used
        vid = X.shape[0] + n_steiner
        if _valid_fan(P, DE, DT, scale, poly[:left], row_id, X, steiner, r, vid, steiner[n_steiner]):
            count += _write_fan(poly[:left], r, vid, row_id, taken, out, m + count)
            return count, rows_used + 1, n_steiner + 1
        _place_mean(P, DE, DT, row_id, X, steiner, poly[:left], r, vid, steiner[n_steiner])
        if _limit_valid_fan(P, scale, poly[:left], r):
            count += _write_fan(poly[:left], r, vid, row_id, taken, out, m + count)
            return count, rows_used + 1, n_steiner + 1
        ear = _free_ear_rows(P, DE, DT, scale, poly[:left], row_id, taken)
        if ear >= 0:
            a = poly[(ear - 1) % left]
            b = poly[ear]
            c = poly[(ear + 1) % left]
            key = _edge_key(row_id[a], row_id[c])
            if not _registered(taken, key):
                _register(taken, key)
                out[m + count, 0] = a
                out[m + count, 1] = b
                out[m + count, 2] = c
                count += 1
                for t in range(ear, left - 1):
                    poly[t] = poly[t + 1]
                left -= 1
                more, left = _clip_one(P, DE, DT, scale, poly[:left], row_id, taken, out, m + count)
                count += more
                continue
            if splits < limit:
                ring = np.empty(3, dtype=np.int64)
                ring[0] = a
                ring[1] = b
                ring[2] = c
                _place_mean(P, DE, DT, row_id, X, steiner, ring, r, vid, steiner[n_steiner])
                out[m + count, 0] = a
                out[m + count, 1] = b
                out[m + count, 2] = r
                out[m + count + 1, 0] = b
                out[m + count + 1, 1] = c
                out[m + count + 1, 2] = r
                count += 2
                for v in (a, b, c):
                    _register(taken, _edge_key(row_id[v], vid))
                poly[ear] = r
                rows_used += 1
                n_steiner += 1
                splits += 1
                more, left = _clip_one(P, DE, DT, scale, poly[:left], row_id, taken, out, m + count)
                count += more
                continue
        # row r still holds the corners' mean placed above
        count += _write_fan(poly[:left], r, vid, row_id, taken, out, m + count)
        return count, rows_used + 1, n_steiner + 1
    return count, rows_used, n_steiner


@njit(shared=True)
def clip_pieces(P, DE, DT, scales, rows, starts, row_id, taken, n_rows, X, out, owner, steiner):
    """Ear-clip all pieces in order with one edge registry; a piece the registry leaves without
    an ear is finished as `ear_clip` does (`_finish_piece`).

    P, DE, DT : (r + s, 2) rows of all the pieces' planes (the first n_rows in use; s spare
    rows for Steiner vertices, at least one per piece and one per corner);  scales : (pieces,) each piece's plane scale;
    rows : the pieces' polygons as rows, piece k at rows[starts[k]:starts[k + 1]];
    row_id : (r + pieces,) global vertex id of each row;  taken : `new_edge_registry`, updated;
    X : (N, 3) global vertex positions (Steiner vertices get ids N, N + 1, ...);
    out, owner : triangles (as rows, room for three per corner) and their piece;
    steiner : (s, 3) positions.
    Returns (triangles written, Steiner vertices made).
    """
    m = 0
    n_steiner = 0
    longest = 0
    for k in range(len(starts) - 1):
        longest = max(longest, starts[k + 1] - starts[k])
    poly = np.empty(longest, dtype=np.int64)  # each piece's polygon in turn, consumed
    for k in range(len(starts) - 1):
        size = starts[k + 1] - starts[k]
        for i in range(size):
            poly[i] = rows[starts[k] + i]
        count, left = _clip_in(P, DE, DT, scales[k], poly, size, row_id, taken, out, m)
        if left > 0:
            more, used, n_steiner = _finish_piece(P, DE, DT, scales[k], poly[:size], left, row_id, taken, out,
                                                  m + count, n_rows, X, steiner, n_steiner)
            count += more
            n_rows += used
        for t in range(m, m + count):
            owner[t] = k
        m += count
    return m, n_steiner
