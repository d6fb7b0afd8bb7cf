"""Exact predicates against the Fraction references in tests/naive.py."""
import itertools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from millsim.geometry import predicates as P
import naive

rng = np.random.default_rng(7)


def _random_points(kind, n=4):
    if kind == "uniform":
        return rng.uniform(-10, 10, (n, 3))
    if kind == "grid":  # exact coincidences and coplanarity
        return rng.integers(-2, 3, (n, 3)).astype(float) * 0.5
    if kind == "tiny":  # nearly coplanar: the filter must hand over to the exact path
        p = rng.uniform(-1, 1, (n, 3))
        p[3] = p[0] + 0.3 * (p[1] - p[0]) + 0.7 * (p[2] - p[0])
        p[3] += rng.normal(size=3) * 1e-15
        return p
    if kind == "coplanar_float":  # on a plane in exact arithmetic? only by construction in z
        p = rng.uniform(-1, 1, (n, 3))
        p[:, 2] = 0.1
        return p
    raise ValueError(kind)


@pytest.mark.parametrize("kind", ["uniform", "grid", "tiny", "coplanar_float"])
def test_orient3d_matches_fractions(kind):
    for _ in range(300):
        a, b, c, d = _random_points(kind)
        assert P.orient3d(a, b, c, d) == naive.orient3d(a, b, c, d)


def test_orient3d_degenerate_named():
    z = np.zeros(3)
    x = np.array([1.0, 0, 0])
    y = np.array([0, 1.0, 0])
    assert P.orient3d(z, x, y, np.array([0, 0, 1.0])) == 1
    assert P.orient3d(z, x, y, np.array([0.3, 0.3, 0.0])) == 0
    assert P.orient3d(z, z, y, x) == 0
    # points whose differences are not representable: exact path with cancellation
    a = np.array([0.1, 0.2, 0.3])
    b = np.array([1e16 + 2, 3.0, 1.0])
    assert P.orient3d(a, b, a + 0.0, b) == 0


@pytest.mark.parametrize("kind", ["uniform", "grid", "tiny"])
def test_orient2d_matches_fractions(kind):
    for _ in range(300):
        a, b, c, _ = _random_points(kind)
        assert P.orient2d(a[0], a[1], b[0], b[1], c[0], c[1]) == naive.orient2d(a[:2], b[:2], c[:2])


@pytest.mark.parametrize("nb", [1, 2, 3])
@pytest.mark.parametrize("s", [1, -1])
def test_orient3d_sos_matches_reference_on_grid(nb, s):
    for _ in range(400):
        pts = rng.integers(-2, 3, (5, 3)).astype(float) * 0.5
        centre = pts[4] + 0.25
        got = P.orient3d_sos(pts[0], pts[1], pts[2], pts[3], nb, centre, s)
        want = naive.orient3d_sos(pts[0], pts[1], pts[2], pts[3], nb, centre, s)
        assert got == want, (pts, nb, s)


def test_sos_never_zero_for_point_against_face():
    """A point against a non-degenerate face always gets a side, whatever the coincidences."""
    for _ in range(300):
        pts = rng.integers(-1, 2, (5, 3)).astype(float)
        a, b, c = pts[:3]
        if naive.sign(sum(abs(x) for x in np.cross(b - a, c - a))) == 0:
            continue
        for nb in (1, 3):
            assert P.orient3d_sos(a, b, c, pts[3], nb, pts[4], 1) != 0


# The predicates' domain (millsim.geometry.predicates.MIN_MAGNITUDE): 0 or 2**-200 <= |x| <= 2**200, where no
# product of the expansion arithmetic can underflow or overflow (1e-194 * 1e-201 would).
_magnitude = st.floats(2.0 ** -200, 1e3, allow_nan=False, allow_infinity=False)
finite = st.one_of(st.just(0.0), _magnitude, _magnitude.map(lambda x: -x))


@settings(max_examples=300, deadline=None)
@given(st.lists(finite, min_size=12, max_size=12))
def test_orient3d_hypothesis(coords):
    a, b, c, d = np.array(coords).reshape(4, 3)
    assert P.orient3d(a, b, c, d) == naive.orient3d(a, b, c, d)


def test_orient3d_antisymmetry():
    for _ in range(100):
        pts = _random_points("grid")
        base = P.orient3d(*pts)
        for perm in itertools.permutations(range(4)):
            parity = np.linalg.det(np.eye(4)[list(perm)])
            assert P.orient3d(*pts[list(perm)]) == base * round(parity)
