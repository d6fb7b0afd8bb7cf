"""Stage 5: label every part of a mesh inside or outside the other solid.

Seed paper section 2.2.1, Algorithm 2, with exact decisions. A vertex of a crossed edge is
labelled by the face its edge crosses first, seen from the vertex (behind it: inside). Labels
grow over the mesh's connectivity with the intersection curves as borders: an original vertex
never lies on a curve (general position), so all vertices joined by unchanged faces or by
uncrossed edges share one label (a union-find over vertices), and within an intersected face
the label flips across each curve segment. A connected part that no label reaches is
classified by one point-in-solid query (ray parity with the perturbed predicates).
Contradicting labels are an internal error, never a silent guess.
"""
import numpy as np

from millsim import arrays
from millsim.compile.jit import njit
from millsim.engine.topology import join_faces, vertex_components
from millsim.errors import BooleanError
from millsim.geometry.check import _find
from millsim.geometry.predicates import orient3d_sos, orient3d_sos_rows
from millsim.geometry.spatial import lower_bound, stable_order


@njit
def _ray_parity(p, q, p_in_b, vo, fo, centre, s):
    """Parity of the crossings of segment p->q (points of one mesh) with the faces of the other."""
    count = 0
    for f in range(len(fo)):
        i0, i1, i2 = fo[f, 0], fo[f, 1], fo[f, 2]
        # the box test reads coordinates in place: row views cost a reference count each
        skip = (max(vo[i0, 0], vo[i1, 0], vo[i2, 0]) < min(p[0], q[0])
                or min(vo[i0, 0], vo[i1, 0], vo[i2, 0]) > max(p[0], q[0]))
        for k in (1, 2):
            if max(vo[i0, k], vo[i1, k], vo[i2, k]) < p[k] or min(vo[i0, k], vo[i1, k], vo[i2, k]) > p[k]:
                skip = True
        if skip:
            continue
        g0 = vo[i0]
        g1 = vo[i1]
        g2 = vo[i2]
        if p_in_b:
            sp = orient3d_sos(g0, g1, g2, p, 1, centre, s)
            sq = orient3d_sos(g0, g1, g2, q, 1, centre, s)
        else:
            sp = orient3d_sos(g0, g1, g2, p, 3, centre, s)
            sq = orient3d_sos(g0, g1, g2, q, 3, centre, s)
        if sp == sq:
            continue
        if p_in_b:
            e0 = orient3d_sos(g0, g1, p, q, 2, centre, s)
            e1 = orient3d_sos(g1, g2, p, q, 2, centre, s)
            e2 = orient3d_sos(g2, g0, p, q, 2, centre, s)
        else:
            e0 = orient3d_sos(p, q, g0, g1, 2, centre, s)
            e1 = orient3d_sos(p, q, g1, g2, 2, centre, s)
            e2 = orient3d_sos(p, q, g2, g0, 2, centre, s)
        if e0 == e1 and e1 == e2 and e0 != 0:
            count += 1
    return count & 1


def point_in_solid(p, p_in_b, vo, fo, centre, s) -> bool:
    """Is point p (of the mesh `p_in_b` says) inside the closed mesh (vo, fo) of the other?"""
    q = np.array([max(vo[:, 0].max(), p[0]) + 1.0, p[1], p[2]])
    return bool(_ray_parity(np.asarray(p, dtype=np.float64), q, p_in_b, vo, fo, centre, s))


def _parts(faces, own_lo, n_own, hit, uncrossed, seeds, gid, ray_query):
    """label_parts' first half: the parts the unchanged faces and uncrossed edges join the own
    vertices into, each labelled from its seeds or else by a ray query (in ascending order of
    the parts' roots). Returns (face_label (m,) int8, -1 on hit faces; root (n_own,) each own
    vertex's part; lut (n_own,) int8 the label of each part that has one, by root). Compiled
    (`_parts_kernel`) but for the ray queries; `_parts_reference` is the numpy version."""
    seed_gid, seed_label = seeds
    status, at, root, lut, face_label, pending = _parts_kernel(
        faces, np.int64(own_lo), np.int64(n_own), np.ascontiguousarray(hit, dtype=np.int64),
        np.ascontiguousarray(uncrossed, dtype=np.int64).reshape(-1, 2), np.ascontiguousarray(seed_gid, dtype=np.int64),
        np.ascontiguousarray(seed_label, dtype=np.int8), np.ascontiguousarray(gid, dtype=np.int64))
    if status:
        raise BooleanError(f"labels contradict in the part of vertex {int(seed_gid[at])}")
    if len(pending):
        for r in pending.tolist():
            lut[r] = 1 if ray_query(r + own_lo) else 0
        waiting = np.flatnonzero(face_label == -2)
        face_label[waiting] = lut[root[faces[waiting, 0] - own_lo]]
    return face_label, root, lut


@njit(shared=True)
def _parts_kernel(faces, own_lo, n_own, hit, uncrossed, seed_gid, seed_label, gid):
    """_parts up to the ray queries: (status 0, or 1 with `at` the first seed whose part has
    another label first; root; lut; face_label, -2 on kept faces whose part waits for a ray
    query; the roots of the parts that wait, ascending). Unions in _parts_reference's order."""
    m = faces.shape[0]
    keep = np.ones(m, dtype=np.bool_)
    for i in range(len(hit)):
        keep[hit[i]] = False
    parent = np.arange(n_own)
    join_faces(parent, faces, own_lo, keep)
    for e in range(uncrossed.shape[0]):
        a = _find(parent, uncrossed[e, 0] - own_lo)
        b = _find(parent, uncrossed[e, 1] - own_lo)
        if a != b:
            parent[b] = a
    for v in range(n_own):
        parent[v] = _find(parent, v)
    root = parent
    lut = np.full(n_own, -1, dtype=np.int8)
    face_label = np.full(m, -1, dtype=np.int8)
    pending = np.zeros(0, dtype=np.int64)
    for i in range(len(seed_gid) - 1, -1, -1):  # the first seed of each part wins
        lut[root[seed_gid[i] - own_lo]] = seed_label[i]
    for i in range(len(seed_gid)):
        if lut[root[seed_gid[i] - own_lo]] != seed_label[i]:
            return 1, i, root, lut, face_label, pending
    need = np.zeros(n_own, dtype=np.bool_)
    for f in range(m):
        if keep[f]:
            r = root[faces[f, 0] - own_lo]
            if lut[r] < 0:
                need[r] = True
                face_label[f] = -2
            else:
                face_label[f] = lut[r]
    for i in range(len(gid)):
        g = gid[i]
        if own_lo <= g < own_lo + n_own and lut[root[g - own_lo]] < 0:
            need[root[g - own_lo]] = True
    return 0, 0, root, lut, face_label, np.flatnonzero(need)


def _parts_reference(faces, own_lo, n_own, hit, uncrossed, seeds, gid, ray_query):
    """`_parts` in numpy, its reference (the same result). label_parts' first half: the parts the unchanged faces and uncrossed edges join the own
    vertices into, each labelled from its seeds or else by a ray query. Returns (face_label
    (m,) int8, -1 on hit faces; root (n_own,) each own vertex's part; lut (n_own,) int8 the
    label of each part that has one, by root)."""
    keep = np.ones(len(faces), dtype=np.bool_)
    keep[hit] = False
    links = np.concatenate([faces[keep], np.stack([uncrossed[:, 0], uncrossed[:, 1], uncrossed[:, 1]], axis=1)
                            if len(uncrossed) else np.zeros((0, 3), dtype=np.int64)]) - own_lo
    root = vertex_components(links, n_own, np.ones(len(links), dtype=np.bool_))
    seed_gid, seed_label = seeds
    seed_root = root[seed_gid - own_lo]
    first_label = np.full(n_own, -1, dtype=np.int8)
    first_label[seed_root[::-1]] = seed_label[::-1]  # the first seed of each part
    clash = np.flatnonzero(first_label[seed_root] != seed_label)
    if len(clash):
        raise BooleanError(f"labels contradict in the part of vertex {int(seed_gid[clash[0]])}")
    seeded = arrays.unique(seed_root)
    comp = dict(zip(seeded.tolist(), first_label[seeded].tolist()))
    face_label = np.full(len(faces), -1, dtype=np.int8)
    kept = np.flatnonzero(keep)
    own = (gid >= own_lo) & (gid < own_lo + n_own)
    face_roots = root[faces[kept, 0] - own_lo] if len(kept) else np.zeros(0, dtype=np.int64)
    for r in arrays.unique(np.concatenate([face_roots, root[gid[own] - own_lo]])).tolist():
        if r not in comp:
            comp[r] = 1 if ray_query(r + own_lo) else 0
    lut = np.full(n_own, -1, dtype=np.int8)
    for r, lab in comp.items():
        lut[r] = lab
    face_label[kept] = lut[face_roots]
    return face_label, root, lut


def label_parts(faces, own_lo, n_own, hit, uncrossed, seeds, pieces, ray_query):
    """Inside (1) / outside (0) labels of the unchanged faces and of the pieces of one mesh.

    faces     : (m, 3) int64 this mesh's faces in global ids (own vertices own_lo .. own_lo+n_own)
    hit       : (h,) int64 faces replaced by pieces
    uncrossed : (k, 2) int64 global ids of the edges of hit faces that no curve crosses
    seeds     : (global vertex ids (k,), labels (k,) int8), from the crossed edges
    pieces    : retriangulate.Pieces (polygons of global ids, their faces, the curve edges)
    ray_query : function(global vertex id) -> bool, for parts no label reaches
    Returns (face_label (m,) int8 with -1 on hit faces, piece_label (k,) int8).
    """
    c = np.ascontiguousarray
    seed_gid, seed_label = seeds
    # one kernel when no part waits for a ray query (the usual case), else the two halves
    (clash, at, pending, face_label, root, lut, gid, span, status, i, key, count, piece_label) = _label_kernel(
        faces, np.int64(own_lo), np.int64(n_own), c(hit, dtype=np.int64), c(uncrossed, dtype=np.int64).reshape(-1, 2),
        c(seed_gid, dtype=np.int64), c(seed_label, dtype=np.int8), c(pieces.row_gid, dtype=np.int64),
        c(pieces.rows, dtype=np.int64), c(pieces.start, dtype=np.int64), c(pieces.face_of, dtype=np.int64),
        np.int64(len(pieces.faces)), c(pieces.curves, dtype=np.int64).reshape(-1, 2))
    if clash:
        raise BooleanError(f"labels contradict in the part of vertex {int(seed_gid[at])}")
    if len(pending):
        face_label, root, lut = _parts(faces, own_lo, n_own, hit, uncrossed, seeds, gid, ray_query)
        if len(pieces) == 0:
            return face_label, np.full(0, -1, dtype=np.int8)
        status, i, key, count, piece_label = _label_pieces(
            gid, c(pieces.start, dtype=np.int64), c(pieces.face_of, dtype=np.int64), np.int64(len(pieces.faces)),
            np.int64(own_lo), np.int64(n_own), root, lut, _curve_keys(c(pieces.curves, dtype=np.int64), span), span)
    elif len(pieces) == 0:
        return face_label, piece_label
    if status == 1:
        raise BooleanError(f"a piece of face {int(pieces.faces[pieces.face_of[i]])} has vertices inside and outside")
    if status == 2:
        raise BooleanError(f"curve edge {(int(key) // int(span), int(key) % int(span))} borders "
                           f"{int(count)} pieces of face {int(pieces.faces[i])}")
    if status == 3:
        raise BooleanError(f"labels of the pieces of face {int(pieces.faces[pieces.face_of[i]])} contradict")
    if status == 4:
        raise BooleanError(f"a piece of face {int(pieces.faces[pieces.face_of[i]])} has no label")
    return face_label, piece_label


@njit
def _curve_keys(curves, span):
    """The curve segments' keys (lower end * span + upper end), ascending."""
    keys = np.empty(curves.shape[0], dtype=np.int64)
    for i in range(curves.shape[0]):
        keys[i] = curves[i, 0] * span + curves[i, 1]
    order = stable_order(keys)
    out = np.empty(len(keys), dtype=np.int64)
    for i in range(len(keys)):
        out[i] = keys[order[i]]
    return out


@njit(shared=True)
def _label_kernel(faces, own_lo, n_own, hit, uncrossed, seed_gid, seed_label, row_gid, rows, start, face_of, n_faces,
                  curves):
    """`label_parts`' compiled steps in one call: the parts (`_parts_kernel`) and, when no part
    waits for a ray query and there are pieces, the pieces' labels (`_label_pieces`). Returns
    (_parts_kernel's status, at, pending; face_label, root, lut; the pieces' rows as global
    ids and their span; _label_pieces' status, i, key, count, labels: status -1 when it did
    not run)."""
    gid = np.empty(len(rows), dtype=np.int64)
    top = 0
    for r in range(len(rows)):
        gid[r] = row_gid[rows[r]]
        top = max(top, gid[r])
    span = np.int64(max(top + 1, 1))
    clash, at, root, lut, face_label, pending = _parts_kernel(faces, own_lo, n_own, hit, uncrossed, seed_gid,
                                                              seed_label, gid)
    piece_label = np.full(len(start) - 1, -1, dtype=np.int8)
    status, i, key, count = -1, 0, 0, 0
    if clash == 0 and len(pending) == 0 and len(start) > 1:
        status, i, key, count, piece_label = _label_pieces(gid, start, face_of, n_faces, own_lo, n_own, root, lut,
                                                           _curve_keys(curves, span), span)
    return clash, at, pending, face_label, root, lut, gid, span, status, i, key, count, piece_label


@njit(shared=True)
def _ray_labels(pending, face_label, root, lut, faces, own_lo, n_own, points, vo, fo, centre, s, gid, start, face_of,
                n_faces, curves, span):
    """`label_parts`' branch for the parts no crossing labels (`_label_kernel`'s `pending`),
    with its ray queries against the other mesh (vo, fo) done here, as `point_in_solid` does
    them for a point of the first mesh (`points`, by global id): each pending part (by root)
    takes the parity of the ray from its root vertex, the faces waiting for it take its label
    (face_label, lut are filled in place), then the pieces are labelled (`_label_pieces`).
    Returns (_label_pieces' status, -1 when there are no pieces; the pieces' labels)."""
    top = vo[:, 0].max()
    q = np.empty(3)
    for r in pending:
        p = points[r + own_lo]
        q[0] = max(top, p[0]) + 1.0
        q[1] = p[1]
        q[2] = p[2]
        lut[r] = 1 if _ray_parity(p, q, False, vo, fo, centre, s) else 0
    for f in range(faces.shape[0]):
        if face_label[f] == -2:
            face_label[f] = lut[root[faces[f, 0] - own_lo]]
    if len(start) <= 1:
        return np.int64(-1), np.full(0, -1, dtype=np.int8)
    status, _, _, _, piece_label = _label_pieces(gid, start, face_of, n_faces, own_lo, n_own, root, lut,
                                                 _curve_keys(curves, span), span)
    return np.int64(status), piece_label


def label_parts_reference(faces, own_lo, n_own, hit, uncrossed, seeds, pieces, ray_query):
    """label_parts with the pieces' labels grouped by numpy sorts (the reference of the kernel
    _label_pieces); the same arguments and result."""
    gid = pieces.row_gid[pieces.rows]
    face_label, root, lut = _parts_reference(faces, own_lo, n_own, hit, uncrossed, seeds, gid, ray_query)
    sizes = np.diff(pieces.start)
    piece_of = np.repeat(np.arange(len(pieces)), sizes)
    own = (gid >= own_lo) & (gid < own_lo + n_own)
    own_roots = root[gid[own] - own_lo]
    piece_label = np.full(len(pieces), -1, dtype=np.int8)
    if len(pieces) == 0:
        return face_label, piece_label
    own_labels = lut[own_roots]
    lo = np.full(len(pieces), 2, dtype=np.int8)
    hi = np.full(len(pieces), -1, dtype=np.int8)
    np.minimum.at(lo, piece_of[own], own_labels)
    np.maximum.at(hi, piece_of[own], own_labels)
    mixed = np.flatnonzero((hi >= 0) & (lo != hi))
    if len(mixed):
        raise BooleanError(f"a piece of face {int(pieces.faces[pieces.face_of[mixed[0]]])} has vertices inside and outside")
    piece_label[hi >= 0] = hi[hi >= 0]
    # the pieces' sides on curve segments: each such side borders exactly two pieces of a face
    following = np.arange(len(gid)) + 1
    wrap = following == pieces.start[piece_of + 1]
    following[wrap] = pieces.start[piece_of[wrap]]
    a, b = gid, gid[following]
    span = np.int64(max(int(gid.max()) + 1, 1))
    side_key = np.minimum(a, b) * span + np.maximum(a, b)
    curves = pieces.curves
    on_curve = np.flatnonzero(arrays.member(side_key, curves[:, 0] * span + curves[:, 1]))
    face = pieces.face_of[piece_of[on_curve]]
    order = np.lexsort((piece_of[on_curve], side_key[on_curve], face))
    g_face, g_key, g_piece = face[order], side_key[on_curve][order], piece_of[on_curve][order]
    cut = np.flatnonzero((np.diff(g_face) != 0) | (np.diff(g_key) != 0)) + 1
    bounds = np.concatenate([[0], cut, [len(order)]])
    counts = np.diff(bounds)
    if np.any(counts != 2):
        i = int(bounds[np.flatnonzero(counts != 2)[0]])
        key = int(g_key[i])
        raise BooleanError(f"curve edge {(key // int(span), key % int(span))} borders "
                           f"{int(counts[counts != 2][0])} pieces of face {int(pieces.faces[g_face[i]])}")
    problem = _propagate(piece_label, g_piece[0::2].copy(), g_piece[1::2].copy())
    if problem >= 0:
        raise BooleanError(f"labels of the pieces of face {int(pieces.faces[pieces.face_of[problem]])} contradict")
    unlabelled = np.flatnonzero(piece_label < 0)
    if len(unlabelled):
        raise BooleanError(f"a piece of face {int(pieces.faces[pieces.face_of[unlabelled[0]]])} has no label")
    return face_label, piece_label


@njit(shared=True)
def _label_pieces(gid, start, face_of, n_faces, own_lo, n_own, root, lut, curve_keys, span):
    """The pieces' labels (label_parts): from their own vertices' parts, then flipped across each
    curve side, which borders exactly two pieces of its face. Returns (status, i, key, count,
    labels): status 0, or 1 a piece (i) mixes labels, 2 curve edge `key` borders `count` pieces
    of face i (the first such face and key), 3 piece i's labels contradict, 4 piece i has none."""
    n_pieces = len(start) - 1
    label = np.full(n_pieces, -1, dtype=np.int8)
    for j in range(n_pieces):
        low = 2
        high = -1
        for r in range(start[j], start[j + 1]):
            g = gid[r]
            if own_lo <= g < own_lo + n_own:
                lab = lut[root[g - own_lo]]
                low = min(low, lab)
                high = max(high, lab)
        if high >= 0:
            if low != high:
                return 1, j, 0, 0, label
            label[j] = high
    # the sides on curve segments, grouped by face (a counting sort)
    ent_key = np.empty(len(gid), dtype=np.int64)
    ent_piece = np.empty(len(gid), dtype=np.int64)
    n_ent = 0
    per_face = np.zeros(n_faces + 1, dtype=np.int64)
    for j in range(n_pieces):
        for r in range(start[j], start[j + 1]):
            a = gid[r]
            b = gid[r + 1] if r + 1 < start[j + 1] else gid[start[j]]
            key = min(a, b) * span + max(a, b)
            lo = lower_bound(curve_keys, 0, len(curve_keys), key)
            if lo < len(curve_keys) and curve_keys[lo] == key:
                ent_key[n_ent] = key
                ent_piece[n_ent] = j
                n_ent += 1
                per_face[face_of[j] + 1] += 1
    for f in range(n_faces):
        per_face[f + 1] += per_face[f]
    fill = per_face[:-1].copy()
    by_face = np.empty(n_ent, dtype=np.int64)
    for e in range(n_ent):
        f = face_of[ent_piece[e]]
        by_face[fill[f]] = e
        fill[f] += 1
    p = np.empty(n_ent, dtype=np.int64)
    q = np.empty(n_ent, dtype=np.int64)
    n_pairs = 0
    for f in range(n_faces):
        bad_key = -1
        bad_count = 0
        for x in range(per_face[f], per_face[f + 1]):
            key = ent_key[by_face[x]]
            count = 0
            first = -1
            other = -1
            for y in range(per_face[f], per_face[f + 1]):
                if ent_key[by_face[y]] == key:
                    count += 1
                    if first < 0:
                        first = y
                    elif other < 0:
                        other = y
            if count != 2:
                if bad_key < 0 or key < bad_key:
                    bad_key = key
                    bad_count = count
            elif first == x:  # each pair once, from its first side
                p[n_pairs] = ent_piece[by_face[first]]
                q[n_pairs] = ent_piece[by_face[other]]
                n_pairs += 1
        if bad_key >= 0:
            return 2, f, bad_key, bad_count, label
    problem = _propagate(label, p[:n_pairs], q[:n_pairs])
    if problem >= 0:
        return 3, problem, 0, 0, label
    for j in range(n_pieces):
        if label[j] < 0:
            return 4, j, 0, 0, label
    return 0, 0, 0, 0, label


@njit
def _propagate(label, p, q):
    """Label flips across each curve side: label[q[i]] = 1 - label[p[i]] and back, swept until
    nothing changes. Returns -1, or a piece whose labels contradict."""
    changed = True
    while changed:
        changed = False
        for i in range(len(p)):
            for x, y in ((p[i], q[i]), (q[i], p[i])):
                if label[x] >= 0:
                    want = 1 - label[x]
                    if label[y] < 0:
                        label[y] = want
                        changed = True
                    elif label[y] != want:
                        return y
    return -1


# ----------------------------------------------------------------------------- seeds: the ends of crossed edges

def _vertex_labels(side, et, vertices, faces_other, vertices_other, cr, sequences, vbase, centre, s):
    """Inside (1) / outside (0) label of each endpoint of a crossed edge, from the face that edge
    crosses first as seen from the endpoint: (global ids (k,), labels (k,) int8), one row per
    vertex. sequences : the crossed edges (Pieces.sequences). One kernel (`_edge_end_labels`)."""
    keys, start, items = sequences
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int8)
    # the perturbed points: B's face (3) or B's vertex (1); an int, as everywhere: one specialization
    ids, labels, clash = _edge_end_labels(np.ascontiguousarray(keys, dtype=np.int64), start, items, et.n,
                                          np.ascontiguousarray(cr.face, dtype=np.int64),
                                          np.ascontiguousarray(faces_other, dtype=np.int64),
                                          np.ascontiguousarray(vertices_other), np.ascontiguousarray(vertices),
                                          1 if side == 1 else 3, centre, int(s))
    if clash >= 0:
        raise BooleanError(f"vertex {clash} of {'AB'[side]} is labelled both inside and outside")
    return ids + vbase, labels


@njit(shared=True)
def _edge_end_labels(keys, start, items, n_keys, cross_face, faces_other, VO, V, nb, centre, s):
    """`_vertex_labels`' kernel: each crossed edge's two ends (key = lo * n_keys + hi) against
    the face of the other mesh its first (from lo) and last (from hi) crossing lies on
    (`_behind`), and one label per distinct end (`_endpoint_labels`)."""
    k = len(keys)
    ends = np.empty(2 * k, dtype=np.int64)
    tri = np.empty((2 * k, 3), dtype=np.int64)
    for e in range(k):
        ends[e] = keys[e] // n_keys
        ends[k + e] = keys[e] % n_keys
        first = cross_face[items[start[e]]]
        last = cross_face[items[start[e + 1] - 1]]
        for c in range(3):
            tri[e, c] = faces_other[first, c]
            tri[k + e, c] = faces_other[last, c]
    inside = _behind(VO, tri, V, ends, nb, centre, s)
    return _endpoint_labels(ends, inside, np.int64(V.shape[0]))


def _endpoint_labels_reference(ends, inside):
    """_endpoint_labels with numpy sorts (its reference): (the distinct ends ascending, their
    labels, the lowest end labelled both ways or -1)."""
    order = np.argsort(ends, kind="stable")
    ends, inside = ends[order], inside[order]
    cut = np.concatenate([[True], ends[1:] != ends[:-1]])
    group = np.cumsum(cut) - 1
    lo_lab = np.full(int(cut.sum()), 2, dtype=np.int8)
    np.minimum.at(lo_lab, group, inside)
    hi_lab = np.full(len(lo_lab), -1, dtype=np.int8)
    np.maximum.at(hi_lab, group, inside)
    both = np.flatnonzero(lo_lab != hi_lab)
    return ends[cut], lo_lab, (int(ends[cut][both[0]]) if len(both) else -1)


@njit
def _endpoint_labels(ends, inside, n):
    """The label of each distinct vertex among `ends` (ids below n), which all its rows must
    give alike: (the distinct ends ascending, their labels (int8), the lowest vertex given
    both labels or -1)."""
    label = np.full(n, -1, dtype=np.int8)
    mixed = np.zeros(n, dtype=np.bool_)
    for i in range(len(ends)):
        v = ends[i]
        if label[v] < 0:
            label[v] = inside[i]
        elif label[v] != inside[i]:
            mixed[v] = True
    count = 0
    clash = -1
    for v in range(n):
        if label[v] >= 0:
            count += 1
            if mixed[v] and clash < 0:
                clash = v
    ids = np.empty(count, dtype=np.int64)
    labels = np.empty(count, dtype=np.int8)
    count = 0
    for v in range(n):
        if label[v] >= 0:
            ids[count] = v
            labels[count] = label[v]
            count += 1
    return ids, labels, clash


@njit
def _behind(VO, tri, V, points, nb, centre, s):
    """(k,) int8: 1 where points[i] of V lies behind face tri[i] of VO (a negative perturbed
    orientation), else 0."""
    out = np.zeros(len(points), dtype=np.int8)
    for i in range(len(points)):
        if orient3d_sos_rows(VO, tri[i, 0], VO, tri[i, 1], VO, tri[i, 2], V, points[i], nb, centre, s) < 0:
            out[i] = 1
    return out


def _uncrossed_edges(faces, hit, keys, crossed, base):
    """(k, 2) global ids of the edges of the hit faces that no curve crosses (crossed: the
    sorted keys of the crossed ones): by corner, then by face. Compiled (`_uncrossed_kernel`);
    `_uncrossed_edges_reference` is the numpy version."""
    return _uncrossed_kernel(faces, np.ascontiguousarray(hit, dtype=np.int64), keys.n,
                             np.ascontiguousarray(crossed, dtype=np.int64), np.int64(base))


@njit(shared=True)
def _uncrossed_kernel(faces, hit, n, crossed, base):
    out = np.empty((3 * len(hit), 2), dtype=np.int64)
    count = 0
    for i in range(3):
        for r in range(len(hit)):
            a = faces[hit[r], i]
            b = faces[hit[r], (i + 1) % 3]
            key = min(a, b) * n + max(a, b)
            j = np.searchsorted(crossed, key)
            if j < len(crossed) and crossed[j] == key:
                continue
            out[count, 0] = a + base
            out[count, 1] = b + base
            count += 1
    return out[:count]


def _uncrossed_edges_reference(faces, hit, keys, crossed, base):
    """_uncrossed_edges in numpy (the reference of its kernel)."""
    if len(hit) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    out = []
    for i in range(3):
        free = ~arrays.member(keys.face_edge(hit, i), crossed, pool_sorted=True)
        out.append(np.stack([faces[hit[free], i], faces[hit[free], (i + 1) % 3]], axis=1))
    return np.concatenate(out) + base
