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
