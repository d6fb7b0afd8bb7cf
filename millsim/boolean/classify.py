"""Stage 5: label every triangle of a retriangulated mesh inside or outside the other solid.

Seed paper section 2.2.1, Algorithm 2: vertices of intersected edges are labelled by the face
their edge crosses first (behind it: inside), and labels grow over the mesh's connectivity with
the intersection curves as borders; crossing a curve edge flips the label. A connected part that
no label reaches is classified by one point-in-solid query (ray parity with the perturbed
predicates). Contradicting labels are an internal error.
"""
import numpy as np

from millsim.errors import BooleanError
from millsim.geometry.predicates import orient3d_sos
from millsim.jit import njit


@njit
def _ray_parity(p, q, p_in_b, vo, fo, centre, s):
    """Parity of the crossings of segment p->q (points of one mesh) with the faces of the other."""
    count = 0
    for f in range(len(fo)):
        g0 = vo[fo[f, 0]]
        g1 = vo[fo[f, 1]]
        g2 = vo[fo[f, 2]]
        lo_x = min(g0[0], g1[0], g2[0])
        hi_x = max(g0[0], g1[0], g2[0])
        if hi_x < min(p[0], q[0]) or lo_x > max(p[0], q[0]):
            continue
        for k in (1, 2):
            lo = min(g0[k], g1[k], g2[k])
            hi = max(g0[k], g1[k], g2[k])
            if hi < p[k] or lo > p[k]:
                lo_x = np.inf
        if lo_x == np.inf:
            continue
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


@njit
def _flood(n_tris, nbr, flip, seed_label, out):
    """Propagate labels: nbr (t, 3) neighbour across each edge, flip (t, 3) curve-edge flags.
    seed_label (t,) int8 in {-1 unknown, 0 out, 1 in}. Returns -1 or the triangle of a conflict."""
    stack = np.empty(n_tris, dtype=np.int64)
    for t in range(n_tris):
        out[t] = -1
    for t0 in range(n_tris):
        if seed_label[t0] < 0 or out[t0] >= 0:
            continue
        out[t0] = seed_label[t0]
        top = 0
        stack[top] = t0
        top += 1
        while top > 0:
            top -= 1
            t = stack[top]
            for k in range(3):
                u = nbr[t, k]
                lab = out[t] ^ flip[t, k]
                if out[u] < 0:
                    out[u] = lab
                    stack[top] = u
                    top += 1
                elif out[u] != lab:
                    return t
                if seed_label[u] >= 0 and seed_label[u] != out[u]:
                    return u
    return -1


def neighbours(tris: np.ndarray, n_vertices: int):
    """(t, 3) neighbour across edge k (corner k -> k+1) of every triangle of a closed mesh."""
    t = len(tris)
    start = tris.reshape(-1)
    end = np.roll(tris, -1, axis=1).reshape(-1)
    key = start * np.int64(n_vertices) + end
    twin_key = end * np.int64(n_vertices) + start
    order = np.argsort(key)
    sorted_keys = key[order]
    pos = np.searchsorted(sorted_keys, twin_key)
    pos = np.minimum(pos, len(sorted_keys) - 1)
    if len(sorted_keys) and not np.array_equal(sorted_keys[pos], twin_key):
        raise BooleanError("retriangulated mesh is not closed: an edge has no twin")
    if len(np.unique(key)) != len(key):
        raise BooleanError("retriangulated mesh repeats a directed edge")
    return (order[pos] // 3).reshape(t, 3).astype(np.int64)


def classify(tris, n_vertices, curve_edges, vertex_label, ray_query, own_range):
    """Label (t,) int8: 1 inside the other solid, 0 outside.

    tris : (t, 3) int64 global ids;  curve_edges : set of (i, j), i < j;  vertex_label : dict
    global vertex id -> 0/1;  ray_query : function(global vertex id) -> bool for unreached parts;
    own_range : (lo, hi) global ids of this mesh's own (exact input) vertices.
    """
    n = len(tris)
    nbr = neighbours(tris, n_vertices)
    flip = np.zeros((n, 3), dtype=np.int8)
    if curve_edges:
        ce = np.array(sorted(curve_edges), dtype=np.int64)
        ce_key = ce[:, 0] * np.int64(n_vertices) + ce[:, 1]
        start = tris
        end = np.roll(tris, -1, axis=1)
        key = np.minimum(start, end) * np.int64(n_vertices) + np.maximum(start, end)
        flip = np.isin(key, ce_key).astype(np.int8)
    seed = np.full(n, -1, dtype=np.int8)
    if vertex_label:
        lab_ids = np.array(list(vertex_label.keys()), dtype=np.int64)
        lab_val = np.array(list(vertex_label.values()), dtype=np.int8)
        lookup = np.full(n_vertices, -1, dtype=np.int8)
        lookup[lab_ids] = lab_val
        corner_lab = lookup[tris]
        has = corner_lab.max(axis=1)
        seed = np.where(has >= 0, has, -1).astype(np.int8)
        conflict = (corner_lab.min(axis=1) == 0) & (has == 1)
        if np.any(conflict):
            raise BooleanError("a triangle has vertices labelled both inside and outside")
    out = np.empty(n, dtype=np.int8)
    bad = _flood(n, nbr, flip, seed, out)
    if bad >= 0:
        raise BooleanError(f"inside/outside labels contradict at triangle {bad}")
    while np.any(out < 0):
        open_tris = np.flatnonzero(out < 0)
        own = (tris[open_tris] >= own_range[0]) & (tris[open_tris] < own_range[1])
        row = int(np.flatnonzero(own.any(axis=1))[0])
        t0 = int(open_tris[row])
        vid = int(tris[t0, int(np.flatnonzero(own[row])[0])])
        seed[t0] = 1 if ray_query(vid) else 0
        bad = _flood(n, nbr, flip, seed, out)
        if bad >= 0:
            raise BooleanError(f"inside/outside labels contradict at triangle {bad}")
    return out
