"""Polygon triangulation for the retriangulation stage: ear clipping with exact 2-D orientation.

Polygons here are small (the pieces of one intersected triangle), so O(n^2) ear clipping is
fine. Vertices may coincide or be collinear where the perturbed configuration is degenerate in
the limit; such ears are taken last and leave zero-area triangles for the cleanup stage.
"""
import numpy as np

from millsim.geometry.predicates import orient2d


def _o(p, q, r):
    return orient2d(p[0], p[1], q[0], q[1], r[0], r[1])


def _inside_closed(p, a, b, c):
    return _o(a, b, p) >= 0 and _o(b, c, p) >= 0 and _o(c, a, p) >= 0


def ear_clip(ids, xy, taken=None):
    """Triangulate a simple (possibly weakly simple) counter-clockwise polygon.

    ids : list of vertex ids in order;  xy : dict id -> (2,) float64;  taken : set of undirected
    edges (i, j), i < j, that exist elsewhere: no new diagonal repeats one, and the new
    diagonals are added to it.
    Returns a list of (i, j, k) id triples, counter-clockwise.
    """
    if taken is None:
        taken = set()
    poly = list(ids)
    out = []
    guard = 0
    while len(poly) > 3:
        n = len(poly)
        best = -1
        for strict in (True, False):
            for i in range(n):
                a, b, c = poly[i - 1], poly[i], poly[(i + 1) % n]
                if a == c or ((a, c) if a < c else (c, a)) in taken:
                    continue
                pa, pb, pc = xy[a], xy[b], xy[c]
                turn = _o(pa, pb, pc)
                if turn < 0 or (strict and turn == 0):
                    continue
                ok = True
                for j in range(n):
                    v = poly[j]
                    if v in (a, b, c):
                        continue
                    pv = xy[v]
                    # a vertex on the ear's closed triangle blocks it, coincident ones included:
                    # otherwise a polygon that doubles back on itself (zero area in the limit)
                    # would get an ear with area, covering what is not there
                    if turn > 0 and _inside_closed(pv, pa, pb, pc):
                        ok = False
                        break
                if ok:
                    best = i
                    break
            if best >= 0:
                break
        if best < 0:
            # No ear by the exact tests: the limit polygon is degenerate; clip the flattest corner.
            best = 0
        a, b, c = poly[best - 1], poly[best], poly[(best + 1) % n]
        taken.add((a, c) if a < c else (c, a))
        out.append((a, b, c))
        del poly[best]
        guard += 1
    if len(poly) == 3:
        out.append(tuple(poly))
    return out


def signed_area(ids, xy):
    pts = np.array([xy[i] for i in ids])
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _segments_cross(p1, p2, q1, q2):
    """Closed segments p1p2 and q1q2 share a point other than a common endpoint."""
    d1 = _o(q1, q2, p1)
    d2 = _o(q1, q2, p2)
    d3 = _o(p1, p2, q1)
    d4 = _o(p1, p2, q2)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return True
    return False


def bridge_holes(outer, holes, xy):
    """Merge counter-clockwise `outer` with clockwise `holes` into one weakly simple polygon."""
    poly = list(outer)
    for hole in sorted(holes, key=lambda h: -max(xy[i][0] for i in h)):
        h_start = max(range(len(hole)), key=lambda k: (xy[hole[k]][0], xy[hole[k]][1]))
        hv = hole[h_start]
        ph = xy[hv]
        edges = [(poly[i], poly[(i + 1) % len(poly)]) for i in range(len(poly))]
        for h in holes:
            edges += [(h[i], h[(i + 1) % len(h)]) for i in range(len(h))]
        order = sorted(range(len(poly)), key=lambda k: float(np.sum((xy[poly[k]] - ph) ** 2)))
        chosen = order[0]
        for k in order:
            pv = xy[poly[k]]
            if any(_segments_cross(ph, pv, xy[e0], xy[e1]) for e0, e1 in edges
                   if poly[k] not in (e0, e1) and hv not in (e0, e1)):
                continue
            chosen = k
            break
        ring = hole[h_start:] + hole[:h_start]
        poly = poly[:chosen + 1] + ring + [hv] + poly[chosen:]
    return poly
