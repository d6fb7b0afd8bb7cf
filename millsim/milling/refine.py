"""Stock refinement before the first cut: a stock's long edges bisected exactly, so that cuts do not
split faces that span the workpiece into slivers as long (`split_long_edges`)."""
from __future__ import annotations

import numpy as np

from millsim.geometry.mesh import Mesh

#: The stock's edges longer than this many grid cells are split before the first cut
#: (`split_long_edges`): a box stock's faces span the workpiece, and the cuts then split them
#: into slivers as long, each in every patch along it and meeting every face around it by box.
LONG_EDGE_CELLS = 4.0


def split_long_edges(mesh: Mesh, length: float, region=None) -> Mesh:
    """`mesh` with its edges longer than `length` bisected until none is (Rivara's longest-edge
    bisection: an edge is split only when it is a longest edge of both its faces, the faces
    along the path of longer neighbours first, which keeps the triangles' shapes bounded). Each
    split puts the edge's midpoint in both faces on it. The midpoint of two float64 points is
    exact when their sum is (grid-snapped coordinates: the stock's), so each face's halves
    cover it exactly, in its plane, and the solid is the same; an edge whose midpoint is not
    exact is kept whole. region: (lo, hi) or None; given, only the faces whose boxes meet it
    are split for their own edges, and a face beyond it is split only where a neighbour inside
    needs it (not along its own longest edge first): the faces no tool reaches stay large. Returns `mesh` itself when no edge is longer."""
    V, F = mesh.vertices, mesh.faces
    if len(F) == 0:
        return mesh
    t = V[F]
    inside = np.ones(len(F), dtype=bool)
    if region is not None:
        lo, hi = (np.asarray(x, dtype=np.float64) for x in region)
        inside = np.all(t.max(axis=1) >= lo, axis=1) & np.all(t.min(axis=1) <= hi, axis=1)
    if not np.any(np.sum((t - np.roll(t, -1, axis=1)) ** 2, axis=2)[inside] > length * length):
        return mesh
    points = [tuple(p) for p in V.tolist()]
    faces = [list(f) for f in F.tolist()]
    on_edge: dict = {}  # undirected edge -> the faces on it
    for f, (a, b, c) in enumerate(faces):
        for u, v in ((a, b), (b, c), (c, a)):
            on_edge.setdefault((min(u, v), max(u, v)), set()).add(f)

    def squared(edge):
        return sum((x - y) ** 2 for x, y in zip(points[edge[0]], points[edge[1]]))

    def longest(f):
        """(a longest edge of face f, its squared length); the lowest key among equals."""
        c = faces[f]
        edges = sorted((min(c[k], c[(k + 1) % 3]), max(c[k], c[(k + 1) % 3])) for k in range(3))
        return max(((e, squared(e)) for e in edges), key=lambda x: x[1])

    def split(edge, middle):
        u, v = edge
        m = len(points)
        points.append(middle)
        made = []
        for g in sorted(on_edge.pop(edge)):
            k = next(i for i in range(3) if {faces[g][i], faces[g][(i + 1) % 3]} == {u, v})
            p, q, r = faces[g][k], faces[g][(k + 1) % 3], faces[g][(k + 2) % 3]
            # g = p q r with the split edge p -> q: p m r stays g, m q r is new
            h = len(faces)
            faces[g] = [p, m, r]
            faces.append([m, q, r])
            on_edge[(min(q, r), max(q, r))].discard(g)
            on_edge[(min(q, r), max(q, r))].add(h)
            on_edge.setdefault((min(p, m), max(p, m)), set()).add(g)
            on_edge.setdefault((min(m, q), max(m, q)), set()).add(h)
            on_edge.setdefault((min(m, r), max(m, r)), set()).update((g, h))
            made.extend((g, h))
        return made

    def meets(f):
        """Does face f's box meet the region (always, without one)?"""
        return region is None or all(min(points[v][k] for v in faces[f]) <= hi[k]
                                     and max(points[v][k] for v in faces[f]) >= lo[k] for k in range(3))

    kept = set()  # edges whose midpoint is not exact
    pending = np.flatnonzero(inside).tolist()
    while pending:
        path = [pending.pop()]
        while path:
            f = path[-1]
            edge, d = longest(f)
            if d <= length * length or edge in kept:
                path.pop()
                continue
            # the longest-edge propagation path: a neighbour with a longer edge goes first
            # (a neighbour no tool reaches is split wherever its region neighbour needs it)
            longer = [g for g in on_edge[edge] if g != f and longest(g)[1] > d and meets(g)]
            if longer:
                if longest(longer[0])[0] in kept:  # that neighbour cannot be split first
                    kept.add(edge)
                    path.pop()
                else:
                    path.append(longer[0])
                continue
            middle = _exact_midpoint(points[edge[0]], points[edge[1]])
            if middle is None:
                kept.add(edge)
                path.pop()
                continue
            pending.extend(g for g in split(edge, middle) if meets(g))
    return Mesh(np.array(points, dtype=np.float64), np.array(faces, dtype=np.int64))


def _exact_midpoint(a, b):
    """(a + b) / 2 as a tuple when it is exact in float64 for every coordinate, else None."""
    out = []
    for x, y in zip(a, b):
        total = x + y
        if not np.isfinite(total) or _two_sum_error(x, y, total) != 0.0:
            return None
        half = total / 2.0
        if half + half != total or (total != 0.0 and half == 0.0):
            return None
        out.append(half)
    return tuple(out)


def _two_sum_error(a, b, s):
    """a + b - s exactly, for s = fl(a + b) (Knuth's two-sum)."""
    b_virtual = s - a
    a_virtual = s - b_virtual
    return (a - a_virtual) + (b - b_virtual)
