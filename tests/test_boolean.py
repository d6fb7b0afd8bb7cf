"""Named degenerate cases and random pairs: closed, oriented, no zero-area triangles, volume
against manifold3d."""
import numpy as np
import pytest
import trimesh
from hypothesis import given, settings, strategies as st, HealthCheck

import millsim.boolean as mb
from millsim.engine.cleanup import zero_area_mask
from millsim.errors import InputError
from millsim.geometry.check import check
from millsim.geometry.mesh import Mesh
from booleans_oracle import grid_hull, hull, integer_box, oracle_volume

OPS = ("union", "intersection", "difference")


def rotz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def sphere(r, centre, subdivisions=3):
    return Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions, r)).transformed(translation=centre)


box = Mesh.box
unit_box_centred = box([-0.5, -0.5, -0.5], [0.5, 0.5, 0.5])

NAMED = {
    "offset_spheres": (sphere(1, [0, 0, 0]), sphere(1, [0.5, 0.3, 0.2])),
    "coplanar_top_bottom": (box([0, 0, 0], [2, 2, 1]), box([1, 1, 0], [3, 3, 1])),
    "touch_whole_face": (box([0, 0, 0], [1, 1, 1]), box([1, 0, 0], [2, 1, 1])),
    "touch_part_face": (box([0, 0, 0], [1, 1, 1]), box([1, 0.25, 0.25], [2, 0.75, 0.75])),
    # the other way round, B's face the larger and A's corner on B's face diagonal: the piece of
    # B's face around A's has no ear and no valid fan (triangulate._finish_piece)
    "touch_part_face_b_larger": (box([2, 1, 1], [3, 2, 2]), box([0, 0, 0], [2, 2, 2])),
    "identical": (box([0, 0, 0], [1, 1, 1]), box([0, 0, 0], [1, 1, 1])),
    "share_edge": (box([0, 0, 0], [1, 1, 1]), box([1, 1, 0], [2, 2, 1])),
    "share_corner": (box([0, 0, 0], [1, 1, 1]), box([1, 1, 1], [2, 2, 2])),
    "rotated_box": (box([0, 0, 0], [1, 1, 1]), unit_box_centred.transformed(rotz(0.3), [1, 1, 0.5])),
    "vertex_on_face": (box([0, 0, 0], [1, 1, 1]),
                       unit_box_centred.transformed(rotz(np.pi / 4) @ np.array(
                           [[1, 0, 0], [0, np.cos(0.6), -np.sin(0.6)], [0, np.sin(0.6), np.cos(0.6)]]))
                       .transformed(translation=[0.5, 0.5, 1.0])),
    "inside_flush": (box([0, 0, 0], [2, 2, 2]), box([0.5, 0.5, 1], [1.5, 1.5, 2])),
    "sphere_in_sphere": (sphere(2, [0, 0, 0]), sphere(1, [0.1, 0, 0])),
    "disjoint": (box([0, 0, 0], [1, 1, 1]), box([2, 2, 2], [3, 3, 3])),
    "tilt_1e-7": (box([0, 0, 0], [2, 2, 1]), box([1, 1, 0], [3, 3, 1]).transformed(rotz(1e-7))),
}



def assert_valid(mesh: Mesh, self_intersections=True):
    f = mesh.faces
    if len(f) == 0:
        return
    n = len(mesh.vertices)
    start = f.reshape(-1)
    end = np.roll(f, -1, axis=1).reshape(-1)
    key = start * n + end
    assert len(np.unique(key)) == len(key), "a directed edge repeats"
    assert np.all(np.isin(end * n + start, key)), "an edge has no twin"
    assert zero_area_mask(mesh.vertices, f).sum() == 0, "zero-area triangles"
    if not self_intersections:
        return
    try:
        from millsim.geometry.check import check
    except ImportError:
        return
    report = check(mesh)
    assert report.is_valid, report.summary()


def assert_volume(result, a, b, op):
    want = oracle_volume(a, b, op)
    if abs(want) < 1e-12:
        assert abs(result.volume) <= 1e-9
    else:
        assert result.volume == pytest.approx(want, rel=1e-6)


@pytest.mark.parametrize("op", OPS)
@pytest.mark.parametrize("name", sorted(NAMED))
def test_named_case(name, op):
    a, b = NAMED[name]
    result = getattr(mb, op)(a, b)
    assert_valid(result)
    assert_volume(result, a, b, op)


def test_identity_cases():
    a = box([0, 0, 0], [1, 1, 1])
    assert mb.difference(a, a).is_empty
    for op in ("union", "intersection"):
        r = getattr(mb, op)(a, a)
        assert len(r.faces) == 12 and r.volume == 1.0


def test_touching_faces_union_merges():
    a, b = NAMED["touch_whole_face"]
    r = mb.union(a, b)
    assert r.volume == 2.0
    assert np.allclose(r.bounds, [[0, 0, 0], [2, 1, 1]])
    assert mb.intersection(a, b).is_empty


@pytest.mark.parametrize("name", ["share_edge", "share_corner"])
def test_touching_along_edge_or_point_stays_two_manifold_solids(name):
    """As in Manifold: the union of solids that touch only along an edge or at a point is
    two solids with their vertices duplicated there, not one pinched surface."""
    a, b = NAMED[name]
    r = mb.union(a, b)
    assert_valid(r)
    assert len(r.to_trimesh().split(only_watertight=False)) == 2
    assert len(r.faces) == 24


def test_sphere_cavity_has_two_shells():
    a, b = NAMED["sphere_in_sphere"]
    r = mb.difference(a, b)
    tm = r.to_trimesh()
    assert len(tm.split(only_watertight=False)) == 2


def test_accepts_trimesh_and_tuples():
    a = trimesh.creation.box((1, 1, 1))
    b = (np.asarray(a.vertices) + 0.5, np.asarray(a.faces))
    r = mb.intersection(a, b)
    assert r.volume == pytest.approx(0.125)


@pytest.mark.parametrize("bad, message", [
    ((np.zeros((4, 2)), np.zeros((1, 3), dtype=int)), "shape"),
    ((np.zeros((3, 3)), np.array([[0, 1, 2]])), "not closed"),
    ((np.full((3, 3), np.nan), np.array([[0, 1, 2]])), "NaN"),
    ((np.zeros((3, 3)), np.array([[0, 1, 5]])), "out of range"),
    ((np.zeros((3, 3)), np.array([[0.0, 1, 2]])), "integers"),
])
def test_bad_input_raises(bad, message):
    with pytest.raises(InputError, match=message):
        mb.union(bad, box([0, 0, 0], [1, 1, 1]))


def test_flipped_face_is_rejected():
    b = box([0, 0, 0], [1, 1, 1])
    b.faces[3] = b.faces[3][::-1]
    with pytest.raises(InputError, match="oriented|closed"):
        mb.difference(box([0, 0, 0], [2, 2, 2]), b)


# ------------------------------------------------------------------ random pairs

@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**31 - 1), st.sampled_from(OPS))
def test_random_convex_polytopes(seed, op):
    rng = np.random.default_rng(seed)
    a = hull(rng.normal(size=(20, 3)))
    b = hull(rng.normal(size=(20, 3)) + rng.normal(scale=0.5, size=3))
    r = getattr(mb, op)(a, b)
    assert_valid(r)
    assert_volume(r, a, b, op)


# The examples are derandomized (tests/conftest.py); 4,000 seeds x 3 operations of this generator
# and 3,000 x 3 of a coarser one (3 x 3 x 3 grid, 8 points) all pass.
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**31 - 1), st.sampled_from(OPS))
def test_random_grid_polytopes(seed, op):
    """Vertices on a coarse grid: exactly coplanar faces and coincident vertices."""
    rng = np.random.default_rng(seed)
    a = grid_hull(rng, 4, 12)
    b = grid_hull(rng, 4, 12)
    if abs(a.volume) < 1e-9 or abs(b.volume) < 1e-9:
        return
    r = getattr(mb, op)(a, b)
    assert_valid(r)
    assert_volume(r, a, b, op)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**31 - 1), st.sampled_from(OPS))
def test_random_grid_boxes(seed, op):
    """Boxes with integer corners against boxes and grid polytopes: faces coplanar, touching on
    whole faces, parts of faces, edges and corners (9,000 operations of this generator pass)."""
    rng = np.random.default_rng(seed)
    a = integer_box(rng)
    b = grid_hull(rng, 4, 10) if seed % 2 else integer_box(rng)
    if abs(b.volume) < 1e-9:
        return
    r = getattr(mb, op)(a, b)
    assert_valid(r)
    assert_volume(r, a, b, op)


def test_slit_through_a_face_is_split_into_two_lips():
    """A difference where an edge of B lies on a face of A from inside: with B grown the limit
    cuts a slit of zero width through the face, whose two lips end in one vertex at both ends.
    Each lip gets a midpoint copy of its own (cleanup._separate_paired_edges)."""
    rng = np.random.default_rng(3)
    a = grid_hull(rng, 4, 12)
    b = grid_hull(rng, 4, 12)
    r = mb.difference(a, b)
    assert_valid(r)
    assert_volume(r, a, b, "difference")


def test_solids_touching_along_an_edge_in_a_face_get_shared_positions():
    """A union of two polytopes that touch without overlapping: an edge of A lies in a face of B
    and ends inside an edge of B. Kept whole, the two would touch improperly (the engine tests
    the pairs kept whole from both inputs); B's edge and face get vertex copies there."""
    a = hull(np.array([[0, 0, 0], [1, 0, 0], [1, 0, 1], [1, 1, 2], [1, 2, 0], [2, 2, 0], [2, 2, 1]], dtype=float))
    b = hull(np.array([[0, 0, 2], [0, 2, 2], [1, 2, 0], [2, 2, 2]], dtype=float))
    for op in OPS:
        r = getattr(mb, op)(a, b)
        assert_valid(r)
        assert_volume(r, a, b, op)
    assert check(mb.union(a, b)).components == 2


def test_coordinates_outside_the_predicates_range_are_rejected():
    from millsim.errors import InputError

    box = Mesh.box([0, 0, 0], [1, 1, 1])
    tiny = Mesh(box.vertices * 1e-70, box.faces)
    with pytest.raises(InputError, match="2\\*\\*-200"):
        mb.union(tiny, box)
