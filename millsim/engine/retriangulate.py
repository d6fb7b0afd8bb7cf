"""Stage 4: split every intersected triangle along the intersection curves and triangulate it.

The curves on a face form a planar graph whose structure is known without geometry (general
position after perturbation): a crossing on one of the face's edges meets exactly one curve
segment on this face, a crossing inside the face (an edge of the other mesh) exactly two. So the
face's pieces are traced combinatorially: walk the boundary counter-clockwise, turn into a curve
at each edge crossing, follow it to its other end and go on along the boundary. Closed curves
that touch no edge become pieces of their own and holes of the piece around them. Each piece is
then ear-clipped in the projection that drops the face normal's largest axis.
"""
from collections import defaultdict

import numpy as np

from millsim import arrays
from millsim.compile.jit import leaf, njit
from millsim.engine.order import order_on_edge
from millsim.engine.triangulate import (
    PerturbedPlane,
    bridge_holes,
    clip_pieces,
    ear_clip_fast,
    side_registry,
)
from millsim.errors import BooleanError
from millsim.geometry.spatial import lower_bound, stable_order


class Sequences:
    """The ordered crossings of every crossed edge of one mesh, flat: sorted edge keys (E,), and
    the crossings of keys[e] in order from its low end, items[start[e]:start[e + 1]] (indices
    into the crossings). get(key) gives an edge's list, as the dict it replaces did."""

    def __init__(self, keys, start, items):
        self.keys, self.start, self.items = keys, start, items

    def get(self, key, default=None):
        e = int(np.searchsorted(self.keys, key))
        if e == len(self.keys) or self.keys[e] != key:
            return default
        return self.items[self.start[e]:self.start[e + 1]].tolist()


def edge_sequences(side, et, vertices, faces_other, vertices_other, cr, cross_base, centre, s):
    """For every edge of mesh `side` (0 = A, 1 = B) that has crossings, the ordered global ids
    of its crossing vertices from edges[e, 0] to edges[e, 1], and the first / last crossing.

    Returns a Sequences (edge key -> crossing ids, indices into cr, in order).
    """
    # this side's crossings by edge (a stable sort), then by parameter within each edge: the
    # order of numpy's lexsort((t, edge)), `edge_groups_reference`
    order, bounds, unsettled, keys = _side_groups(cr.kind, np.int8(side), cr.edge, cr.t, cr.t_err)
    if len(order) == 0:
        return Sequences(np.zeros(0, dtype=np.int64), np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64))
    items = order.copy()
    for g in unsettled.tolist():
        a, b = int(bounds[g]), int(bounds[g + 1])
        ids = order[a:b].tolist()
        e = int(cr.edge[order[a]])
        lo, hi = et.ends(e)
        tris = [vertices_other[faces_other[cr.face[c]]] for c in ids]
        try:
            items[a:b] = order_on_edge(ids, [cr.t[c] for c in ids], [cr.t_err[c] for c in ids], vertices[lo],
                                       vertices[hi], tris, side == 1, centre, s)
        except ValueError as exc:
            raise BooleanError(f"cannot order crossings on edge {e}: {exc}") from exc
    return Sequences(keys, bounds, items)


@njit(shared=True)
def _side_groups(kind, side, edge, t, t_err):
    """`_edge_groups` of the crossings of one side (kind == side), sorted by edge stably first
    (as np.argsort(kind="stable") does); also each group's edge key."""
    mine = np.flatnonzero(kind == side)
    keys = np.empty(len(mine), dtype=np.int64)
    for i in range(len(mine)):
        keys[i] = edge[mine[i]]
    by_edge = stable_order(keys)
    order = np.empty(len(mine), dtype=np.int64)
    for i in range(len(mine)):
        order[i] = mine[by_edge[i]]
    order, bounds, unsettled = _edge_groups(order, edge, t, t_err)
    group_keys = np.empty(len(bounds) - 1, dtype=np.int64)
    for g in range(len(bounds) - 1):
        group_keys[g] = edge[order[bounds[g]]]
    return order, bounds, unsettled, group_keys


@njit
def _edge_groups(order, edge, t, t_err):
    """The crossings `order` (sorted by edge, stably) sorted in place by parameter within each
    edge (an insertion sort, stable), the groups' bounds (group g is order[bounds[g]:bounds[g +
    1]]), and the groups whose float parameters do not settle their order (consecutive error
    intervals apart, every error bound finite; a group of one is settled)."""
    n = len(order)
    bounds = np.empty(n + 1, dtype=np.int64)
    n_groups = 0
    for i in range(n):
        if i == 0 or edge[order[i]] != edge[order[i - 1]]:
            bounds[n_groups] = i
            n_groups += 1
    bounds[n_groups] = n
    bounds = bounds[:n_groups + 1]
    unsettled = np.empty(n_groups, dtype=np.int64)
    n_unsettled = 0
    for g in range(n_groups):
        a, b = bounds[g], bounds[g + 1]
        for i in range(a + 1, b):  # stable: only a strictly smaller parameter moves left
            c = order[i]
            j = i - 1
            while j >= a and t[c] < t[order[j]]:
                order[j + 1] = order[j]
                j -= 1
            order[j + 1] = c
        if b - a == 1:
            continue
        ok = True
        for i in range(a, b):
            if not np.isfinite(t_err[order[i]]):
                ok = False
            elif i + 1 < b and not (t[order[i + 1]] - t_err[order[i + 1]] > t[order[i]] + t_err[order[i]]):
                ok = False
        if not ok:
            unsettled[n_unsettled] = g
            n_unsettled += 1
    return order, bounds, unsettled[:n_unsettled].copy()


def edge_groups_reference(mine, edge, t, t_err):
    """_edge_groups' result from numpy sorts (its reference), given the crossings `mine`."""
    order = mine[np.lexsort((t[mine], edge[mine]))].astype(np.int64)
    edges = edge[order]
    starts = np.concatenate([[0], np.flatnonzero(np.diff(edges)) + 1]).astype(np.int64)
    bounds = np.concatenate([starts, [len(order)]]).astype(np.int64)
    tt = t[order]
    err = t_err[order]
    finite = np.isfinite(err)
    ok = np.concatenate([(tt[1:] - err[1:]) > (tt[:-1] + err[:-1]), [True]]) & finite
    last = bounds[1:] - 1
    ok[last] = finite[last]
    settled = np.logical_and.reduceat(ok, starts) | (np.diff(bounds) == 1)
    return order, bounds, np.flatnonzero(~settled)


def _projections(point_xyz, faces, hit, vbase):
    """Per face (in the order of `hit`): the axis its normal's largest component is on, whether
    that component is negative (the 2-D projection is then mirrored to stay counter-clockwise)
    and the largest coordinate magnitude of its corners."""
    tri = point_xyz[faces[hit] + vbase] if len(hit) else np.zeros((0, 3, 3))
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axes = np.argmax(np.abs(normals), axis=1)
    flips = normals[np.arange(len(hit)), axes] < 0
    scales = np.abs(tri).max(axis=(1, 2)) if len(hit) else np.zeros(0)
    return axes, flips, scales


@njit
def _face_planes(point_xyz, d_eps, d_tau, faces, hit, vbase, row_gid, plane_start):
    """_projections of the faces `hit`, and every face's rows (row_gid[plane_start[i]:
    plane_start[i + 1]] for face i) projected on its two kept axes: positions P and motions
    DE, DT, (r, 2) each."""
    k = len(hit)
    axes = np.empty(k, dtype=np.int64)
    flips = np.empty(k, dtype=np.bool_)
    scales = np.empty(k)
    rows = len(row_gid)
    P = np.empty((rows, 2))
    DE = np.empty((rows, 2))
    DT = np.empty((rows, 2))
    for i in range(k):
        a, b, c = faces[hit[i], 0] + vbase, faces[hit[i], 1] + vbase, faces[hit[i], 2] + vbase
        ux, uy, uz = point_xyz[b, 0] - point_xyz[a, 0], point_xyz[b, 1] - point_xyz[a, 1], point_xyz[b, 2] - point_xyz[a, 2]
        wx, wy, wz = point_xyz[c, 0] - point_xyz[a, 0], point_xyz[c, 1] - point_xyz[a, 1], point_xyz[c, 2] - point_xyz[a, 2]
        n0 = uy * wz - uz * wy
        n1 = uz * wx - ux * wz
        n2 = ux * wy - uy * wx
        axis = 0
        big = abs(n0)
        if abs(n1) > big:
            axis = 1
            big = abs(n1)
        if abs(n2) > big:
            axis = 2
        comp = n0 if axis == 0 else (n1 if axis == 1 else n2)
        axes[i] = axis
        flips[i] = comp < 0
        top = 0.0
        for v in (a, b, c):
            for d in range(3):
                top = max(top, abs(point_xyz[v, d]))
        scales[i] = top
        c0 = (axis + 2) % 3 if comp < 0 else (axis + 1) % 3
        c1 = (axis + 1) % 3 if comp < 0 else (axis + 2) % 3
        for r in range(plane_start[i], plane_start[i + 1]):
            g = row_gid[r]
            P[r, 0], P[r, 1] = point_xyz[g, c0], point_xyz[g, c1]
            DE[r, 0], DE[r, 1] = d_eps[g, c0], d_eps[g, c1]
            DT[r, 0], DT[r, 1] = d_tau[g, c0], d_tau[g, c1]
    return axes, flips, scales, P, DE, DT


def _kept_axes(axis, flip):
    """The two coordinates a face keeps in its counter-clockwise projection."""
    return [(axis + 2) % 3, (axis + 1) % 3] if flip else [(axis + 1) % 3, (axis + 2) % 3]


def subdivide_reference(side, vertices, faces, et, vbase, cr, cross_base, seqs, point_xyz, motion):
    """Triangles replacing the intersected faces of one mesh, face by face in Python (the
    reference of `subdivide`, and its path for faces with closed curves).

    side : 0 for A, 1 for B;  vbase : global id of this mesh's vertex 0;  cross_base : global id
    of crossing 0;  seqs : from edge_sequences;  point_xyz : (N, 3) global vertex positions;
    motion : ((N, 3), (N, 3)) their first-order motion under the perturbation (eps, tau).
    Returns (faces_hit (h,) int64 sorted, pieces: list of (polygon ids, plane, face) with the
    faces in the order of their first curve segment, curve_edges set of (i, j)).
    """
    seg_face = cr.seg_fa if side == 0 else cr.seg_fb
    segs_of = defaultdict(list)
    for k in range(len(seg_face)):
        segs_of[int(seg_face[k])].append(k)
    hit_list = np.array(sorted(segs_of), dtype=np.int64)
    axes, flips, scales = _projections(point_xyz, faces, hit_list, vbase)
    projection = {int(f): (int(a), bool(fl), float(sc)) for f, a, fl, sc in zip(hit_list, axes, flips, scales)}
    all_pieces = []
    for f, seg_ids in segs_of.items():
        all_pieces.extend(_face_pieces(side, f, faces[f].tolist(), seg_ids, et, vbase, cr, cross_base, seqs,
                                       point_xyz, motion, projection[f]))
    return hit_list, all_pieces, _curve_edges(cr.seg, cross_base)


def _curve_ends(seg, cross_base):
    """(s, 2) int64 the curve segments' global ids, each row ascending."""
    return np.sort(np.asarray(seg, dtype=np.int64).reshape(-1, 2) + cross_base, axis=1)


def _curve_edges(seg, cross_base):
    """The curve segments as a set of (i, j), i < j, global ids."""
    return set(map(tuple, _curve_ends(seg, cross_base).tolist()))


def flat_sequences(seqs):
    """edge_sequences' Sequences as arrays: sorted edge keys (E,) and each edge's crossings
    items[start[e]:start[e + 1]] in order."""
    return seqs.keys, seqs.start, seqs.items


def _face_pieces(side, f, row, seg_ids, et, vbase, cr, cross_base, seqs, point_xyz, motion, projection):
    """The pieces of face f (corner ids `row`) cut by the curve segments `seg_ids`: a list of
    (polygon ids, PerturbedPlane, f)."""
    n_keys = int(et.n)
    seg_ends = cr.seg
    corners = [vbase + x for x in row]
    # boundary cycle: corner i, then the crossings on edge i in the direction corner i -> i+1
    boundary = []
    for i in range(3):
        boundary.append(corners[i])
        u, w = row[i], row[(i + 1) % 3]
        lo, hi = (u, w) if u < w else (w, u)
        seq = seqs.get(lo * n_keys + hi)  # the edge's key (topology.EdgeKeys)
        if seq:
            boundary.extend(cross_base + c for c in (seq if lo == u else seq[::-1]))
    nbrs = defaultdict(list)
    for k in seg_ids:
        p, q = cross_base + int(seg_ends[k][0]), cross_base + int(seg_ends[k][1])
        nbrs[p].append(q)
        nbrs[q].append(p)
    on_boundary = set(boundary[i] for i in range(len(boundary)) if boundary[i] not in corners)
    for p, nb in nbrs.items():
        want = 1 if p in on_boundary else 2
        if len(nb) != want:
            raise BooleanError(f"face {f} of {'AB'[side]}: curve point with {len(nb)} segments (want {want})")
    for p in on_boundary:
        if p not in nbrs:
            raise BooleanError(f"face {f} of {'AB'[side]}: edge crossing without a segment")
    pos = {v: i for i, v in enumerate(boundary)}
    n_b = len(boundary)

    def follow(start):
        """The curve from boundary point `start` to its other boundary end."""
        path = [start]
        prev, cur = None, start
        while True:
            nxt = nbrs[cur][0] if nbrs[cur][0] != prev else (nbrs[cur][1] if len(nbrs[cur]) > 1 else None)
            if nxt is None:
                raise BooleanError(f"face {f} of {'AB'[side]}: open curve")
            path.append(nxt)
            if nxt in on_boundary:
                return path
            prev, cur = cur, nxt
            if len(path) > 4 * len(nbrs) + 4:
                raise BooleanError(f"face {f} of {'AB'[side]}: curve does not end on the boundary")

    pieces = []
    used = [False] * n_b
    visited_curve = set()
    for start in range(n_b):
        if used[start]:
            continue
        poly = []
        k = start
        while True:
            used[k] = True
            poly.append(boundary[k])
            nxt = boundary[(k + 1) % n_b]
            if nxt in on_boundary:
                path = follow(nxt)
                visited_curve.update(path)
                poly.extend(path[:-1])
                k = pos[path[-1]]
            else:
                k = (k + 1) % n_b
            if k == start:
                break
            if used[k]:
                raise BooleanError(f"face {f} of {'AB'[side]}: pieces do not close")
        pieces.append(poly)
    # closed curves inside the face
    loops = []
    for p in nbrs:
        if p in visited_curve or p in on_boundary:
            continue
        loop = [p]
        visited_curve.add(p)
        prev, cur = None, p
        while True:
            nxt = nbrs[cur][0] if nbrs[cur][0] != prev else nbrs[cur][1]
            if nxt == p:
                break
            loop.append(nxt)
            visited_curve.add(nxt)
            prev, cur = cur, nxt
        loops.append(loop)
    # projection of the face to 2-D, counter-clockwise
    axis, flip, scale = projection
    keep = _kept_axes(axis, flip)
    ids_here = np.array(sorted(set(corners) | set(nbrs)), dtype=np.int64)
    plane = PerturbedPlane(ids_here, point_xyz[ids_here][:, keep], motion[0][ids_here][:, keep],
                           motion[1][ids_here][:, keep], scale)
    holes_of = defaultdict(list)
    if loops:
        n_open = len(pieces)
        for loop in loops:
            if plane.orientation(loop) < 0:
                loop = loop[::-1]
            pieces.append(loop)
        # each loop, reversed, is a hole of the innermost piece that contains it; loops are
        # placed from the largest down, each into a piece already placed, so that the
        # containment is a forest rooted at the pieces that touch the face's boundary
        loop_ids = list(range(n_open, len(pieces)))
        if len(loop_ids) > 1:  # (one loop, the common case, needs no areas)
            loop_ids.sort(key=lambda li: -abs(_area(plane, pieces[li])))
        placed = list(range(n_open))
        for li in loop_ids:
            loop = pieces[li]
            others = placed
            best = None
            if len(others) == 1:
                best = others[0]
            else:
                for probe in loop:
                    holders = [pi for pi in others if plane.inside_polygon(probe, pieces[pi])]
                    if holders:
                        best = holders[0]
                        for pi in holders[1:]:
                            if plane.inside_polygon(pieces[pi][0], pieces[best]):
                                best = pi
                        break
            if best is None:
                # the loop shrinks to a point on a piece boundary in the limit and the
                # first-order motion does not separate it: take the nearest piece
                best = min(others, key=lambda pi: plane.distance_to_polygon(loop, pieces[pi]))
            placed.append(li)
            holes_of[best].append(loop[::-1])
    return [(bridge_holes(pc, holes_of[pi], plane) if holes_of[pi] else pc, plane, f)
            for pi, pc in enumerate(pieces)]


class Pieces:
    """The pieces of one mesh's intersected faces, as flat arrays (`subdivide`'s result).

    hit        : (h,) int64 the intersected faces, sorted
    faces      : (h,) int64 the same faces in the order of their first curve segment (the
                 order the pieces come in)
    row_gid    : (r,) int64 global vertex id of each plane row; face i's rows are
                 plane_start[i] .. plane_start[i + 1], sorted by id
    P, DE, DT  : (r, 2) float64 the rows' projected positions and first-order motions
    scale      : (h,) float64 per face (PerturbedPlane.scale)
    start      : (k + 1,) int64 piece j's polygon is rows[start[j]:start[j + 1]] (plane rows)
    face_of    : (k,) int64 index into `faces` of each piece
    curves     : (s, 2) int64 global ids of the curve segments' ends, each row ascending
    sequences  : flat_sequences of this mesh's crossed edges (keys, start, items)
    """

    def __init__(self, hit, faces, row_gid, plane_start, P, DE, DT, scale, start, rows, face_of, curves,
                 sequences):
        self.hit = hit
        self.faces = faces
        self.row_gid = row_gid
        self.plane_start = plane_start
        self.P, self.DE, self.DT = P, DE, DT
        self.scale = scale
        self.start = start
        self.rows = rows
        self.face_of = face_of
        self.curves = curves
        self.sequences = sequences
        self._planes = {}

    @property
    def curve_edges(self):
        """The curve segments as a set of (i, j), i < j (subdivide_reference's form)."""
        return set(map(tuple, self.curves.tolist()))

    def __len__(self):
        return len(self.face_of)

    def polygon(self, j):
        """Global vertex ids of piece j, as a list."""
        return self.row_gid[self.rows[self.start[j]:self.start[j + 1]]].tolist()

    def plane(self, i):
        """The PerturbedPlane of face index i (made once; the slow path adds Steiner vertices)."""
        plane = self._planes.get(i)
        if plane is None:
            a, b = self.plane_start[i], self.plane_start[i + 1]
            plane = PerturbedPlane(self.row_gid[a:b], self.P[a:b], self.DE[a:b], self.DT[a:b], self.scale[i])
            self._planes[i] = plane
        return plane

    def as_list(self):
        """[(polygon ids, PerturbedPlane, face)] per piece: the form of subdivide_reference."""
        return [(self.polygon(j), self.plane(int(self.face_of[j])), int(self.faces[self.face_of[j]]))
                for j in range(len(self))]


def subdivide(side, vertices, faces, et, vbase, cr, cross_base, seqs, point_xyz, motion):
    """The pieces of the intersected faces of one mesh (see subdivide_reference, whose result
    this is piece for piece), traced for all faces in one compiled pass (`_trace_faces`); a
    face with a closed curve inside it (rare: its pieces need holes) goes to the Python path.

    seqs : the crossed edges' crossing ids in order (edge_sequences). Returns a Pieces.
    """
    keys, seq_start, seq_items = sequences = flat_sequences(seqs)
    c = np.ascontiguousarray
    faces = c(faces, dtype=np.int64)
    (hit, face_list, seg_start, seg_items, status, info, row_gid, plane_start, rows, piece_start, piece_face, axes,
     flips, scales, P, DE, DT, curves, first_bad, loops) = _subdivide_kernel(
        c(cr.seg_fa if side == 0 else cr.seg_fb, dtype=np.int64), faces, np.int64(vbase), np.int64(et.n),
        c(cr.seg, dtype=np.int64).reshape(-1, 2), keys, seq_start, seq_items, np.int64(cross_base),
        np.int64(len(cr.point)), point_xyz, motion[0], motion[1])
    if first_bad >= 0:
        i = int(first_bad)
        f = int(face_list[i])
        raise BooleanError(f"face {f} of {'AB'[side]}: " + _TRACE_ERRORS[int(status[i])].format(*info[i]))
    pieces = Pieces(hit, face_list, row_gid, plane_start, P, DE, DT, piece_scales(scales), piece_start, rows,
                    piece_face, curves, sequences)
    if len(loops):
        pieces = _with_loop_faces(pieces, loops, side, faces, seg_start, seg_items, et, vbase, cr, cross_base, seqs,
                                  point_xyz, motion, axes, flips, scales)
    return pieces


@njit(shared=True)
def piece_scales(scales):
    """Pieces.scale from the faces' scales (`_face_planes`): np.maximum(scales, 1e-300), so that
    no plane's tie slack is zero (a NaN stays NaN, as np.maximum keeps it)."""
    out = np.empty(len(scales))
    for i in range(len(scales)):
        v = scales[i]
        out[i] = v if (v >= 1e-300 or v != v) else 1e-300
    return out


@njit(shared=True)
def _subdivide_kernel(seg_face, faces, vbase, n_keys, seg, seq_keys, seq_start, seq_items, cross_base, n_cross,
                      point_xyz, d_eps, d_tau):
    """`subdivide`'s compiled steps in one call: the faces' segments (`_face_segments`), their
    pieces (`_trace_faces`), the faces' projections (`_face_planes`, left empty when a face
    failed to trace: the caller raises) and the curve segments' ends (`_curve_ends`); and the
    first face that failed (-1 for none) and those with a closed curve (status 1)."""
    hit, face_list, seg_start, seg_items = _face_segments(seg_face, np.int64(faces.shape[0]))
    status, info, row_gid, plane_start, rows, piece_start, piece_face = _trace_faces(
        faces, vbase, n_keys, face_list, seg_start, seg_items, seg, seq_keys, seq_start, seq_items, cross_base,
        n_cross)
    first_bad = -1
    for i in range(len(status) - 1, -1, -1):
        if status[i] >= 2:
            first_bad = i
    # (none when a face failed: its rows are not whole)
    k, r = (len(face_list), len(row_gid)) if first_bad < 0 else (0, 0)
    axes, flips, scales, P, DE, DT = _face_planes(point_xyz, d_eps, d_tau, faces, face_list[:k], vbase, row_gid[:r],
                                                  plane_start[:k + 1])
    curves = np.empty((seg.shape[0], 2), dtype=np.int64)
    for i in range(seg.shape[0]):
        a, b = seg[i, 0] + cross_base, seg[i, 1] + cross_base
        curves[i, 0] = min(a, b)
        curves[i, 1] = max(a, b)
    return (hit, face_list, seg_start, seg_items, status, info, row_gid, plane_start, rows, piece_start, piece_face,
            axes, flips, scales, P, DE, DT, curves, first_bad, np.flatnonzero(status == 1))


@njit
def _face_segments(seg_face, m):
    """The faces the segments lie on (seg_face: each segment's face, ids below m): (those faces
    ascending; the same in the order of their first segment; and, in that order, each face's
    segments ascending, as starts (faces + 1,) and items)."""
    first = np.full(m, -1, dtype=np.int64)
    count = np.zeros(m, dtype=np.int64)
    n_faces = 0
    for i in range(len(seg_face)):
        f = seg_face[i]
        if first[f] < 0:
            first[f] = n_faces
            n_faces += 1
        count[f] += 1
    face_list = np.empty(n_faces, dtype=np.int64)
    hit = np.empty(n_faces, dtype=np.int64)
    k = 0
    for f in range(m):
        if first[f] >= 0:
            face_list[first[f]] = f
            hit[k] = f
            k += 1
    seg_start = np.zeros(n_faces + 1, dtype=np.int64)
    for p in range(n_faces):
        seg_start[p + 1] = seg_start[p] + count[face_list[p]]
    fill = seg_start[:-1].copy()
    seg_items = np.empty(len(seg_face), dtype=np.int64)
    for i in range(len(seg_face)):
        p = first[seg_face[i]]
        seg_items[fill[p]] = i
        fill[p] += 1
    return hit, face_list, seg_start, seg_items


def face_segments_reference(seg_face):
    """_face_segments by numpy sorts (its reference)."""
    hit = arrays.unique(seg_face)
    by_face = np.argsort(seg_face, kind="stable")
    grouped = seg_face[by_face]
    first_seg = by_face[np.concatenate([[0], np.flatnonzero(np.diff(grouped)) + 1])] if len(grouped) else by_face
    order = np.argsort(first_seg, kind="stable")
    face_list = seg_face[first_seg[order]] if len(first_seg) else np.zeros(0, dtype=np.int64)
    counts = np.bincount(np.searchsorted(hit, seg_face), minlength=len(hit))  # per sorted face
    rank = np.searchsorted(hit, face_list)
    seg_start = np.concatenate([[0], np.cumsum(counts[rank])]).astype(np.int64)
    place = np.empty(len(hit), dtype=np.int64)
    place[rank] = np.arange(len(rank))
    seg_items = np.argsort(place[np.searchsorted(hit, seg_face)], kind="stable").astype(np.int64)
    return hit, face_list, seg_start, seg_items


_TRACE_ERRORS = {
    2: "curve point with {0} segments (want {1})",
    3: "edge crossing without a segment",
    4: "open curve",
    5: "curve does not end on the boundary",
    6: "pieces do not close",
}


def _with_loop_faces(pieces, loops, side, faces, seg_start, seg_items, et, vbase, cr, cross_base, seqs, point_xyz,
                     motion, axes, flips, scales):
    """`pieces` with the pieces of the faces `loops` (indices into pieces.faces, left empty by
    the compiled pass: they hold closed curves) made by the Python path, in face order."""
    extra = {}
    for i in loops.tolist():
        f = int(pieces.faces[i])
        made = _face_pieces(side, f, faces[f].tolist(), seg_items[seg_start[i]:seg_start[i + 1]].tolist(), et, vbase,
                            cr, cross_base, seqs, point_xyz, motion,
                            (int(axes[i]), bool(flips[i]), float(scales[i])))
        a, b = pieces.plane_start[i], pieces.plane_start[i + 1]
        ids = pieces.row_gid[a:b]
        extra[i] = [a + np.searchsorted(ids, np.array(poly, dtype=np.int64)) for poly, _, _ in made]
    # the compiled pieces are in face order and hold none of these faces: each face's new
    # pieces go in where its index falls among them
    rows, sizes, owners = [], [], []
    done = 0  # compiled pieces placed
    for i in sorted(extra):
        upto = int(np.searchsorted(pieces.face_of, i))
        rows.append(pieces.rows[pieces.start[done]:pieces.start[upto]])
        sizes.append(np.diff(pieces.start[done:upto + 1]))
        owners.append(pieces.face_of[done:upto])
        rows.extend(extra[i])
        sizes.append([len(poly) for poly in extra[i]])
        owners.append([i] * len(extra[i]))
        done = upto
    rows.append(pieces.rows[pieces.start[done]:pieces.start[len(pieces)]])
    sizes.append(np.diff(pieces.start[done:]))
    owners.append(pieces.face_of[done:])
    pieces.rows = np.concatenate(rows).astype(np.int64)
    pieces.start = np.concatenate([[0], np.cumsum(np.concatenate(sizes))]).astype(np.int64)
    pieces.face_of = np.concatenate(owners).astype(np.int64)
    return pieces


@leaf(inlined=True)
def _insertion_sort(a, lo, hi):
    """Sort a[lo:hi] in place (a face's few plane rows; numba's np.sort costs a second to compile)."""
    for i in range(lo + 1, hi):
        x = a[i]
        j = i - 1
        while j >= lo and a[j] > x:
            a[j + 1] = a[j]
            j -= 1
        a[j + 1] = x


@njit(shared=True)
def _trace_faces(faces, vbase, n_keys, face_list, seg_start, seg_items, seg, seq_keys, seq_start, seq_items,
                 cross_base, n_cross):
    """The pieces of every face in face_list, traced as `_face_pieces` does (boundary cycle,
    turning into a curve at each edge crossing), all faces in one pass.

    faces (m, 3) local ids;  face_list (h,);  face i's segments are seg_items[seg_start[i]:
    seg_start[i + 1]], rows of seg (s, 2) crossing ids;  seq_keys (E,) sorted edge keys with
    their crossings seq_items[seq_start[e]:seq_start[e + 1]] in order from the lower vertex.
    Returns status (h,) (0 done, 1 a closed curve inside: left to Python, >= 2 an error, see
    _TRACE_ERRORS) with info (h, 2); the plane rows: row_gid, plane_start (h + 1,) (each face's
    corners and curve points, sorted); the pieces: rows (plane rows), start (k + 1,), face (k,).
    """
    h = len(face_list)
    n_seg_total = seg_start[h]
    status = np.zeros(h, dtype=np.int64)
    info = np.zeros((h, 2), dtype=np.int64)
    row_gid = np.empty(3 * h + 2 * n_seg_total, dtype=np.int64)
    plane_start = np.zeros(h + 1, dtype=np.int64)
    rows = np.empty(3 * h + 4 * n_seg_total, dtype=np.int64)
    start = np.zeros(h + 2 * n_seg_total + 1, dtype=np.int64)
    piece_face = np.empty(h + 2 * n_seg_total, dtype=np.int64)
    # per crossing scratch, reset after each face
    count = np.zeros(n_cross, dtype=np.int64)
    nbr = np.full((n_cross, 2), -1, dtype=np.int64)
    where = np.full(n_cross, -1, dtype=np.int64)  # position on the boundary cycle
    seen = np.zeros(n_cross, dtype=np.bool_)
    n_rows = 0
    n_out = 0
    n_pieces = 0
    most = 0  # the most segments on one face: the per-face scratch is sized for it
    for i in range(h):
        most = max(most, seg_start[i + 1] - seg_start[i])
    # a face's boundary: its corners and its edges' crossings, fewer than all the crossings on
    # edges. Sized once: an array a loop may rebind costs reference counting at every turn
    boundary = np.empty(3 + 2 * most + len(seq_items), dtype=np.int64)
    points = np.empty(2 * most, dtype=np.int64)
    used = np.zeros(len(boundary), dtype=np.bool_)
    for i in range(h):
        f = face_list[i]
        n_here = seg_start[i + 1] - seg_start[i]
        nb = 0
        for c in range(3):
            boundary[nb] = vbase + faces[f, c]
            nb += 1
            u = faces[f, c]
            w = faces[f, (c + 1) % 3]
            lo = min(u, w)
            hi = max(u, w)
            key = lo * n_keys + hi
            e = lower_bound(seq_keys, 0, len(seq_keys), key)
            if e < len(seq_keys) and seq_keys[e] == key:
                a = seq_start[e]
                b = seq_start[e + 1]
                if lo == u:
                    for t in range(a, b):
                        boundary[nb] = cross_base + seq_items[t]
                        nb += 1
                else:
                    for t in range(b - 1, a - 1, -1):
                        boundary[nb] = cross_base + seq_items[t]
                        nb += 1
        n_pts = 0
        for t in range(seg_start[i], seg_start[i + 1]):
            k = seg_items[t]
            for end in range(2):
                x = seg[k, end]
                y = seg[k, 1 - end]
                if count[x] == 0:
                    points[n_pts] = x
                    n_pts += 1
                if count[x] < 2:
                    nbr[x, count[x]] = y
                count[x] += 1
        for idx in range(nb):
            g = boundary[idx]
            if g >= cross_base:
                where[g - cross_base] = idx
        # the same checks, in the same order, as _face_pieces
        for t in range(n_pts):
            x = points[t]
            want = 1 if where[x] >= 0 else 2
            if count[x] != want and status[i] == 0:
                status[i] = 2
                info[i, 0] = count[x]
                info[i, 1] = want
        if status[i] == 0:
            for idx in range(nb):
                g = boundary[idx]
                if g >= cross_base and count[g - cross_base] == 0:
                    status[i] = 3
                    break
        # plane rows: corners and curve points, sorted by global id
        row0 = n_rows
        for c in range(3):
            row_gid[n_rows] = vbase + faces[f, c]
            n_rows += 1
        for t in range(n_pts):
            row_gid[n_rows] = cross_base + points[t]
            n_rows += 1
        _insertion_sort(row_gid, row0, n_rows)
        plane_start[i + 1] = n_rows
        if status[i] == 0:
            for idx in range(nb):
                used[idx] = False
            first_piece = n_pieces
            out0 = n_out
            for s0 in range(nb):
                if used[s0] or status[i] != 0:
                    continue
                start[n_pieces] = n_out
                k = s0
                while True:
                    used[k] = True
                    rows[n_out] = boundary[k]
                    n_out += 1
                    nxt = boundary[(k + 1) % nb]
                    if nxt >= cross_base and where[nxt - cross_base] >= 0:
                        # follow the curve from nxt to its other boundary end
                        prev = -1
                        cur = nxt - cross_base
                        seen[cur] = True
                        rows[n_out] = nxt
                        n_out += 1
                        steps = 1
                        end_point = -1
                        while True:
                            if nbr[cur, 0] != prev:
                                nx = nbr[cur, 0]
                            elif count[cur] > 1:
                                nx = nbr[cur, 1]
                            else:
                                nx = -1
                            if nx < 0:
                                status[i] = 4
                                break
                            steps += 1
                            seen[nx] = True
                            if where[nx] >= 0:
                                end_point = nx
                                break
                            rows[n_out] = cross_base + nx
                            n_out += 1
                            prev = cur
                            cur = nx
                            if steps > 4 * n_pts + 4:
                                status[i] = 5
                                break
                        if status[i] != 0:
                            break
                        k = where[end_point]
                    else:
                        k = (k + 1) % nb
                    if k == s0:
                        break
                    if used[k]:
                        status[i] = 6
                        break
                piece_face[n_pieces] = i
                n_pieces += 1
            if status[i] == 0:
                for t in range(n_pts):
                    x = points[t]
                    if not seen[x] and where[x] < 0:
                        status[i] = 1  # a closed curve inside the face
                        break
            if status[i] != 0:
                n_pieces = first_piece
                n_out = out0
            else:
                # global ids to plane rows of this face
                for t in range(out0, n_out):
                    rows[t] = lower_bound(row_gid, row0, n_rows, rows[t])
        for t in range(n_pts):
            x = points[t]
            count[x] = 0
            nbr[x, 0] = -1
            nbr[x, 1] = -1
            seen[x] = False
        for idx in range(nb):
            g = boundary[idx]
            if g >= cross_base:
                where[g - cross_base] = -1
        if status[i] >= 2:
            break
    start[n_pieces] = n_out
    return (status, info, row_gid[:n_rows], plane_start, rows[:n_out], start[:n_pieces + 1],
            piece_face[:n_pieces])


def triangulate_pieces(piece_sets, points, motion):
    """Triangulate the pieces of both meshes (Pieces, from `subdivide`) with one registry of
    edges (see `triangulate_pieces_reference`, whose result this is, triangle for triangle, on
    the pieces' `as_list()`): the pieces are ear-clipped in one compiled pass (`clip_pieces`),
    and a piece the registry leaves without an ear is finished there by a fan from a Steiner
    vertex.

    points : (N, 3) global vertex positions; motion is unused (the planes hold the motions).
    Returns per Pieces: (t, 3) int64 triangles and (t,) the piece each came from; then the
    (k, 3) positions of the Steiner vertices, whose ids follow N.
    """
    n_total = sum(len(x) for x in piece_sets)
    if n_total == 0:
        return [(np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)) for _ in piece_sets] + \
            [np.zeros((0, 3), dtype=np.float64)]
    if len(piece_sets) != 2:
        raise ValueError("triangulate_pieces takes the pieces of both meshes")
    # the planes' rows, concatenated, with a spare row per Steiner vertex the slow path may add
    # (at most one per split and one fan per piece: a split per corner); each piece's polygon
    # as rows
    a, b = piece_sets
    tris, owners, cut, steiner = _triangulate_kernel(
        a.P, a.DE, a.DT, a.row_gid, a.rows, a.start, a.scale, a.face_of,
        b.P, b.DE, b.DT, b.row_gid, b.rows, b.start, b.scale, b.face_of,
        np.ascontiguousarray(points, dtype=np.float64))
    return [(tris[:cut], owners[:cut]), (tris[cut:], owners[cut:] - len(a)), steiner]


@njit(shared=True)
def _triangulate_kernel(a_P, a_DE, a_DT, a_gid, a_rows, a_start, a_scale, a_face_of, b_P, b_DE, b_DT, b_gid, b_rows,
                        b_start, b_scale, b_face_of, points):
    """`triangulate_pieces`' compiled steps in one call: (triangles (t, 3) in global ids, the
    piece each came from (A's pieces first, then B's numbered after them), how many are A's,
    the Steiner vertices' positions)."""
    # the planes' rows, concatenated, with a spare row per Steiner vertex the slow path may add
    # (at most one per split and one fan per piece: a split per corner); each piece's polygon
    # as rows
    P, DE, DT, row_id, rows, starts, scales, n_rows, n_corners = _joined_pieces(
        a_P, a_DE, a_DT, a_gid, a_rows, a_start, a_scale, a_face_of,
        b_P, b_DE, b_DT, b_gid, b_rows, b_start, b_scale, b_face_of)
    # the registry starts with every piece's sides, with room for what the pieces add: a
    # diagonal per ear, three edges per split and a fan's, at most eight per corner
    taken = side_registry(rows, starts, row_id[:n_rows], np.int64(8 * len(rows)))
    # a piece of n corners has at most n - 2 ears; the slow path adds at most n splits of two
    # triangles and one fan of at most n, each split and the fan a Steiner vertex (a spare row)
    out = np.empty((4 * n_corners, 3), dtype=np.int64)
    owner = np.empty(out.shape[0], dtype=np.int64)
    steiner = np.empty((len(row_id) - n_rows, 3), dtype=np.float64)
    m, n_steiner = clip_pieces(P, DE, DT, scales, rows, starts, row_id, taken, np.int64(n_rows), points, out, owner,
                               steiner)
    tris = np.empty((m, 3), dtype=np.int64)
    n_a = len(a_start) - 1
    cut = 0  # the pieces are clipped in order, A's first: B's triangles follow A's
    for t in range(m):
        for k in range(3):
            tris[t, k] = row_id[out[t, k]]
        cut += owner[t] < n_a
    return tris, owner[:m].copy(), cut, steiner[:n_steiner].copy()


@njit(shared=True)
def _joined_pieces(P0, DE0, DT0, gid0, rows0, start0, scale0, face_of0, P1, DE1, DT1, gid1, rows1, start1, scale1,
                   face_of1):
    """The two meshes' pieces as one set for `clip_pieces`: the plane rows (P, DE, DT (r, 2),
    row_id (r,)) with zero spare rows after them, one per piece and per corner; the polygons'
    rows renumbered, their starts and their faces' scales; the rows before the spares, and
    the number of corners."""
    k0, k1 = len(face_of0), len(face_of1)
    r0, r1 = len(gid0), len(gid1)
    corners = (start0[k0] - start0[0]) + (start1[k1] - start1[0])
    total = r0 + r1 + k0 + k1 + corners
    P = np.zeros((total, 2))
    DE = np.zeros((total, 2))
    DT = np.zeros((total, 2))
    row_id = np.zeros(total, dtype=np.int64)
    for i in range(r0):
        row_id[i] = gid0[i]
        for c in range(2):
            P[i, c], DE[i, c], DT[i, c] = P0[i, c], DE0[i, c], DT0[i, c]
    for i in range(r1):
        row_id[r0 + i] = gid1[i]
        for c in range(2):
            P[r0 + i, c], DE[r0 + i, c], DT[r0 + i, c] = P1[i, c], DE1[i, c], DT1[i, c]
    rows = np.empty(len(rows0) + len(rows1), dtype=np.int64)
    for i in range(len(rows0)):
        rows[i] = rows0[i]
    for i in range(len(rows1)):
        rows[len(rows0) + i] = rows1[i] + r0
    starts = np.empty(k0 + k1 + 1, dtype=np.int64)
    scales = np.empty(k0 + k1)
    starts[0] = 0
    for j in range(k0):
        starts[j + 1] = starts[j] + (start0[j + 1] - start0[j])
        scales[j] = scale0[face_of0[j]]
    for j in range(k1):
        starts[k0 + j + 1] = starts[k0 + j] + (start1[j + 1] - start1[j])
        scales[k0 + j] = scale1[face_of1[j]]
    return P, DE, DT, row_id, rows, starts, scales, r0 + r1, corners


class _SteinerVertices:
    """Steiner vertices: the mean of a ring's corners, in 3-D and in the face's plane; their
    ids follow len(points)."""

    def __init__(self, points, steiner):
        self.points = points
        self.steiner = steiner

    def _position(self, i):
        return self.points[i] if i < len(self.points) else self.steiner[i - len(self.points)]

    def __call__(self, ring, plane):
        ids = np.array(ring, dtype=np.int64)
        vid = len(self.points) + len(self.steiner)
        self.steiner.append(self.points[ids].mean(axis=0) if np.all(ids < len(self.points))
                            else np.mean([self._position(i) for i in ids], axis=0))
        plane.add_vertex(vid, [plane.index[int(i)] for i in ids])
        return vid

    def discard(self, vid, plane):
        self.steiner.pop()
        plane.drop_last(vid)


def triangulate_pieces_reference(piece_lists, points, motion):
    """Triangulate the pieces of both meshes with one registry of edges, so that no diagonal
    repeats an edge that exists elsewhere (which would make that edge non-manifold where the
    limit geometry is degenerate). Where the registry leaves a polygon no ear, a Steiner vertex
    at the mean of its corners takes the rest as a fan.

    points, motion : the global vertex positions and first-order motions (for Steiner vertices).
    Returns per list: (t, 3) int64 triangles and (t,) the piece each came from; then the
    (k, 3) positions of the Steiner vertices, whose ids follow len(points).
    """
    taken = set()
    adjacency = {}
    for pieces in piece_lists:
        for poly, _, _ in pieces:
            for i in range(len(poly)):
                a, b = poly[i], poly[(i + 1) % len(poly)]
                key = (a, b) if a < b else (b, a)
                if key not in taken:
                    taken.add(key)
                    adjacency.setdefault(a, set()).add(b)
                    adjacency.setdefault(b, set()).add(a)
    steiner = []
    new_vertex = _SteinerVertices(points, steiner)

    out = []
    for pieces in piece_lists:
        tris = []
        owner = []
        for k, (poly, plane, _) in enumerate(pieces):
            new = ear_clip_fast(poly, plane, taken, adjacency, new_vertex)
            tris.extend(new)
            owner.extend([k] * len(new))
        out.append((np.array(tris, dtype=np.int64).reshape(-1, 3), np.array(owner, dtype=np.int64)))
    out.append(np.array(steiner, dtype=np.float64).reshape(-1, 3))
    return out


def _area(plane, ring):
    """Area of a ring of the face in its limit positions (shoelace)."""
    pts = plane.pos[[plane.index[i] for i in ring]]
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
