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

from millsim.boolean.topology import vertex_components
from millsim.errors import BooleanError
from millsim.geometry.predicates import orient3d_sos
from millsim.jit import njit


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

    def root_label(r):
        lab = comp.get(r)
        if lab is None:
            lab = 1 if ray_query(r + own_lo) else 0
            comp[r] = lab
        return lab

    face_label = np.full(len(faces), -1, dtype=np.int8)
    kept = np.flatnonzero(keep)
    # pieces: from their own vertices, else across curve segments of the same face
    sizes = np.diff(pieces.start)
    gid = pieces.row_gid[pieces.rows]
    piece_of = np.repeat(np.arange(len(pieces)), sizes)
    own = (gid >= own_lo) & (gid < own_lo + n_own)
    own_roots = root[gid[own] - own_lo]
    face_roots = root[faces[kept, 0] - own_lo] if len(kept) else np.zeros(0, dtype=np.int64)
    for r in arrays.unique(np.concatenate([face_roots, own_roots])).tolist():
        root_label(r)
    lut = np.full(n_own, -1, dtype=np.int8)
    for r, lab in comp.items():
        lut[r] = lab
    face_label[kept] = lut[face_roots]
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
