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
from collections import defaultdict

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


def label_parts(faces, own_lo, n_own, hit, uncrossed, seeds, pieces, curve_edges, ray_query):
    """Inside (1) / outside (0) labels of the unchanged faces and of the pieces of one mesh.

    faces     : (m, 3) int64 this mesh's faces in global ids (own vertices own_lo .. own_lo+n_own)
    hit       : (h,) int64 faces replaced by pieces
    uncrossed : (k, 2) int64 global ids of the edges of hit faces that no curve crosses
    seeds     : dict global vertex id -> label, from the crossed edges
    pieces    : list of (polygon ids, plane, face)
    curve_edges : set of (i, j), i < j, global ids
    ray_query : function(global vertex id) -> bool, for parts no label reaches
    Returns (face_label (m,) int8 with -1 on hit faces, piece_label list of int).
    """
    keep = np.ones(len(faces), dtype=np.bool_)
    keep[hit] = False
    links = np.concatenate([faces[keep], np.stack([uncrossed[:, 0], uncrossed[:, 1], uncrossed[:, 1]], axis=1)
                            if len(uncrossed) else np.zeros((0, 3), dtype=np.int64)]) - own_lo
    root = vertex_components(links, n_own, np.ones(len(links), dtype=np.bool_))
    comp = {}
    for gid, lab in seeds.items():
        r = int(root[gid - own_lo])
        if comp.setdefault(r, lab) != lab:
            raise BooleanError(f"labels contradict in the part of vertex {gid}")

    def vertex_label(gid):
        r = int(root[gid - own_lo])
        lab = comp.get(r)
        if lab is None:
            lab = 1 if ray_query(r + own_lo) else 0
            comp[r] = lab
        return lab

    face_label = np.full(len(faces), -1, dtype=np.int8)
    kept = np.flatnonzero(keep)
    if len(kept):
        roots = root[faces[kept, 0] - own_lo]
        for r in arrays.unique(roots):
            vertex_label(int(r) + own_lo)
        lut = np.full(n_own, -1, dtype=np.int8)
        for r, lab in comp.items():
            lut[r] = lab
        face_label[kept] = lut[roots]
    # pieces: from their own vertices, else across curve segments of the same face
    piece_label = [-1] * len(pieces)
    by_face = defaultdict(list)
    for k, (poly, _, f) in enumerate(pieces):
        by_face[f].append(k)
        own = [v for v in poly if own_lo <= v < own_lo + n_own]
        if own:
            labs = {vertex_label(v) for v in own}
            if len(labs) != 1:
                raise BooleanError(f"a piece of face {f} has vertices inside and outside")
            piece_label[k] = labs.pop()
    for f, ks in by_face.items():
        sides = defaultdict(list)
        for k in ks:
            poly = pieces[k][0]
            for i in range(len(poly)):
                a, b = poly[i], poly[(i + 1) % len(poly)]
                e = (a, b) if a < b else (b, a)
                if e in curve_edges:
                    sides[e].append(k)
        changed = True
        while changed:
            changed = False
            for e, ps in sides.items():
                if len(ps) != 2:
                    raise BooleanError(f"curve edge {e} borders {len(ps)} pieces of face {f}")
                p, q = ps
                for x, y in ((p, q), (q, p)):
                    if piece_label[x] >= 0:
                        want = 1 - piece_label[x]
                        if piece_label[y] < 0:
                            piece_label[y] = want
                            changed = True
                        elif piece_label[y] != want:
                            raise BooleanError(f"labels of the pieces of face {f} contradict")
        if any(piece_label[k] < 0 for k in ks):
            raise BooleanError(f"a piece of face {f} has no label")
    return face_label, piece_label
