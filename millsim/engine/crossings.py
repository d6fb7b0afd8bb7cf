"""Stage 3: edge-face crossings, each decided once, and the intersection segment of each face pair.

Notation (after Manifold): P = A, Q = B; a crossing is an edge of one mesh through a face of the
other. `kind` 0: edge of A through face of B; 1: edge of B through face of A. Every decision is an
exact perturbed orientation (`orient3d_sos`, B perturbed), so the crossings of a face pair number
0 or 2 and the intersection curves close by construction.
"""
from dataclasses import dataclass

import numpy as np
from numba import carray, types

from millsim.compile.jit import leaf, njit, shared_entry, stack_doubles
from millsim.errors import BooleanError
from millsim.geometry.check import _face_planes
from millsim.geometry.predicates import (
    EPS,
    O3D_ERRBOUND,
    VECTOR,
    _expansion_sum,
    orient3d_expansion_in,
    orient3d_leaf,
    orient3d_sos_rows,
    orient3d_sos_rows_tie,
)
from millsim.geometry.spatial import stable_order


@leaf(literal=True, inlined=True)  # nb stays a constant: orient3d_sos_rows_tie folds its branches on it
def _plane_sides(T, planes, f, t0, t1, t2, W, p0, p1, p2, nb, centre, s, out, r):
    """out[r, k] = orient3d_sos_rows(T, t0, T, t1, T, t2, W, pk, nb, centre, s) for the three
    points pk of W against triangle f = t0 t1 t2 of T: the static filter with the triangle's
    minors computed once per face (`check._face_planes`; the determinant expanded along the
    point's row: the same kind of sum of three products of a difference and a 2x2 minor, so the
    same error bound), and orient3d_sos_rows_tie for a sign the filter cannot certify. Inlined
    into the pairs' loop."""
    ax, ay, az = T[t0, 0], T[t0, 1], T[t0, 2]
    mx, my, mz = planes[f, 0], planes[f, 1], planes[f, 2]
    px, py, pz = planes[f, 3], planes[f, 4], planes[f, 5]
    for k in range(3):
        q = p0 if k == 0 else (p1 if k == 1 else p2)
        wx, wy, wz = W[q, 0] - ax, W[q, 1] - ay, W[q, 2] - az
        det = wx * mx + wy * my + wz * mz
        bound = O3D_ERRBOUND * (abs(wx) * px + abs(wy) * py + abs(wz) * pz)
        if det > bound:
            out[r, k] = 1
        elif det < -bound:
            out[r, k] = -1
        else:
            out[r, k] = orient3d_sos_rows_tie(T, t0, T, t1, T, t2, W, q, nb, centre, s)


@njit(shared=True)
def _pair_crossings(va, fa_all, vb, fb_all, pairs, centre, s):
    """For each candidate pair, the crossings it has (0 or 2; -1 marks a failure).

    Returns out (k, 5): n, kind1, local edge 1, kind2, local edge 2; and the vertex sides
    side_a (k, 3): side of A's corners against B's face, side_b (k, 3) the converse.
    """
    k = len(pairs)
    out = np.zeros((k, 5), dtype=np.int64)
    side_a = np.zeros((k, 3), dtype=np.int8)
    side_b = np.zeros((k, 3), dtype=np.int8)
    ee = np.zeros((3, 3), dtype=np.int8)
    planes_a = _face_planes(va, fa_all)  # every face's minors once, not once per pair
    planes_b = _face_planes(vb, fb_all)
    for r in range(k):
        fa = pairs[r, 0]
        fb = pairs[r, 1]
        i0, i1, i2 = fa_all[fa, 0], fa_all[fa, 1], fa_all[fa, 2]
        j0, j1, j2 = fb_all[fb, 0], fb_all[fb, 1], fb_all[fb, 2]
        _plane_sides(vb, planes_b, fb, j0, j1, j2, va, i0, i1, i2, 3, centre, s, side_a, r)
        sa0, sa1, sa2 = side_a[r, 0], side_a[r, 1], side_a[r, 2]
        if sa0 == sa1 and sa1 == sa2:
            continue
        _plane_sides(va, planes_a, fa, i0, i1, i2, vb, j0, j1, j2, 1, centre, s, side_b, r)
        sb0, sb1, sb2 = side_b[r, 0], side_b[r, 1], side_b[r, 2]
        if sb0 == sb1 and sb1 == sb2:
            continue
        for i in range(3):
            for j in range(3):
                ee[i, j] = 0
        n = 0
        for i in range(3):
            pi = fa_all[fa, i]
            pj = fa_all[fa, (i + 1) % 3]
            if side_a[r, i] == side_a[r, (i + 1) % 3]:
                continue
            same = True
            first = 0
            for j in range(3):
                if ee[i, j] == 0:
                    ee[i, j] = orient3d_sos_rows(va, pi, va, pj, vb, fb_all[fb, j], vb, fb_all[fb, (j + 1) % 3],
                                                 2, centre, s)
                if j == 0:
                    first = ee[i, j]
                elif ee[i, j] != first:
                    same = False
                    break
            if same and first != 0:
                if n < 2:
                    out[r, 1 + 2 * n] = 0
                    out[r, 2 + 2 * n] = i
                n += 1
        for j in range(3):
            if side_b[r, j] == side_b[r, (j + 1) % 3]:
                continue
            qj = fb_all[fb, j]
            qk = fb_all[fb, (j + 1) % 3]
            same = True
            first = 0
            for i in range(3):
                if ee[i, j] == 0:
                    ee[i, j] = orient3d_sos_rows(va, fa_all[fa, i], va, fa_all[fa, (i + 1) % 3], vb, qj, vb, qk,
                                                 2, centre, s)
                if i == 0:
                    first = ee[i, j]
                elif ee[i, j] != first:
                    same = False
                    break
            if same and first != 0:
                if n < 2:
                    out[r, 1 + 2 * n] = 1
                    out[r, 2 + 2 * n] = j
                n += 1
        out[r, 0] = n if (n == 0 or n == 2) else -1
    return out, side_a, side_b


# crossings whose parameter is less certain than this are recomputed from exact determinants
ACCURATE_T = 2.0 ** -40


@leaf
def _expansion_value(e, n):
    total = 0.0
    for i in range(n):
        total += e[i]
    return total


@leaf
def _exact_parameter(a, b, c, p, q):
    """t = O(p) / (O(p) - O(q)) from exact orientations, rounded once (the expansions on the
    stack)."""
    ep = stack_doubles(96)
    eq = stack_doubles(96)
    diff = stack_doubles(192)
    n_p = orient3d_expansion_in(a, b, c, p, ep)
    n_q = orient3d_expansion_in(a, b, c, q, eq)
    for i in range(n_q):
        eq[i] = -eq[i]
    n_d = _expansion_sum(ep, n_p, eq, n_q, diff)
    den = _expansion_value(diff, n_d)
    if den == 0.0:
        return 0.5
    return _expansion_value(ep, n_p) / den


@shared_entry("millsim_exact_parameter", types.float64(VECTOR, VECTOR, VECTOR, VECTOR, VECTOR))
def _exact_parameter_shared(a, b, c, p, q):
    """`_exact_parameter`, compiled once (jit.shared_entry)."""
    return _exact_parameter(carray(a, 3), carray(b, 3), carray(c, 3), carray(p, 3), carray(q, 3))


@njit
def _crossing_points(p, q, sp, fv, tri_of_cross):
    """Positions of the crossings: point where segment p->q meets the (unperturbed) plane of the
    triangle. p, q, tri (k, 3) float64 arrays; sp (k,) exact-zero flags are not needed: t is clamped."""
    k = len(p)
    pts = np.empty((k, 3))
    ts = np.empty(k)
    terr = np.empty(k)
    for r in range(k):
        a = fv[tri_of_cross[r, 0]]
        b = fv[tri_of_cross[r, 1]]
        c = fv[tri_of_cross[r, 2]]
        t, err = _edge_parameter(a, b, c, p[r], q[r])
        ts[r] = t
        terr[r] = err
        for k3 in range(3):
            pts[r, k3] = p[r, k3] + t * (q[r, k3] - p[r, k3])
        if t == 0.0:
            pts[r] = p[r]
        elif t == 1.0:
            pts[r] = q[r]
        # A plane normal to an axis (all three corners share that coordinate exactly) holds
        # the crossing exactly: keep it on the plane, so chained cuts see exact coplanarity.
        for k3 in range(3):
            if a[k3] == b[k3] and b[k3] == c[k3]:
                pts[r, k3] = a[k3]
    return pts, ts, terr


@leaf
def _edge_parameter(a, b, c, p, q):
    """(t, error bound of t) where segment p->q meets the plane of triangle a b c (rows of
    float64 arrays; see _crossing_points)."""
    nx = (b[1] - a[1]) * (c[2] - a[2]) - (b[2] - a[2]) * (c[1] - a[1])
    ny = (b[2] - a[2]) * (c[0] - a[0]) - (b[0] - a[0]) * (c[2] - a[2])
    nz = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    dp = nx * (p[0] - a[0]) + ny * (p[1] - a[1]) + nz * (p[2] - a[2])
    dq = nx * (q[0] - a[0]) + ny * (q[1] - a[1]) + nz * (q[2] - a[2])
    ax_ = abs((b[1] - a[1]) * (c[2] - a[2])) + abs((b[2] - a[2]) * (c[1] - a[1]))
    ay_ = abs((b[2] - a[2]) * (c[0] - a[0])) + abs((b[0] - a[0]) * (c[2] - a[2]))
    az_ = abs((b[0] - a[0]) * (c[1] - a[1])) + abs((b[1] - a[1]) * (c[0] - a[0]))
    ep = O3D_ERRBOUND * (ax_ * abs(p[0] - a[0]) + ay_ * abs(p[1] - a[1]) + az_ * abs(p[2] - a[2]))
    eq = O3D_ERRBOUND * (ax_ * abs(q[0] - a[0]) + ay_ * abs(q[1] - a[1]) + az_ * abs(q[2] - a[2]))
    denom = dp - dq
    err = np.inf
    if orient3d_leaf(a, b, c, p) == 0:
        t = 0.0
        err = 0.0
    elif orient3d_leaf(a, b, c, q) == 0:
        t = 1.0
        err = 0.0
    else:
        t = 0.5 if denom == 0.0 else dp / denom
        # a bound on the error of t from the bounds on dp and dq (their signs are opposite)
        mp, mq = abs(dp), abs(dq)
        if mp > ep and mq > eq:
            lo_t = (mp - ep) / (mp + ep + mq + eq)
            hi_t = (mp + ep) / (mp - ep + mq - eq)
            err = max(hi_t - t, t - lo_t) + 4.0 * EPS
    if err > ACCURATE_T:
        # ill-conditioned (edge nearly parallel to the plane): the float determinants are
        # mostly rounding, so take them exactly and round t once
        t = _exact_parameter_shared(a, b, c, p, q)
        err = 4.0 * EPS
    if t < 0.0:
        t = 0.0
    elif t > 1.0:
        t = 1.0
    return t, err


@njit(shared=True)
def _crossing_geometry(kind, edge, face, va, fa, vb, fb, n_a, n_b, centre, s):
    """For each crossing (kind, edge key, face), its point, t, t_err and first-order motion
    d_eps, d_tau: _crossing_points and crossing_motion in one pass, read from the meshes."""
    c = len(kind)
    point = np.empty((c, 3))
    ts = np.empty(c)
    terr = np.empty(c)
    d_eps = np.empty((c, 3))
    d_tau = np.empty((c, 3))
    for r in range(c):
        e, f = edge[r], face[r]
        if kind[r] == 0:
            _crossing_row(r, True, va, e // n_a, e % n_a, vb, fb[f, 0], fb[f, 1], fb[f, 2], centre, s,
                          point, ts, terr, d_eps, d_tau)
        else:
            _crossing_row(r, False, vb, e // n_b, e % n_b, va, fa[f, 0], fa[f, 1], fa[f, 2], centre, s,
                          point, ts, terr, d_eps, d_tau)
    return point, ts, terr, d_eps, d_tau


@leaf
def _crossing_row(r, of_a, E, ip, iq, T, i0, i1, i2, centre, s, point, ts, terr, d_eps, d_tau):
    """Row r of `_crossing_geometry`: the crossing of edge E[ip] -> E[iq] of A's mesh (of_a)
    or B's with face T[i0] T[i1] T[i2] of the other. A leaf: the row views it takes cost no
    reference counts (in the kernel's loop they were most of its time)."""
    p, q = E[ip], E[iq]
    t0, t1, t2 = T[i0], T[i1], T[i2]
    t, err = _edge_parameter(t0, t1, t2, p, q)
    ts[r] = t
    terr[r] = err
    for k in range(3):
        point[r, k] = p[k] + t * (q[k] - p[k])
    if t == 0.0:
        point[r, 0], point[r, 1], point[r, 2] = p[0], p[1], p[2]
    elif t == 1.0:
        point[r, 0], point[r, 1], point[r, 2] = q[0], q[1], q[2]
    for k in range(3):  # an axis-normal plane holds the crossing exactly (_crossing_points)
        if t0[k] == t1[k] and t1[k] == t2[k]:
            point[r, k] = t0[k]
    # crossing_motion
    ax, ay, az = t1[0] - t0[0], t1[1] - t0[1], t1[2] - t0[2]
    bx, by, bz = t2[0] - t0[0], t2[1] - t0[1], t2[2] - t0[2]
    nx = ay * bz - az * by
    ny = az * bx - ax * bz
    nz = ax * by - ay * bx
    ou = nx * (p[0] - t0[0]) + ny * (p[1] - t0[1]) + nz * (p[2] - t0[2])
    ov = nx * (q[0] - t0[0]) + ny * (q[1] - t0[1]) + nz * (q[2] - t0[2])
    oc = nx * (centre[0] - t0[0]) + ny * (centre[1] - t0[1]) + nz * (centre[2] - t0[2])
    nd = nx * DELTA[0] + ny * DELTA[1] + nz * DELTA[2]
    denom = ou - ov
    if denom == 0.0:
        denom = 1.0
    rate = s * oc / denom
    for k in range(3):
        if of_a:
            d_eps[r, k] = rate * (q[k] - p[k])
            d_tau[r, k] = (-nd / denom) * (q[k] - p[k])
        else:
            d_eps[r, k] = s * (point[r, k] - centre[k]) - rate * (q[k] - p[k])
            d_tau[r, k] = DELTA[k]


@dataclass
class Crossings:
    """All crossings of an A-B pair and the face-pair segments between them.

    kind   : (c,) int8   0: edge of A through face of B, 1: edge of B through face of A
    edge   : (c,) int64  edge key in its own mesh (topology.EdgeKeys)
    face   : (c,) int64  face id in the other mesh
    point  : (c, 3) float64 position (limit of the perturbed crossing)
    t      : (c,) float64 parameter along the edge, from its lower vertex id to the higher
    t_err  : (c,) float64 bound on the error of t (inf when the crossing is ill-conditioned)
    seg_fa, seg_fb : (s,) int64 face pairs that intersect;  seg : (s, 2) int64 crossing ids
    d_eps, d_tau : (c, 3) float64 first-order motion of each crossing under the homothety and
                   the translation of the perturbation (used only to break ties in the limit
                   geometry when triangulating)
    """

    kind: np.ndarray
    edge: np.ndarray
    face: np.ndarray
    point: np.ndarray
    t: np.ndarray
    seg_fa: np.ndarray
    seg_fb: np.ndarray
    seg: np.ndarray
    d_eps: np.ndarray = None
    d_tau: np.ndarray = None
    t_err: np.ndarray = None


@njit
def _end_keys(out, pairs, fa, fb, na, nb):
    """The crossing keys (kind, edge key, face) of both ends of each face pair's segment, for
    the pairs that cross (out[:, 0] == 2): (those pairs' rows, keys (2k, 3) int64, whether the
    keys fit in one int64 as (kind << 62) | (edge << face_bits) | face, face_bits)."""
    n_hit = 0
    for r in range(out.shape[0]):
        if out[r, 0] == 2:
            n_hit += 1
    hit = np.empty(n_hit, dtype=np.int64)
    flat = np.empty((2 * n_hit, 3), dtype=np.int64)
    i = 0
    top_edge = 0
    top_face = 0
    for r in range(out.shape[0]):
        if out[r, 0] != 2:
            continue
        hit[i] = r
        for end in range(2):
            kind = out[r, 1 + 2 * end]
            local = out[r, 2 + 2 * end]
            if kind == 0:
                a, b = fa[pairs[r, 0], local], fa[pairs[r, 0], (local + 1) % 3]
                edge = min(a, b) * na + max(a, b)
                face = pairs[r, 1]
            else:
                a, b = fb[pairs[r, 1], local], fb[pairs[r, 1], (local + 1) % 3]
                edge = min(a, b) * nb + max(a, b)
                face = pairs[r, 0]
            flat[2 * i + end, 0] = kind
            flat[2 * i + end, 1] = edge
            flat[2 * i + end, 2] = face
            top_edge = max(top_edge, edge)
            top_face = max(top_face, face)
        i += 1
    face_bits = 1
    while (np.int64(1) << face_bits) <= top_face:
        face_bits += 1
    edge_bits = 1
    while (np.int64(1) << edge_bits) <= top_edge:
        edge_bits += 1
    return hit, flat, face_bits + edge_bits <= 62, face_bits


@njit
def _distinct_keys(flat, order):
    """The distinct rows of flat taken in `order` (sorted), as (kind int8, edge, face), and
    each segment end's index among them, (k, 2)."""
    n = flat.shape[0]
    inverse = np.empty(n, dtype=np.int64)
    count = 0
    for j in range(n):
        r = order[j]
        if j > 0:
            p = order[j - 1]
            if flat[r, 0] != flat[p, 0] or flat[r, 1] != flat[p, 1] or flat[r, 2] != flat[p, 2]:
                count += 1
        inverse[r] = count
    m = count + 1 if n else 0
    kind = np.empty(m, dtype=np.int8)
    edge = np.empty(m, dtype=np.int64)
    face = np.empty(m, dtype=np.int64)
    for r in range(n):
        u = inverse[r]
        kind[u] = flat[r, 0]
        edge[u] = flat[r, 1]
        face[u] = flat[r, 2]
    return kind, edge, face, inverse.reshape(-1, 2)


@njit(shared=True)
def _crossing_keys(out, pairs, fa, fb, na, nb):
    """find_crossings' steps after `_pair_crossings`, in one kernel: (the first pair whose
    crossings are inconsistent or -1, the crossing pairs' rows, and kind, edge, face, seg as
    `_distinct_keys` gives them in the order of the combined keys). kind, edge, face and seg
    are empty when the keys do not fit in one int64 (the caller sorts them lexicographically)."""
    for r in range(out.shape[0]):
        if out[r, 0] < 0:
            return (r, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int8), np.zeros(0, dtype=np.int64),
                    np.zeros(0, dtype=np.int64), np.zeros((0, 2), dtype=np.int64))
    hit, flat, fits, face_bits = _end_keys(out, pairs, fa, fb, na, nb)
    if not fits:
        return (-1, hit, np.zeros(0, dtype=np.int8), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64),
                np.zeros((0, 2), dtype=np.int64))
    combined = np.empty(flat.shape[0], dtype=np.int64)
    for r in range(flat.shape[0]):
        combined[r] = (flat[r, 0] << np.int64(62)) | (flat[r, 1] << np.int64(face_bits)) | flat[r, 2]
    kind, edge, face, seg = _distinct_keys(flat, stable_order(combined))
    return -1, hit, kind, edge, face, seg


def segment_keys_reference(out, pairs, ea, eb):
    """The distinct crossings of the segments in numpy, the reference of _end_keys and
    _distinct_keys: (the crossing pairs' rows, kind, edge, face, seg)."""
    hit = np.flatnonzero(out[:, 0] == 2)
    pairs_hit = pairs[hit]
    rec = out[hit]
    keys = np.empty((len(hit), 2, 3), dtype=np.int64)
    for end in range(2):
        kind = rec[:, 1 + 2 * end]
        local = rec[:, 2 + 2 * end]
        edge_a = ea.face_edge(pairs_hit[:, 0], local)
        edge_b = eb.face_edge(pairs_hit[:, 1], local)
        keys[:, end, 0] = kind
        keys[:, end, 1] = np.where(kind == 0, edge_a, edge_b)
        keys[:, end, 2] = np.where(kind == 0, pairs_hit[:, 1], pairs_hit[:, 0])
    flat = keys.reshape(-1, 3)
    order = np.lexsort((flat[:, 2], flat[:, 1], flat[:, 0]))
    ordered = flat[order]
    first = np.concatenate([[True], np.any(ordered[1:] != ordered[:-1], axis=1)]) if len(flat) else np.zeros(0, bool)
    uniq = ordered[first]
    inverse = np.empty(len(flat), dtype=np.int64)
    inverse[order] = np.cumsum(first) - 1
    return hit, uniq[:, 0].astype(np.int8), uniq[:, 1], uniq[:, 2], inverse.reshape(-1, 2)


def find_crossings(va, fa, ea, vb, fb, eb, pairs, centre, s) -> Crossings:
    """Stage 3 for candidate pairs (k, 2) of (face of A, face of B)."""
    out, _, _ = _pair_crossings(va, fa, vb, fb, pairs, centre, s)
    fa, fb = np.ascontiguousarray(fa), np.ascontiguousarray(fb)
    # the distinct keys in lexicographic order (as np.unique(axis=0) gives them, without its
    # structured-dtype sort) and each segment end's index among them: one kernel when
    # (kind, edge, face) fit in one int64 key, which sorts alike
    bad, hit, kind, edge, face, seg = _crossing_keys(out, pairs, fa, fb, ea.n, eb.n)
    if bad >= 0:
        raise BooleanError(f"inconsistent crossings for face pair A{pairs[bad, 0]} / B{pairs[bad, 1]}")
    if len(kind) == 0 and len(hit):  # too many ids for one key
        hit, flat, _, _ = _end_keys(out, pairs, fa, fb, ea.n, eb.n)
        kind, edge, face, seg = _distinct_keys(flat, np.lexsort((flat[:, 2], flat[:, 1], flat[:, 0])))
    pairs_hit = pairs[hit]
    point, t, t_err, d_eps, d_tau = _crossing_geometry(kind, edge, face, va, fa, vb, fb, ea.n, eb.n, centre,
                                                       np.float64(s))
    return Crossings(kind, edge, face, point, t, pairs_hit[:, 0].copy(), pairs_hit[:, 1].copy(), seg,
                     d_eps, d_tau, t_err)


def crossing_geometry_reference(kind, edge, face, va, fa, ea, vb, fb, eb, centre, s):
    """_crossing_geometry in numpy and the per-row kernel _crossing_points (the reference)."""
    lo_a, hi_a = ea.ends(np.where(kind == 0, edge, 0))
    lo_b, hi_b = eb.ends(np.where(kind == 1, edge, 0))
    p = np.where((kind == 0)[:, None], va[lo_a], vb[lo_b])
    q = np.where((kind == 0)[:, None], va[hi_a], vb[hi_b])
    both_v = np.concatenate([va, vb])
    tri = np.where((kind == 0)[:, None], fb[np.where(kind == 0, face, 0)] + len(va),
                   fa[np.where(kind == 1, face, 0)])
    point, t, t_err = _crossing_points(p, q, None, both_v, tri)
    d_eps, d_tau = crossing_motion(kind, p, q, point, both_v[tri], centre, s)
    return point, t, t_err, d_eps, d_tau


# The translation direction delta = (1, eta, eta^2) made concrete for tie-breaking geometry.
DELTA = np.array([1.0, 2.0 ** -10, 2.0 ** -20])


def crossing_motion(kind, p, q, point, tri, centre, s):
    """d point / d eps and d point / d tau of every crossing (see predicates.py).

    kind (c,), p, q, point (c, 3), tri (c, 3, 3), centre (3,)  ->  two (c, 3) float64 arrays.
    Edge of A through face g of B: the plane of g moves by s*O_g(centre) per eps and by
    -n.delta per tau. Edge of B through face f of A: the edge's points move too.
    """
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ou = np.einsum("ij,ij->i", n, p - tri[:, 0])
    ov = np.einsum("ij,ij->i", n, q - tri[:, 0])
    oc = np.einsum("ij,ij->i", n, centre[None, :] - tri[:, 0])
    nd = n @ DELTA
    denom = ou - ov
    denom = np.where(denom == 0.0, 1.0, denom)
    edge_vec = q - p
    a_edge = (kind == 0)[:, None]
    d_eps = np.where(a_edge, (s * oc / denom)[:, None] * edge_vec,
                     s * (point - centre[None, :]) - (s * oc / denom)[:, None] * edge_vec)
    d_tau = np.where(a_edge, (-nd / denom)[:, None] * edge_vec, np.broadcast_to(DELTA, point.shape))
    return d_eps, d_tau
