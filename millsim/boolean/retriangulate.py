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

from millsim.errors import BooleanError
from millsim.boolean.order import order_on_edge
from millsim.boolean.triangulate import (ID_SPAN, PerturbedPlane, bridge_holes, clip_pieces, ear_clip, ear_clip_fast,
                                         new_edge_registry)


def edge_sequences(side, et, vertices, faces_other, vertices_other, cr, cross_base, centre, s):
    """For every edge of mesh `side` (0 = A, 1 = B) that has crossings, the ordered global ids
    of its crossing vertices from edges[e, 0] to edges[e, 1], and the first / last crossing.

    Returns dict edge -> list of crossing ids (indices into cr).
    """
    mine = np.flatnonzero(cr.kind == side)
    if len(mine) == 0:
        return {}
    order = mine[np.lexsort((cr.t[mine], cr.edge[mine]))]
    edges = cr.edge[order]
    cut = np.flatnonzero(np.diff(edges)) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [len(order)]])
    # a group is settled by its float parameters when consecutive error intervals are apart
    t = cr.t[order]
    err = cr.t_err[order]
    apart = np.concatenate([(t[1:] - err[1:]) > (t[:-1] + err[:-1]), [True]])
    apart &= np.isfinite(err)
    out = {}
    for a, b in zip(starts.tolist(), ends.tolist()):
        ids = order[a:b].tolist()
        e = int(edges[a])
        if b - a == 1 or (apart[a:b - 1].all() and np.isfinite(err[b - 1])):
            out[e] = ids
            continue
        lo, hi = et.ends(e)
        tris = [vertices_other[faces_other[cr.face[c]]] for c in ids]
        try:
            out[e] = order_on_edge(ids, [cr.t[c] for c in ids], [cr.t_err[c] for c in ids], vertices[lo],
                                   vertices[hi], tris, side == 1, centre, s)
        except ValueError as exc:
            raise BooleanError(f"cannot order crossings on edge {e}: {exc}") from exc
    return out


def subdivide(side, vertices, faces, et, vbase, cr, cross_base, seqs, point_xyz, motion):
    """Triangles replacing the intersected faces of one mesh.

    side : 0 for A, 1 for B;  vbase : global id of this mesh's vertex 0;  cross_base : global id
    of crossing 0;  seqs : from edge_sequences;  point_xyz : (N, 3) global vertex positions;
    motion : ((N, 3), (N, 3)) their first-order motion under the perturbation (eps, tau).
    Returns (faces_hit (h,) int64, pieces: list of (polygon ids, xy dict), curve_edges set of
    (i, j)). The pieces are triangulated by `triangulate_pieces` once both meshes' are known.
    """
    seg_face = cr.seg_fa if side == 0 else cr.seg_fb
    segs_of = defaultdict(list)
    for k in range(len(seg_face)):
        segs_of[int(seg_face[k])].append(k)
    curve_edges = set()
    all_pieces = []
    # projection of every intersected face to 2-D, counter-clockwise: drop the normal's largest axis
    hit_list = np.array(sorted(segs_of), dtype=np.int64)
    tri_all = point_xyz[faces[hit_list] + vbase] if len(hit_list) else np.zeros((0, 3, 3))
    normals = np.cross(tri_all[:, 1] - tri_all[:, 0], tri_all[:, 2] - tri_all[:, 0])
    axes = np.argmax(np.abs(normals), axis=1)
    flips = normals[np.arange(len(hit_list)), axes] < 0
    scales = np.abs(tri_all).max(axis=(1, 2)) if len(hit_list) else np.zeros(0)
    projection = {int(f): (int(a), bool(fl), float(sc)) for f, a, fl, sc in zip(hit_list, axes, flips, scales)}
    n_keys = int(et.n)
    rows_of = dict(zip(hit_list.tolist(), faces[hit_list].tolist()))
    seg_ends = cr.seg.tolist()
    for f, seg_ids in segs_of.items():
        row = rows_of[f]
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
            p, q = cross_base + seg_ends[k][0], cross_base + seg_ends[k][1]
            nbrs[p].append(q)
            nbrs[q].append(p)
            curve_edges.add((min(p, q), max(p, q)))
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
                    raise BooleanError("open curve")
                path.append(nxt)
                if nxt in on_boundary:
                    return path
                prev, cur = cur, nxt
                if len(path) > 4 * len(nbrs) + 4:
                    raise BooleanError(f"face {f}: curve does not end on the boundary")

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
        axis, flip, scale = projection[f]
        keep = [(axis + 2) % 3, (axis + 1) % 3] if flip else [(axis + 1) % 3, (axis + 2) % 3]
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
            loop_ids = sorted(range(n_open, len(pieces)), key=lambda li: -abs(_area(plane, pieces[li])))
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
        for pi, pc in enumerate(pieces):
            poly = bridge_holes(pc, holes_of[pi], plane) if holes_of[pi] else pc
            all_pieces.append((poly, plane, f))
    return hit_list, all_pieces, curve_edges


def triangulate_pieces(piece_lists, points, motion):
    """Triangulate the pieces of both meshes with one registry of edges (see
    `triangulate_pieces_reference`, whose result this is, triangle for triangle): the pieces
    are ear-clipped in one compiled pass (`clip_pieces`); a piece the registry leaves without
    an ear goes to the slow path, which may add a Steiner vertex, and the pass resumes after it.
    """
    pieces = [piece for pieces in piece_lists for piece in pieces]
    if not pieces:
        return [(np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)) for _ in piece_lists] + \
            [np.zeros((0, 3), dtype=np.float64)]
    # the planes' rows, concatenated; each piece's polygon as rows
    offset = {}
    planes = []
    total = 0
    for _, plane, _ in pieces:
        if id(plane) not in offset:
            offset[id(plane)] = total
            total += len(plane.pos)
            planes.append(plane)
    P = np.concatenate([q.pos for q in planes])
    DE = np.concatenate([q.d_eps for q in planes])
    DT = np.concatenate([q.d_tau for q in planes])
    row_id = np.empty(len(P), dtype=np.int64)
    for q in planes:
        base = offset[id(q)]
        for v, r in q.index.items():
            row_id[base + r] = v
    rows = np.array([offset[id(plane)] + plane.index[v] for poly, plane, _ in pieces for v in poly], dtype=np.int64)
    sizes = np.array([len(poly) for poly, _, _ in pieces], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    scales = np.array([plane.scale for _, plane, _ in pieces], dtype=np.float64)
    # the registry starts with every piece's sides
    piece_of = np.repeat(np.arange(len(pieces)), sizes)
    following = np.arange(len(rows)) + 1
    wrap = following == starts[piece_of + 1]
    following[wrap] = starts[piece_of[wrap]]
    a, b = row_id[rows], row_id[rows[following]]
    taken = new_edge_registry(arrays.unique(np.minimum(a, b) * ID_SPAN + np.maximum(a, b)))
    out = np.empty((int(np.maximum(sizes - 2, 1).sum()), 3), dtype=np.int64)
    owner = np.empty(len(out), dtype=np.int64)
    chunks = []  # (triangles as ids, owner piece) in piece order
    steiner = []
    new_vertex = _SteinerVertices(points, steiner)
    first, m = 0, 0
    while first < len(pieces):
        stop, m_next = clip_pieces(P, DE, DT, scales, rows, starts, row_id, taken, first, out, owner, m)
        if m_next > m:
            chunks.append((row_id[out[m:m_next]], owner[m:m_next].copy()))
        m = m_next
        if stop == len(pieces):
            break
        poly, plane, _ = pieces[stop]
        tris = ear_clip(poly, plane, _Registry(taken), new_vertex)
        for x, y, z in tris:
            for p, q in ((x, y), (y, z), (z, x)):
                taken[(p * ID_SPAN + q) if p < q else (q * ID_SPAN + p)] = True
        chunks.append((np.array(tris, dtype=np.int64).reshape(-1, 3), np.full(len(tris), stop, dtype=np.int64)))
        first = stop + 1
    tris = np.concatenate([c[0] for c in chunks]) if chunks else np.zeros((0, 3), dtype=np.int64)
    owners = np.concatenate([c[1] for c in chunks]) if chunks else np.zeros(0, dtype=np.int64)
    result = []
    start = 0
    for pieces_here in piece_lists:
        end = start + len(pieces_here)
        mine = (owners >= start) & (owners < end)
        result.append((tris[mine], owners[mine] - start))
        start = end
    result.append(np.array(steiner, dtype=np.float64).reshape(-1, 3))
    return result


class _Registry:
    """The batched edge registry seen as the set of (i, j), i < j, that `ear_clip` expects."""

    def __init__(self, taken):
        self.taken = taken

    def __contains__(self, edge):
        return int(edge[0]) * int(ID_SPAN) + int(edge[1]) in self.taken

    def add(self, edge):
        self.taken[int(edge[0]) * int(ID_SPAN) + int(edge[1])] = True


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
