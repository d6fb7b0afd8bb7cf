"""Exact geometric predicates: adaptive orient2d / orient3d and the symbolic perturbation rule.

Every topological decision of the Boolean engine is the sign of one of these functions. They use a
floating-point filter first (Shewchuk's static error bound on the permanent) and fall back to exact
expansion arithmetic (sums of non-overlapping doubles) when the filter cannot decide. No fastmath.

Conventions
-----------
orient3d(a, b, c, d) = det[b - a, c - a, d - a]: positive when d lies on the side the normal
(b - a) x (c - a) points to, i.e. in front of a counter-clockwise face abc.
orient2d(a, b, c) = det[b - a, c - a]: positive when a, b, c turn counter-clockwise.

Symbolic perturbation (`orient3d_sos`)
--------------------------------------
The Boolean engine perturbs the points of the second operand B, never those of A:

    p'(eps) = p + eps * s * (p - centre) + tau * delta,      1 >> eps >> tau > 0

the first term a homothety of B about `centre` (s = +1 grows B, s = -1 shrinks it: union and
difference grow B so that touching faces merge and coplanar faces are cut through, intersection
shrinks it so that touching faces separate), the second a translation along the lexicographic
direction delta = (1, eta, eta**2). The sign of the perturbed determinant is the sign of the first
non-zero coefficient in that order. For every question the engine asks (a point against a plane,
an edge against an edge of a face its line crosses) one of the coefficients is non-zero, so the
perturbed configuration is in general position, and since it is one real configuration all
decisions are mutually consistent.
"""
import numpy as np

#: The domain of the exact predicates: every coordinate is 0 or has a magnitude in
#: [MIN_MAGNITUDE, MAX_MAGNITUDE]. Inside it no product of the expansion arithmetic underflows or
#: overflows, so the signs are exact; the Boolean engine rejects meshes outside it (InputError).
MIN_MAGNITUDE = 2.0 ** -200
MAX_MAGNITUDE = 2.0 ** 200

from numba import carray, types

from millsim.compile.jit import inner, leaf, njit, shared_entry, stack_doubles

EPS = 2.0 ** -53
SPLITTER = 2.0 ** 27 + 1.0
O3D_ERRBOUND = (7.0 + 56.0 * EPS) * EPS
O2D_ERRBOUND = (3.0 + 16.0 * EPS) * EPS
EXPANSION_CAPACITY = 256

# ---------------------------------------------------------------- error-free transformations


@njit(inline="always")
def _two_sum(a, b):
    x = a + b
    bv = x - a
    av = x - bv
    return x, (a - av) + (b - bv)


@njit(inline="always")
def _split(a):
    c = SPLITTER * a
    hi = c - (c - a)
    return hi, a - hi


@njit(inline="always")
def _two_product(a, b):
    x = a * b
    ahi, alo = _split(a)
    bhi, blo = _split(b)
    err = x - ahi * bhi - alo * bhi - ahi * blo
    return x, alo * blo - err


@leaf
def _expansion_sum(e, elen, f, flen, h):
    """h = e + f (Shewchuk's fast_expansion_sum_zeroelim). Returns the length of h."""
    if elen == 0:
        for i in range(flen):
            h[i] = f[i]
        return flen
    if flen == 0:
        for i in range(elen):
            h[i] = e[i]
        return elen
    ei = 0
    fi = 0
    enow = e[0]
    fnow = f[0]
    if (fnow > enow) == (fnow > -enow):
        q = enow
        ei += 1
    else:
        q = fnow
        fi += 1
    hi = 0
    if ei < elen and fi < flen:
        enow = e[ei]
        fnow = f[fi]
        if (fnow > enow) == (fnow > -enow):
            qnew = enow + q
            hh = q - (qnew - enow)
            ei += 1
        else:
            qnew = fnow + q
            hh = q - (qnew - fnow)
            fi += 1
        q = qnew
        if hh != 0.0:
            h[hi] = hh
            hi += 1
        while ei < elen and fi < flen:
            enow = e[ei]
            fnow = f[fi]
            if (fnow > enow) == (fnow > -enow):
                q, hh = _two_sum(q, enow)
                ei += 1
            else:
                q, hh = _two_sum(q, fnow)
                fi += 1
            if hh != 0.0:
                h[hi] = hh
                hi += 1
    while ei < elen:
        q, hh = _two_sum(q, e[ei])
        ei += 1
        if hh != 0.0:
            h[hi] = hh
            hi += 1
    while fi < flen:
        q, hh = _two_sum(q, f[fi])
        fi += 1
        if hh != 0.0:
            h[hi] = hh
            hi += 1
    if q != 0.0 or hi == 0:
        h[hi] = q
        hi += 1
    return hi


@leaf
def _scale_expansion(e, elen, b, h):
    """h = b * e (Shewchuk's scale_expansion_zeroelim). Returns the length of h."""
    if elen == 0 or b == 0.0:
        return 0
    q, hh = _two_product(e[0], b)
    hi = 0
    if hh != 0.0:
        h[hi] = hh
        hi += 1
    for i in range(1, elen):
        p1, p0 = _two_product(e[i], b)
        s, hh = _two_sum(q, p0)
        if hh != 0.0:
            h[hi] = hh
            hi += 1
        q, hh = _two_sum(p1, s)  # fast_two_sum is valid here, two_sum is safe
        if hh != 0.0:
            h[hi] = hh
            hi += 1
    if q != 0.0 or hi == 0:
        h[hi] = q
        hi += 1
    return hi


@njit(inline="always")
def _expansion_sign(e, elen):
    # The most significant component is the last one (zero-eliminated, increasing magnitude).
    for i in range(elen - 1, -1, -1):
        if e[i] > 0.0:
            return 1
        if e[i] < 0.0:
            return -1
    return 0


@leaf
def _minor_expansion(px, py, qx, qy, out, scratch):
    """out = px*qy - py*qx exactly; returns its length (<= 4). scratch: 4 doubles."""
    a1, a0 = _two_product(px, qy)
    b1, b0 = _two_product(py, qx)
    # each two-product is an expansion already (the rounding error is the small part)
    scratch[0] = a0
    scratch[1] = a1
    scratch[2] = -b0
    scratch[3] = -b1
    return _expansion_sum(scratch[0:2], 2, scratch[2:4], 2, out)


#: Doubles of scratch space `_det3_expansion` needs.
DET3_SCRATCH = 64
#: Doubles of `_orient3d_exact`'s buffer: a 24-component expansion and the scratch.
_DET3_BUFFER = 24 + DET3_SCRATCH


@leaf
def _det3_expansion(px, py, pz, qx, qy, qz, rx, ry, rz, out, scratch):
    """out = det[p; q; r] = p . (q x r) exactly; returns its length (<= 24).
    scratch: DET3_SCRATCH doubles (the expansion arithmetic allocates nothing)."""
    pair = scratch[0:4]
    m = scratch[4:8]
    t = scratch[8:16]
    acc = scratch[16:40]
    acc2 = scratch[40:64]
    # p_x * (q_y r_z - q_z r_y)
    ml = _minor_expansion(qy, qz, ry, rz, m, pair)
    tl = _scale_expansion(m, ml, px, t)
    n = _expansion_sum(acc, 0, t, tl, acc2)
    # - p_y * (q_x r_z - q_z r_x)
    ml = _minor_expansion(qx, qz, rx, rz, m, pair)
    tl = _scale_expansion(m, ml, -py, t)
    n = _expansion_sum(acc2, n, t, tl, acc)
    # + p_z * (q_x r_y - q_y r_x)
    ml = _minor_expansion(qx, qy, rx, ry, m, pair)
    tl = _scale_expansion(m, ml, pz, t)
    n = _expansion_sum(acc, n, t, tl, acc2)
    for i in range(n):
        out[i] = acc2[i]
    return n


@leaf
def _det3_rows_expansion(p, q, r, out, scratch):
    """out = det[p; q; r] for (3,) rows; see `_det3_expansion`."""
    return _det3_expansion(p[0], p[1], p[2], q[0], q[1], q[2], r[0], r[1], r[2], out, scratch)


@leaf
def _negate(e, n):
    for i in range(n):
        e[i] = -e[i]


@njit
def orient3d_expansion(a, b, c, d, out):
    """out = det[b - a, c - a, d - a] exactly as an expansion; returns its length (<= 96).

    = det[b,c,d] - det[a,c,d] + det[a,b,d] - det[a,b,c], each term a sum of exact products.
    """
    return orient3d_expansion_in(a, b, c, d, out)


#: Doubles of scratch `orient3d_expansion_in` takes on the stack.
_EXPANSION_SCRATCH = 24 + 96 + 96 + DET3_SCRATCH


@leaf
def orient3d_expansion_in(a, b, c, d, out):
    """`orient3d_expansion` with its scratch on the kernel's stack (`stack_doubles`): a leaf."""
    scratch = stack_doubles(_EXPANSION_SCRATCH)
    t = scratch[0:24]
    s1 = scratch[24:120]
    s2 = scratch[120:216]
    work = scratch[216:]
    tl = _det3_rows_expansion(b, c, d, t, work)
    n = _expansion_sum(s1, 0, t, tl, s2)
    tl = _det3_rows_expansion(a, c, d, t, work)
    _negate(t, tl)
    n = _expansion_sum(s2, n, t, tl, s1)
    tl = _det3_rows_expansion(a, b, d, t, work)
    n = _expansion_sum(s1, n, t, tl, s2)
    tl = _det3_rows_expansion(a, b, c, t, work)
    _negate(t, tl)
    n = _expansion_sum(s2, n, t, tl, s1)
    for i in range(n):
        out[i] = s1[i]
    return n


@njit(inline="always")
def _difference_is_exact(a, b, x):
    """x = fl(a - b) is a - b exactly (the two-diff tail is zero)."""
    bv = a - x
    av = x + bv
    return (a - av) + (bv - b) == 0.0


@njit
def orient3d_filter(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz):
    """The static filter of `orient3d` on coordinates: (the rounded det[b - a, c - a, d - a],
    a bound on its error, Shewchuk's). |det| > bound certifies the sign; bound == 0 means every
    product is exactly zero (an axis-aligned plane), so the determinant is 0."""
    return orient3d_filter_of(bx - ax, by - ay, bz - az, cx - ax, cy - ay, cz - az, dx - ax, dy - ay, dz - az)


@njit(inline="always")
def orient3d_filter_of(ux, uy, uz, vx, vy, vz, wx, wy, wz):
    """`orient3d_filter` given the differences u = b - a, v = c - a, w = d - a (for callers that
    share them between several determinants): the same det and bound, bit for bit."""
    det = ux * (vy * wz - vz * wy) + uy * (vz * wx - vx * wz) + uz * (vx * wy - vy * wx)
    perm = (abs(ux) * (abs(vy * wz) + abs(vz * wy)) + abs(uy) * (abs(vz * wx) + abs(vx * wz))
            + abs(uz) * (abs(vx * wy) + abs(vy * wx)))
    return det, O3D_ERRBOUND * perm


@njit
def orient3d(a, b, c, d):
    """Sign (-1, 0, +1) of det[b - a, c - a, d - a], exact.

    a, b, c, d : (3,) float64
    """
    return orient3d_leaf(a, b, c, d)


@leaf
def orient3d_leaf(a, b, c, d):
    """`orient3d` for kernels' loops: the same sign, with no reference counts for its four
    arguments (the calls of the njit function cost two atomic operations for each)."""
    det, bound = orient3d_filter(a[0], a[1], a[2], b[0], b[1], b[2], c[0], c[1], c[2], d[0], d[1], d[2])
    if det > bound:
        return 1
    if det < -bound:
        return -1
    if bound == 0.0:
        return 0
    if _same(a, b) or _same(a, c) or _same(a, d) or _same(b, c) or _same(b, d) or _same(c, d):
        return 0  # two rows of the determinant equal: shared corners are the common tie
    return orient3d_exact_shared(a, b, c, d)


@njit(inline="always")
def _same(p, q):
    return p[0] == q[0] and p[1] == q[1] and p[2] == q[2]


@leaf
def _orient3d_exact(a, b, c, d):
    """The exact stage of `orient3d`. When the nine coordinate differences u = b - a, v = c - a,
    w = d - a are exact (the usual case for nearby points: Sterbenz), the determinant of the
    differences is the answer, 24 components at most; otherwise the full expansion of the four
    3x3 determinants decides. Its expansions live on the stack (`stack_doubles`): a leaf."""
    ux, uy, uz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    vx, vy, vz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    wx, wy, wz = d[0] - a[0], d[1] - a[1], d[2] - a[2]
    if (_difference_is_exact(b[0], a[0], ux) and _difference_is_exact(b[1], a[1], uy)
            and _difference_is_exact(b[2], a[2], uz) and _difference_is_exact(c[0], a[0], vx)
            and _difference_is_exact(c[1], a[1], vy) and _difference_is_exact(c[2], a[2], vz)
            and _difference_is_exact(d[0], a[0], wx) and _difference_is_exact(d[1], a[1], wy)
            and _difference_is_exact(d[2], a[2], wz)):
        buf = stack_doubles(_DET3_BUFFER)
        n = _det3_expansion(ux, uy, uz, vx, vy, vz, wx, wy, wz, buf[0:24], buf[24:])
        return _expansion_sign(buf, n)
    e = stack_doubles(96)
    n = orient3d_expansion_in(a, b, c, d, e)
    return _expansion_sign(e, n)


@njit
def orient2d(ax, ay, bx, by, cx, cy):
    """Sign of det[b - a, c - a] for 2-D points, exact."""
    detleft = (bx - ax) * (cy - ay)
    detright = (by - ay) * (cx - ax)
    det = detleft - detright
    bound = O2D_ERRBOUND * (abs(detleft) + abs(detright))
    if det > bound:
        return 1
    if det < -bound:
        return -1
    if detleft == 0.0 and detright == 0.0:
        return 0
    return _cross_diff_sign_shared(bx, ax, cy, ay, by, ay, cx, ax)


@leaf
def _cross_diff_sign(p1, p0, q1, q0, r1, r0, s1, s0):
    """Exact sign of (p1 - p0) * (q1 - q0) - (r1 - r0) * (s1 - s0), all doubles (its expansions
    on the stack)."""
    e = stack_doubles(32)
    h = stack_doubles(32)
    t = stack_doubles(4)
    n = 0
    # expand the products of differences into 8 exact two-products
    for k in range(8):
        if k < 4:
            x = p1 if (k & 1) == 0 else p0
            y = q1 if (k & 2) == 0 else q0
            sg = 1.0 if ((k & 1) ^ ((k >> 1) & 1)) == 0 else -1.0
        else:
            x = r1 if (k & 1) == 0 else r0
            y = s1 if (k & 2) == 0 else s0
            sg = -1.0 if ((k & 1) ^ ((k >> 1) & 1)) == 0 else 1.0
        hi, lo = _two_product(sg * x, y)
        t[0] = lo
        t[1] = hi
        n = _expansion_sum(e, n, t, 2, h)
        for i in range(n):
            e[i] = h[i]
    return _expansion_sign(e, n)


@inner
def _cross_component_sign(u1, u0, v1, v0, i, j):
    """Exact sign of ((u1 - u0) x (v1 - v0)) component k, where (i, j) are the two other axes
    in cyclic order: component = (u1-u0)_i (v1-v0)_j - (u1-u0)_j (v1-v0)_i."""
    return _cross_diff_sign(u1[i], u0[i], v1[j], v0[j], u1[j], u0[j], v1[i], v0[i])


@inner
def _lex_sign_of_cross(u1, u0, v1, v0):
    """Sign of ((u1 - u0) x (v1 - v0)) . (1, eta, eta^2) for infinitesimal eta."""
    s = _cross_component_sign(u1, u0, v1, v0, 1, 2)
    if s != 0:
        return s
    s = _cross_component_sign(u1, u0, v1, v0, 2, 0)
    if s != 0:
        return s
    return _cross_component_sign(u1, u0, v1, v0, 0, 1)


@njit
def _orient3d_sum_sign(a0, b0, c0, d0, a1, b1, c1, d1):
    """Exact sign of orient3d(a0, b0, c0, d0) + orient3d(a1, b1, c1, d1)."""
    det0, bound0 = orient3d_filter(a0[0], a0[1], a0[2], b0[0], b0[1], b0[2], c0[0], c0[1], c0[2],
                                   d0[0], d0[1], d0[2])
    det1, bound1 = orient3d_filter(a1[0], a1[1], a1[2], b1[0], b1[1], b1[2], c1[0], c1[1], c1[2],
                                   d1[0], d1[1], d1[2])
    # |true sum - (det0 + det1)| <= bound0 + bound1; the sum and the bounds' sum round once
    # each, which the factors cover with room to spare
    total = det0 + det1
    bound = (bound0 + bound1) * (1.0 + 4.0 * EPS)
    if total * (1.0 - 2.0 * EPS) > bound:
        return 1
    if total * (1.0 - 2.0 * EPS) < -bound:
        return -1
    e = stack_doubles(96)
    f = stack_doubles(96)
    h = stack_doubles(192)
    n = orient3d_expansion_in(a0, b0, c0, d0, e)
    m = orient3d_expansion_in(a1, b1, c1, d1, f)
    k = _expansion_sum(e, n, f, m, h)
    return _expansion_sign(h, k)


# ---------------------------------------------------------------- the exact stages, compiled once
# Kernels reach these through `shared_entry`: one compiled copy each, called by its symbol, not a
# copy of the expansion arithmetic in every kernel that tests an orientation (jit.shared_entry).

VECTOR = types.CPointer(types.float64)  # a (3,) float64 vector, for shared_entry


@shared_entry("millsim_orient3d_exact", types.int64(VECTOR, VECTOR, VECTOR, VECTOR))
def orient3d_exact_shared(a, b, c, d):
    """`_orient3d_exact`'s sign."""
    return _orient3d_exact(carray(a, 3), carray(b, 3), carray(c, 3), carray(d, 3))


@shared_entry("millsim_cross_diff_sign", types.int64(*[types.float64] * 8))
def _cross_diff_sign_shared(p1, p0, q1, q0, r1, r0, s1, s0):
    """`_cross_diff_sign`'s sign."""
    return _cross_diff_sign(p1, p0, q1, q0, r1, r0, s1, s0)


@shared_entry("millsim_orient3d_sum_sign", types.int64(*[VECTOR] * 8))
def _orient3d_sum_sign_shared(a0, b0, c0, d0, a1, b1, c1, d1):
    """`_orient3d_sum_sign`'s sign."""
    return _orient3d_sum_sign(carray(a0, 3), carray(b0, 3), carray(c0, 3), carray(d0, 3),
                              carray(a1, 3), carray(b1, 3), carray(c1, 3), carray(d1, 3))


@shared_entry("millsim_lex_sign_of_cross", types.int64(VECTOR, VECTOR, VECTOR, VECTOR))
def _lex_sign_of_cross_shared(u1, u0, v1, v0):
    """`_lex_sign_of_cross`'s sign."""
    return _lex_sign_of_cross(carray(u1, 3), carray(u0, 3), carray(v1, 3), carray(v0, 3))


@njit(literal=True)  # nb is a constant at most calls: its branches fold
def orient3d_sos(p0, p1, p2, p3, nb, centre, s):
    """Sign of the perturbed orient3d when the LAST `nb` points belong to B (nb = 1, 2) or the
    FIRST three do (nb = 3). Never 0 for the questions the engine asks; 0 only when the question
    does not matter (parallel edges).

    p0..p3 : (3,) float64;  nb : int;  centre : (3,) float64 homothety centre;  s : +1 grow, -1 shrink
    """
    o = orient3d_leaf(p0, p1, p2, p3)
    if o != 0:
        return o
    # eps: homothety about the centre. dO/deps = s * sum_{i in B} (O - O[p_i -> centre]).
    if nb == 1:
        o = -orient3d_leaf(p0, p1, p2, centre)
    elif nb == 3:
        # sum over the three B points equals O - O[A point -> centre]
        o = orient3d_leaf(p0, p1, p2, centre)
    else:
        e = _orient3d_sum_sign_shared(p0, p1, centre, p3, p0, p1, p2, centre)
        o = -e
    if o != 0:
        return o * s
    # tau: translation along delta; dO/dtau = L . delta
    if nb == 1:
        return _lex_sign_of_cross_shared(p1, p0, p2, p0)
    if nb == 3:
        return -_lex_sign_of_cross_shared(p1, p0, p2, p0)
    return _lex_sign_of_cross_shared(p1, p0, p2, p3)


@leaf(literal=True, inlined=True)  # nb is a constant in the crossings' loops: its branches fold
def orient3d_sos_rows(P, i, Q, j, R, k, S, m, nb, centre, s):
    """orient3d_sos(P[i], Q[j], R[k], S[m], nb, centre, s), the same sign: the filter runs on the
    coordinates in place, inlined into the caller's loop, and only a tie calls out
    (`orient3d_sos_rows_tie`)."""
    det, bound = orient3d_filter(P[i, 0], P[i, 1], P[i, 2], Q[j, 0], Q[j, 1], Q[j, 2],
                                 R[k, 0], R[k, 1], R[k, 2], S[m, 0], S[m, 1], S[m, 2])
    if det > bound:
        return 1
    if det < -bound:
        return -1
    return orient3d_sos_rows_tie(P, i, Q, j, R, k, S, m, nb, centre, s)


@leaf(literal=True)
def orient3d_sos_rows_tie(P, i, Q, j, R, k, S, m, nb, centre, s):
    """orient3d_sos_rows's sign when its filter cannot certify one (any filter: the sign is
    exact either way). Only this path builds the row views (each costs a reference count
    update, which in the engine's inner loops cost more than the filter)."""
    if (_rows_equal(P, i, S, m) or _rows_equal(Q, j, S, m) or _rows_equal(R, k, S, m)
            or _rows_equal(P, i, Q, j) or _rows_equal(P, i, R, k) or _rows_equal(Q, j, R, k)):
        # The common tie: a repeated point (meshes that share vertices) makes the determinant
        # exactly zero, and the homothety's term decides (orient3d_sos's next step), here on
        # the coordinates in place while its filter certifies it.
        if nb == 2:  # -(O[p2 -> c] + O[p3 -> c]), as _orient3d_sum_sign filters it
            det0, bound0 = orient3d_filter(P[i, 0], P[i, 1], P[i, 2], Q[j, 0], Q[j, 1], Q[j, 2],
                                           centre[0], centre[1], centre[2], S[m, 0], S[m, 1], S[m, 2])
            det1, bound1 = orient3d_filter(P[i, 0], P[i, 1], P[i, 2], Q[j, 0], Q[j, 1], Q[j, 2],
                                           R[k, 0], R[k, 1], R[k, 2], centre[0], centre[1], centre[2])
            total = (det0 + det1) * (1.0 - 2.0 * EPS)
            bound = (bound0 + bound1) * (1.0 + 4.0 * EPS)
            if total > bound:
                return -1 * s
            if total < -bound:
                return 1 * s
        else:
            det, bound = orient3d_filter(P[i, 0], P[i, 1], P[i, 2], Q[j, 0], Q[j, 1], Q[j, 2],
                                         R[k, 0], R[k, 1], R[k, 2], centre[0], centre[1], centre[2])
            if det > bound:
                return (-1 if nb == 1 else 1) * s
            if det < -bound:
                return (1 if nb == 1 else -1) * s
    return orient3d_sos(P[i], Q[j], R[k], S[m], nb, centre, s)


@leaf(inlined=True)
def _rows_equal(P, i, Q, j):
    return P[i, 0] == Q[j, 0] and P[i, 1] == Q[j, 1] and P[i, 2] == Q[j, 2]

