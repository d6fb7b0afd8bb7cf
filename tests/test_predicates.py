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


def _tilted_coplanar(offset):
    """Four points exactly on a tilted plane. offset = None: x mixes 2**60-sized and small
    values with fine fractions on the plane z = x / 4, so coordinate differences round (the full
    expansion decides); otherwise the plane x + 2y + 4z = offset on a coarse binary grid near
    x = offset, whose differences are exact (the stage on the differences decides)."""
    if offset is None:
        big = rng.integers(1, 8, 4).astype(float) * 2.0 ** 60
        small = rng.integers(-1024, 1025, 4).astype(float) / 1024.0 + 1.0 / 3.0
        x = np.where(rng.random(4) < 0.5, big, small)
        y = rng.uniform(-5, 5, 4)
        return np.column_stack([x, y, x / 4.0])
    p = rng.integers(-64, 65, (4, 2)).astype(float) / 8.0
    z = (offset - p[:, 0] - 2.0 * p[:, 1]) / 4.0  # exact: dyadic values with few bits
    return np.column_stack([p[:, 0] + offset, p[:, 1], z])


@pytest.mark.parametrize("offset", [0.0, 0.75, 1e6 + 0.375, None])
def test_orient3d_exact_stages_on_tilted_planes(offset):
    """Exactly coplanar points off the axis planes reach the exact stages: the one on exact
    coordinate differences (nearby points) and the full expansion (differences that round).
    Both must find 0 there and the sign of a one-ulp move off the plane."""
    for _ in range(200):
        a, b, c, d = _tilted_coplanar(offset)
        assert P.orient3d(a, b, c, d) == naive.orient3d(a, b, c, d) == 0
        e = d.copy()
        e[2] = np.nextafter(e[2], np.inf)
        assert P.orient3d(a, b, c, e) == naive.orient3d(a, b, c, e)
        # repeated points: two equal rows
        assert P.orient3d(a, b, c, b) == 0 and P.orient3d(a, a, c, d) == 0


def test_orient3d_sum_sign_matches_fractions():
    """The filtered sum of two orientations, near cancellation and exactly cancelling."""
    from fractions import Fraction

    def exact(p, q, r, s):
        m = [[Fraction(float(x)) - Fraction(float(y)) for x, y in zip(u, p)] for u in (q, r, s)]
        return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))

    for kind in ("uniform", "grid", "tiny"):
        for _ in range(200):
            a0, b0, c0, d0 = _random_points(kind)
            # the second term is the first one reflected (exact cancellation) or nudged
            a1, b1, c1, d1 = b0, a0, c0, d0
            if rng.random() < 0.5:
                d1 = d0 + rng.normal(size=3) * 1e-14
            total = exact(a0, b0, c0, d0) + exact(a1, b1, c1, d1)
            want = (total > 0) - (total < 0)
            assert P._orient3d_sum_sign(a0, b0, c0, d0, a1, b1, c1, d1) == want


def test_orient3d_sos_rows_is_orient3d_sos():
    """The in-place filter of orient3d_sos_rows gives orient3d_sos's sign, ties included."""
    from millsim.compile.jit import njit

    @njit
    def on_rows(A, B, nb, centre, s):
        return P.orient3d_sos_rows(A, 0, A, 1, B, 0, B, 1, nb, centre, s)

    for nb in (1, 2, 3):
        for s in (1, -1):
            for trial in range(600):
                pts = rng.integers(-2, 3, (5, 3)).astype(float) * 0.5
                if trial % 2:  # a repeated point: the tie orient3d_sos_rows settles in place
                    i, j = rng.choice(4, 2, replace=False)
                    pts[j] = pts[i]
                centre = pts[4] + (0.25 if trial % 3 else 0.0)  # sometimes on the grid: deeper ties
                want = P.orient3d_sos(pts[0], pts[1], pts[2], pts[3], nb, centre, s)
                assert on_rows(pts[:2].copy(), pts[2:4].copy(), nb, centre, s) == want


def test_exact_stages_by_symbol_after_a_load_from_the_cache():
    """Kernels call the exact stages by symbol (jit.shared_entry). A kernel loaded from numba's
    cache in a new process must find its symbols registered, or LLVM aborts the process when it
    loads the code. Two fresh processes (the second loads what the first compiled, or both load)
    take each exact stage: orient3d's on exactly coplanar points off the axis planes, the SoS
    sum and lexicographic signs with the homothety's centre on that plane too, and orient2d's
    cross difference; their signs are the Fraction references'."""
    import subprocess
    import sys

    points = np.vstack([_tilted_coplanar(0.75), _tilted_coplanar(None)])  # two sets of four
    questions = [(0, 1, 2, 3, 1, 4), (0, 1, 2, 3, 2, 4), (0, 1, 3, 2, 2, 4), (0, 1, 2, 3, 3, 4),
                 (4, 5, 6, 7, 2, 0)]  # p0..p3, nb, the centre's row (on the plane of p0, p1, p2)
    centres = np.vstack([points[3] * 0.5 + points[0] * 0.5, points[4]])
    program = f"""
import numpy as np
from millsim.compile import jit
from millsim.geometry import predicates as P
p = np.array({points.tolist()!r})
centres = np.array({centres.tolist()!r})
signs = [P.orient3d(p[0], p[1], p[2], p[3]), P.orient3d(p[4], p[5], p[6], p[7])]
signs += [P.orient3d_sos(p[i], p[j], p[k], p[m], nb, centres[0 if c == 4 else 1], 1)
          for i, j, k, m, nb, c in {questions!r}]
signs.append(P.orient2d(0.1, 0.2, 0.1 + 2.0 ** -55, 0.2 + 2.0 ** -54, 0.1 + 2.0 ** -53, 0.2 + 2.0 ** -52))
print(all(e.compiled is not None for e in jit._entries), *signs)
"""
    runs = [subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, timeout=600)
            for _ in range(2)]
    for run in runs:
        assert run.returncode == 0, run.stderr[-2000:]
    assert runs[0].stdout == runs[1].stdout
    built, *signs = runs[0].stdout.split()
    assert built == "True"
    want = [naive.orient3d(*points[0:4]), naive.orient3d(*points[4:8])]
    want += [naive.orient3d_sos(points[i], points[j], points[k], points[m], nb, centres[0 if c == 4 else 1], 1)
             for i, j, k, m, nb, c in questions]
    want.append(naive.orient2d(np.array([0.1, 0.2]), np.array([0.1 + 2.0 ** -55, 0.2 + 2.0 ** -54]),
                               np.array([0.1 + 2.0 ** -53, 0.2 + 2.0 ** -52])))
    assert [int(x) for x in signs] == want
    assert want[0] == want[1] == 0 and all(w != 0 for w in want[2:7])
