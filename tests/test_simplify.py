"""Growth control (millsim.engine.simplify): flat and crease vertex removal within a tolerance,
the compiled kernel against the Python reference."""
import numpy as np
import pytest
import trimesh

from millsim import Mesh, check
from millsim.engine import simplify as S

rng = np.random.default_rng(7)


def fine_box(levels=3, jitter=0.0):
    box = trimesh.creation.box(extents=(2.0, 3.0, 4.0))
    for _ in range(levels):
        box = box.subdivide()
    V = np.array(box.vertices)
    if jitter:
        # move every vertex along the normal of its face plane only (corners and edges stay put)
        for axis in range(3):
            on_face = np.isclose(np.abs(V[:, axis]), [1.0, 1.5, 2.0][axis])
            interior = on_face & (np.sum(np.isclose(np.abs(V), [1.0, 1.5, 2.0]), axis=1) == 1)
            V[interior, axis] += jitter * rng.choice([-1.0, 1.0], interior.sum())
    return V, np.asarray(box.faces, dtype=np.int64)


@pytest.mark.parametrize("simplify", [S.simplify, S.simplify_fast])
def test_a_finely_split_box_comes_back_to_twelve_triangles(simplify):
    V, F = fine_box()
    out = Mesh(V, simplify(V, F, np.arange(len(V)), 1e-6)).compact()
    report = check(out)
    assert report.is_valid and len(out.faces) == 12
    assert out.volume == pytest.approx(24.0, rel=1e-12)


@pytest.mark.parametrize("simplify", [S.simplify, S.simplify_fast])
def test_a_sphere_keeps_every_vertex(simplify):
    s = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    assert len(simplify(V, F, np.arange(len(V)), 1e-6)) == len(F)


@pytest.mark.parametrize("simplify", [S.simplify, S.simplify_fast])
@pytest.mark.parametrize("tol", [1e-6, 1e-4])
def test_the_surface_moves_by_at_most_the_tolerance(simplify, tol):
    V, F = fine_box(jitter=1e-5)  # bumps of 1e-5 either way on the faces
    out = Mesh(V, simplify(V, F, np.arange(len(V)), tol)).compact()
    assert check(out).is_valid
    distance = max(_distance_to_surface(p, out.vertices[out.faces]) for p in V)
    assert distance <= tol * (1 + 1e-9)
    if tol > 2e-5:
        # the bumps are within it: faces flatten until the movement budget is spent
        assert len(out.faces) < 2 * len(F) // 3


@pytest.mark.parametrize("simplify", [S.simplify, S.simplify_fast])
def test_frozen_vertices_stay(simplify):
    V, F = fine_box()
    frozen = np.flatnonzero(np.isclose(V[:, 2], 2.0))
    out = simplify(V, F, np.arange(len(V)), 1e-6, frozen)
    assert set(frozen.tolist()) <= set(np.unique(out).tolist())
    assert check(Mesh(V, out).compact()).is_valid


def _distance_to_surface(p, tris):
    """Distance from point p to the nearest of the triangles (k, 3, 3), brute force."""
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1)[:, None]
    height = np.einsum("ij,ij->i", p - a, n)
    foot = p - height[:, None] * n
    inside = np.ones(len(tris), dtype=bool)
    for u, w in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("ij,ij->i", np.cross(w - u, foot - u), n) >= 0
    best = np.where(inside, np.abs(height), np.inf)
    for u, w in ((a, b), (b, c), (c, a)):
        t = np.clip(np.einsum("ij,ij->i", p - u, w - u) / np.einsum("ij,ij->i", w - u, w - u), 0, 1)
        best = np.minimum(best, np.linalg.norm(p - (u + t[:, None] * (w - u)), axis=1))
    return float(best.min())


def test_the_kernel_decides_each_vertex_as_the_reference_does():
    V, F = fine_box(levels=2, jitter=3e-7)
    fans = S._Fans(F, len(V))
    out = np.empty((2 * S.MAX_RING, 3), dtype=np.int64)
    decided = 0
    for v in range(len(V)):
        ring = fans.ring(v)
        for band in (1e-7, 5e-7):
            want = S._flat_removal(V, v, ring, band) or S._crease_removal(V, v, ring, band)
            count, dev = S._removal_k(V, v, np.array(ring, dtype=np.int64), band, out)
            if want is None:
                assert count < 0
            else:
                decided += 1
                assert [tuple(t) for t in out[:count].tolist()] == [tuple(t) for t in want[0]]
                assert dev == pytest.approx(want[1], rel=1e-12, abs=1e-18)
    assert decided > 50
