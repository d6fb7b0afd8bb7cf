"""Exact order of crossing points along one edge, in the perturbed configuration.

Two crossings of edge u->v with faces g and h of the other mesh are ordered by the sign of
    K = O_g(u) O_h(v) - O_h(u) O_g(v)
(g comes first iff sign(K) * sign(O_g(u)) * sign(O_h(u)) > 0), where O_f(x) is the perturbed
orientation of x against f. Under the perturbation of predicates.py each O is exactly
    alpha + eps * beta + tau * (gamma . delta),   delta = (1, eta, eta^2),
so K is a polynomial in eps, tau, eta whose first non-zero coefficient, in the order of the
monomials eps^i tau^j (tau = eps^sqrt2) and then eta, gives the answer. The float parameters
decide whenever they are far apart; this exact path is taken for near-ties only.
"""
from fractions import Fraction
from functools import cmp_to_key

import numpy as np

SQRT2 = 2 ** 0.5


def _fr(p):
    return [Fraction(float(x)) for x in p]


def _det(u, v, w):
    return (u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0])
            + u[2] * (v[0] * w[1] - v[1] * w[0]))


def _orient(a, b, c, d):
    return _det([b[i] - a[i] for i in range(3)], [c[i] - a[i] for i in range(3)],
                [d[i] - a[i] for i in range(3)])


def _normal(a, b, c):
    u = [b[i] - a[i] for i in range(3)]
    v = [c[i] - a[i] for i in range(3)]
    return [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]


def series(tri, x, x_in_b, centre, s):
    """(alpha, beta, gamma) of the perturbed orientation of point x against triangle tri."""
    a, b, c = (_fr(p) for p in tri)
    xf = _fr(x)
    cf = _fr(centre)
    o = _orient(a, b, c, xf)
    oc = _orient(a, b, c, cf)
    n = _normal(a, b, c)
    if x_in_b:  # x moves, the triangle (of A) is fixed
        return o, s * (o - oc), n
    return o, s * oc, [-k for k in n]  # the triangle (of B) moves


def _mul(p, q):
    """Product of two series given as dicts {(i, j, k): coeff} (eps^i tau^j eta^k)."""
    r = {}
    for k1, v1 in p.items():
        for k2, v2 in q.items():
            k = (k1[0] + k2[0], k1[1] + k2[1], k1[2] + k2[2])
            r[k] = r.get(k, 0) + v1 * v2
    return r


def _as_poly(ser):
    alpha, beta, gamma = ser
    poly = {(0, 0, 0): alpha, (1, 0, 0): beta}
    for axis in range(3):
        poly[(0, 1, axis)] = gamma[axis]
    return poly


def _leading_sign(poly):
    keys = sorted((k for k, v in poly.items() if v != 0), key=lambda k: (k[0] + SQRT2 * k[1], k[2]))
    if not keys:
        return 0
    v = poly[keys[0]]
    return 1 if v > 0 else -1


def perturbed_sign(ser):
    return _leading_sign(_as_poly(ser))


def g_before_h(su_g, sv_g, su_h, sv_h):
    """Exact: does the crossing with g come before the one with h along u -> v?"""
    pg_u, pg_v, ph_u, ph_v = (_as_poly(x) for x in (su_g, sv_g, su_h, sv_h))
    k1 = _mul(pg_u, ph_v)
    k2 = _mul(ph_u, pg_v)
    for key, val in k2.items():
        k1[key] = k1.get(key, 0) - val
    sk = _leading_sign(k1)
    if sk == 0:
        raise ValueError("two crossings coincide in the perturbed configuration")
    return sk * _leading_sign(pg_u) * _leading_sign(ph_u) > 0


def order_on_edge(ids, ts, errs, u, v, tris, x_in_b, centre, s):
    """Order crossing ids along edge u -> v.

    ids : list of crossing ids;  ts : their float parameters from u;  errs : bounds on the
    errors of ts (crossings whose intervals overlap are ordered exactly);  tris : list of (3, 3)
    triangles crossed;  x_in_b : the edge belongs to B.
    """
    order = sorted(range(len(ids)), key=lambda k: ts[k])
    # runs of crossings whose error intervals overlap are ordered exactly; an ill-conditioned
    # crossing (infinite error) could be anywhere, so then the whole edge is
    if not all(np.isfinite(errs[k]) for k in order):
        result = [order]
    else:
        result = []
        run = [order[0]]
        reach = ts[order[0]] + errs[order[0]]
        for k in order[1:]:
            if ts[k] - errs[k] <= reach:
                run.append(k)
            else:
                result.append(run)
                run = [k]
            reach = max(reach, ts[k] + errs[k]) if len(run) > 1 else ts[k] + errs[k]
        result.append(run)
    final = []
    for run in result:
        if len(run) == 1:
            final.append(run[0])
            continue
        ser = {k: (series(tris[k], u, x_in_b, centre, s), series(tris[k], v, x_in_b, centre, s)) for k in run}

        def cmp(i, j):
            return -1 if g_before_h(ser[i][0], ser[i][1], ser[j][0], ser[j][1]) else 1

        final.extend(sorted(run, key=cmp_to_key(cmp)))
    return [ids[k] for k in final]
