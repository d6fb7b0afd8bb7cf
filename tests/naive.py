"""Slow, obviously correct references for millsim's numba kernels (exact rational arithmetic)."""
from fractions import Fraction

import numpy as np


def _f(x):
    return Fraction(float(x))


def det3(u, v, w):
    return (u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0])
            + u[2] * (v[0] * w[1] - v[1] * w[0]))


def sign(x):
    return int(x > 0) - int(x < 0)


def orient3d(a, b, c, d):
    a, b, c, d = ([_f(x) for x in p] for p in (a, b, c, d))
    return sign(det3([b[i] - a[i] for i in range(3)], [c[i] - a[i] for i in range(3)],
                     [d[i] - a[i] for i in range(3)]))


def orient2d(a, b, c):
    a, b, c = ([_f(x) for x in p] for p in (a, b, c))
    return sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


# ---- symbolic perturbation: polynomials in (eps, tau, eta) with Fraction coefficients ----------

class Poly(dict):
    """{(i, j, k): coefficient} meaning sum c * eps^i tau^j eta^k."""

    def __add__(self, other):
        r = Poly(self)
        for k, v in other.items():
            r[k] = r.get(k, 0) + v
        return r

    def __neg__(self):
        return Poly({k: -v for k, v in self.items()})

    def __sub__(self, other):
        return self + (-other)

    def __mul__(self, other):
        r = Poly()
        for k1, v1 in self.items():
            for k2, v2 in other.items():
                k = (k1[0] + k2[0], k1[1] + k2[1], k1[2] + k2[2])
                r[k] = r.get(k, 0) + v1 * v2
        return r


def _perturbed(p, in_b, centre, s):
    """Coordinates of p' = p + eps*s*(p - centre) + tau*(1, eta, eta^2) as polynomials."""
    p = [_f(x) for x in p]
    c = [_f(x) for x in centre]
    out = []
    for axis in range(3):
        q = Poly({(0, 0, 0): p[axis]})
        if in_b:
            q = q + Poly({(1, 0, 0): s * (p[axis] - c[axis])}) + Poly({(0, 1, axis): Fraction(1)})
        out.append(q)
    return out


def orient3d_sos(p0, p1, p2, p3, nb, centre, s):
    """Reference for predicates.orient3d_sos: the sign of the first non-zero coefficient in the
    order 1, eps, tau (tau by eta^0, eta^1, eta^2); 0 if all of those vanish."""
    flags = [False, False, True, True] if nb == 2 else ([False] * 3 + [True] if nb == 1 else [True] * 3 + [False])
    pts = [_perturbed(p, fl, centre, s) for p, fl in zip((p0, p1, p2, p3), flags)]
    u = [pts[1][i] - pts[0][i] for i in range(3)]
    v = [pts[2][i] - pts[0][i] for i in range(3)]
    w = [pts[3][i] - pts[0][i] for i in range(3)]
    d = det3(u, v, w)
    for key in [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 1, 1), (0, 1, 2)]:
        c = d.get(key, 0)
        if c != 0:
            return sign(c)
    return 0


def mesh_volume(vertices, faces):
    """Exact signed volume of a closed mesh (Fraction)."""
    v = [[_f(x) for x in p] for p in np.asarray(vertices)]
    total = Fraction(0)
    for a, b, c in np.asarray(faces):
        total += det3(v[a], v[b], v[c])
    return total / 6


# ---- triangle pairs, boxes and mesh topology: references for millsim.geometry.check / spatial ---

def _vec(p):
    return [_f(x) for x in p]


def _sub(a, b):
    return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def triangle_is_degenerate(tri):
    """The three corners (3, 3) are collinear (or coincide), exactly."""
    a, b, c = (_vec(p) for p in tri)
    return _cross(_sub(b, a), _sub(c, a)) == [0, 0, 0]


def _clip(polygon, normal, offset):
    """Sutherland-Hodgman: the part of a convex polygon (list of points) with normal . x <= offset
    (closed). Degenerate polygons (segments, points, repeated points) are fine."""
    out = []
    for k, p in enumerate(polygon):
        q = polygon[(k + 1) % len(polygon)]
        dp = _dot(normal, p) - offset
        dq = _dot(normal, q) - offset
        if dp <= 0:
            out.append(p)
        if (dp < 0 < dq) or (dq < 0 < dp):
            t = dp / (dp - dq)
            out.append([p[i] + t * (q[i] - p[i]) for i in range(3)])
    return out


def triangle_intersection(p, q):
    """Corners of the convex set P ∩ Q (closed triangles, Q not degenerate): P clipped by the
    plane of Q and the three half-spaces bounded by Q's edges. Empty list: no contact."""
    P = [_vec(x) for x in p]
    Q = [_vec(x) for x in q]
    normal = _cross(_sub(Q[1], Q[0]), _sub(Q[2], Q[0]))
    poly = _clip(P, normal, _dot(normal, Q[0]))
    poly = _clip(poly, [-x for x in normal], -_dot(normal, Q[0]))
    for k in range(3):
        a, b = Q[k], Q[(k + 1) % 3]
        inward = _cross(normal, _sub(b, a))
        poly = _clip(poly, [-x for x in inward], -_dot(inward, a))
        if not poly:
            return []
    return poly


def _on_segment(x, a, b):
    ab = _sub(b, a)
    ax = _sub(x, a)
    return _cross(ax, ab) == [0, 0, 0] and 0 <= _dot(ax, ab) <= _dot(ab, ab)


def triangles_improper(p, q):
    """Reference for check's pair test: closed triangles p, q ((3, 3) each, neither degenerate)
    intersect improperly. S = corner positions common to both, A = conv(S): improper when |S| = 3
    or when P ∩ Q has a point outside A (computed explicitly, then compared)."""
    P = [_vec(x) for x in p]
    Q = [_vec(x) for x in q]
    common = [x for x in P if x in Q]
    if len(common) == 3:
        return True
    corners = triangle_intersection(p, q)
    if not corners:
        return False
    if len(common) == 0:
        return True
    if len(common) == 1:
        return any(x != common[0] for x in corners)
    return any(not _on_segment(x, common[0], common[1]) for x in corners)


def self_intersecting_pairs(vertices, faces):
    """All face pairs (i < j) of a small mesh that intersect improperly, degenerate faces skipped."""
    tri = np.asarray(vertices)[np.asarray(faces)]
    good = [not triangle_is_degenerate(t) for t in tri]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    apart = np.any((lo[:, None] > hi[None, :]) | (lo[None, :] > hi[:, None]), axis=2)  # cannot meet
    return [(i, j) for i in range(len(tri)) for j in range(i + 1, len(tri))
            if good[i] and good[j] and not apart[i, j] and triangles_improper(tri[i], tri[j])]


def box_pairs(lo, hi, lo_b=None, hi_b=None):
    """Brute force over all pairs: closed boxes that overlap, as a set of (i, j); i < j within one
    set, (i in A, j in B) between two."""
    lo, hi = np.asarray(lo), np.asarray(hi)
    within = lo_b is None
    lo_b, hi_b = (lo, hi) if within else (np.asarray(lo_b), np.asarray(hi_b))
    overlap = np.all((lo[:, None, :] <= hi_b[None, :, :]) & (lo_b[None, :, :] <= hi[:, None, :]), axis=2)
    if within:
        overlap = np.triu(overlap, 1)
    return {(int(i), int(j)) for i, j in zip(*np.nonzero(overlap))}


def box_partners(lo, hi, i, lo_b=None, hi_b=None):
    """Brute force for one box i of A: the boxes j of B (of A itself, j != i, when lo_b is None)
    whose closed boxes overlap box i, as a set."""
    lo, hi = np.asarray(lo), np.asarray(hi)
    within = lo_b is None
    lo_b, hi_b = (lo, hi) if within else (np.asarray(lo_b), np.asarray(hi_b))
    meets = np.all((lo[i] <= hi_b) & (lo_b <= hi[i]), axis=1)
    if within:
        meets[i] = False
    return set(np.flatnonzero(meets).tolist())


def leaf_pairs(lo, hi, ids_a, lo_b, hi_b, ids_b, cell_lo, cell_hi, root_hi, ordered):
    """Brute force of one octree leaf: the pairs (a in ids_a, b in ids_b) whose closed boxes
    overlap and whose overlap's lower corner the cell owns (it lies in [cell_lo, cell_hi), closed
    on the axes where cell_hi is the root's upper face); `ordered`: only those with a < b. A set."""
    a, b = np.asarray(ids_a, dtype=np.int64), np.asarray(ids_b, dtype=np.int64)
    la, ha = np.asarray(lo)[a][:, None, :], np.asarray(hi)[a][:, None, :]
    lb, hb = np.asarray(lo_b)[b][None, :, :], np.asarray(hi_b)[b][None, :, :]
    overlap = np.all((la <= hb) & (lb <= ha), axis=2)
    corner = np.maximum(la, lb)
    cell_lo, cell_hi, root_hi = (np.asarray(x, dtype=float) for x in (cell_lo, cell_hi, root_hi))
    owned = np.all((corner >= cell_lo) & ((corner < cell_hi) | (cell_hi == root_hi)), axis=2)
    keep = overlap & owned
    if ordered:
        keep &= a[:, None] < b[None, :]
    return {(int(a[i]), int(b[j])) for i, j in zip(*np.nonzero(keep))}


def leaf_axis_overlaps(lo, hi, ids_a, lo_b, hi_b, ids_b, cell_lo, cell_hi):
    """Per axis, the pairs (a in ids_a, b in ids_b, a == b included) whose boxes, cut to the
    cell, overlap on that axis alone (None where the cell has no extent): a leaf's sweep along
    the axis tests about these."""
    counts = []
    for k in range(3):
        if not cell_hi[k] > cell_lo[k]:
            counts.append(None)
            continue
        a0 = np.maximum(np.asarray(lo)[ids_a, k], cell_lo[k])
        a1 = np.minimum(np.asarray(hi)[ids_a, k], cell_hi[k])
        b0 = np.maximum(np.asarray(lo_b)[ids_b, k], cell_lo[k])
        b1 = np.minimum(np.asarray(hi_b)[ids_b, k], cell_hi[k])
        counts.append(int(np.sum((a0[:, None] <= b1[None, :]) & (b0[None, :] <= a1[:, None]))))
    return counts


def straddles(lo, hi, ids, mid, split):
    """Per axis k that is split, the boxes of ids across mid[k] (starting at or below it and
    ending at or above it); 0 on the others."""
    return [sum(1 for i in ids if lo[i][k] <= mid[k] <= hi[i][k]) if split[k] else 0 for k in range(3)]


def mesh_topology(faces):
    """Reference for check's topology: dict of boundary_edges, nonmanifold_edges, closed,
    oriented (no directed edge twice), components (faces joined by shared edges), genus
    (sum over components of (2 - chi) / 2) and nonmanifold_vertices (more than one fan)."""
    faces = [tuple(int(v) for v in f) for f in np.asarray(faces).reshape(-1, 3)]
    directed = {}
    undirected = {}
    for fi, f in enumerate(faces):
        for k in range(3):
            a, b = f[k], f[(k + 1) % 3]
            directed.setdefault((a, b), []).append(fi)
            undirected.setdefault(frozenset((a, b)) if a != b else frozenset((a,)), []).append((fi, a, b))
    parent = list(range(len(faces)))

    def find(x, parent=parent):
        while parent[x] != x:
            x = parent[x]
        return x

    for uses in undirected.values():
        for fi, _, _ in uses[1:]:
            parent[find(fi)] = find(uses[0][0])
    roots = {find(f) for f in range(len(faces))}
    vertex_components = {(find(fi), v) for fi, f in enumerate(faces) for v in f}
    chi = len(vertex_components) - len(undirected) + len(faces)
    # fans: corners (face, vertex) joined across edges used once each way by exactly two faces
    corner_parent = {(fi, k): (fi, k) for fi in range(len(faces)) for k in range(3)}

    def cfind(x):
        while corner_parent[x] != x:
            x = corner_parent[x]
        return x

    def corner(fi, v):
        return (fi, faces[fi].index(v))

    for uses in undirected.values():
        if len(uses) == 2 and (uses[0][1], uses[0][2]) == (uses[1][2], uses[1][1]):
            (f1, a, b), (f2, _, _) = uses
            for v in (a, b):
                corner_parent[cfind(corner(f1, v))] = cfind(corner(f2, v))
    fans = {}
    for fi, f in enumerate(faces):
        for k in range(3):
            fans.setdefault(f[k], set()).add(cfind((fi, k)))
    counts = [len(u) for u in undirected.values()]
    return dict(
        boundary_edges=sum(c == 1 for c in counts),
        nonmanifold_edges=sum(c > 2 for c in counts),
        closed=all(c == 2 for c in counts),
        oriented=all(len(u) == 1 for u in directed.values()),
        components=len(roots),
        genus=(2 * len(roots) - chi) // 2,
        nonmanifold_vertices=sum(len(s) > 1 for s in fans.values()),
    )
