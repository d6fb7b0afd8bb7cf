"""check(): the exact pair test against the Fraction reference, topology against a dict-based
reference, and named meshes (boxes, spheres, holes, flips, overlaps, touching solids, tori)."""
import numpy as np
import pytest
import trimesh

import naive
from millsim import tolerance
from millsim.errors import BooleanError, InputError
from millsim.geometry.check import CheckReport, check, check_or_raise, improper_flags, projection_axes
from millsim.geometry.mesh import Mesh

rng = np.random.default_rng(11)


# ------------------------------------------------------------------ the pair test


def pair_flags(pairs_of_triangles, shared_indices=True):
    """Kernel verdicts for triangle pairs ((3, 3), (3, 3)) in one mesh. With shared_indices,
    corners at equal positions become one vertex (a shared index); otherwise every face gets
    its own vertices (Manifold-style duplicated vertices)."""
    tris = np.array([t for pair in pairs_of_triangles for t in pair], dtype=np.float64)
    points = tris.reshape(-1, 3)
    if shared_indices:
        vertices, inverse = np.unique(points, axis=0, return_inverse=True)
        faces = inverse.reshape(-1, 3)
    else:
        vertices, faces = points, np.arange(len(points)).reshape(-1, 3)
    pairs = np.arange(len(tris)).reshape(-1, 2)
    forward = improper_flags((vertices, faces), pairs)
    backward = improper_flags((vertices, faces), pairs[:, ::-1])
    assert np.array_equal(forward, backward), "the pair test must be symmetric"
    return forward


def T(*corners):
    return np.array(corners, dtype=np.float64)


BASE = T((0, 0, 0), (4, 0, 0), (0, 4, 0))
NAMED_PAIRS = {
    # no common corner: any contact counts
    "apart": (BASE, T((0, 0, 1), (4, 0, 1), (0, 4, 1)), False),
    "apart_coplanar": (BASE, T((3, 3, 0), (5, 3, 0), (3, 5, 0)), False),
    "vertex_on_face": (BASE, T((1, 1, 0), (1, 1, 2), (2, 1, 2)), True),
    "vertex_on_edge": (BASE, T((2, 0, 0), (2, -1, 1), (3, -1, 1)), True),
    "edge_touches_edge": (BASE, T((2, -1, 1), (2, 1, -1), (2, -1, -1)), True),
    "edge_pierces_face": (BASE, T((1, 1, -1), (1, 1, 1), (3, 3, 2)), True),
    "crossing_not_coplanar": (BASE, T((1, -1, -1), (1, 3, 1), (1, -1, 1)), True),
    "coplanar_overlap": (BASE, T((1, 1, 0), (5, 1, 0), (1, 5, 0)), True),
    "coplanar_contained": (BASE, T((1, 1, 0), (2, 1, 0), (1, 2, 0)), True),
    "coplanar_touch_edge": (BASE, T((1, 0, 0), (3, 0, 0), (2, -2, 0)), True),
    "coplanar_touch_vertex": (BASE, T((2, 2, 0), (3, 3, 0), (2, 4, 0)), True),
    "coplanar_collinear_edges_apart": (BASE, T((5, 0, 0), (7, 0, 0), (6, 1, 0)), False),
    "coplanar_collinear_edges_overlap": (BASE, T((3, 0, 0), (7, 0, 0), (6, -1, 0)), True),
    "near_miss_above": (BASE, T((1, 1, 2 ** -50), (2, 1, 1), (1, 2, 1)), False),
    # shared edge
    "edge_flat": (BASE, T((4, 0, 0), (0, 4, 0), (4, 4, 0)), False),
    "edge_bent": (BASE, T((4, 0, 0), (0, 4, 0), (3, 3, 1)), False),
    "edge_fold": (BASE, T((4, 0, 0), (0, 4, 0), (1, 1, 0)), True),
    "edge_fold_outside": (BASE, T((4, 0, 0), (0, 4, 0), (-1, -1, 0)), True),
    "edge_fold_beyond": (BASE, T((4, 0, 0), (0, 4, 0), (5, -3, 0)), True),
    # shared vertex
    "vertex_fan_bent": (BASE, T((0, 0, 0), (-1, -1, 1), (0, -4, 1)), False),
    "vertex_wedge_coplanar_apart": (BASE, T((0, 0, 0), (-1, -1, 0), (1, -3, 0)), False),
    "vertex_wedge_coplanar_overlap": (BASE, T((0, 0, 0), (3, -1, 0), (3, 1, 0)), True),
    "vertex_wedge_coplanar_along_edge": (BASE, T((0, 0, 0), (2, 0, 0), (1, -2, 0)), True),
    "vertex_wedge_coplanar_opposite_ray": (BASE, T((0, 0, 0), (-2, 0, 0), (-1, -1, 0)), False),
    "vertex_edge_through_face": (BASE, T((0, 0, 0), (1, 1, 0), (1, 1, 3)), True),
    "vertex_edge_along_edge": (BASE, T((0, 0, 0), (2, 0, 0), (0, 0, 3)), True),
    "vertex_far_edge_pierces": (BASE, T((0, 0, 0), (1, 1, -1), (1.5, 1, 1)), True),
    "vertex_slices_through": (BASE, T((0, 0, 0), (3, 3, 1), (3, 3, -1)), True),
    "vertex_slice_touches_far_edge": (BASE, T((0, 0, 0), (2, 2, 1), (2, 2, -1)), True),
    "vertex_slice_misses": (BASE, T((0, 0, 0), (-2, -2, 1), (-2, -2, -1)), False),
    "vertex_only": (BASE, T((0, 0, 0), (-1, 0, 1), (0, -1, 1)), False),
    # three common corners
    "duplicate": (BASE, BASE.copy(), True),
    "duplicate_reversed": (BASE, BASE[::-1].copy(), True),
}


@pytest.mark.parametrize("shared_indices", [True, False], ids=["shared", "duplicated"])
@pytest.mark.parametrize("name", sorted(NAMED_PAIRS))
def test_named_pairs(name, shared_indices):
    p, q, expected = NAMED_PAIRS[name]
    assert naive.triangles_improper(p, q) == expected
    assert naive.triangles_improper(q, p) == expected
    # a common corner by index or by duplicated position decides the same way
    assert pair_flags([(p, q)], shared_indices)[0] == expected


def test_pairs_invariant_under_corner_order():
    """Rotating or reversing the corners of either face never changes the verdict."""
    items = []
    expected = []
    for p, q, want in NAMED_PAIRS.values():
        for rp in range(3):
            for rq in range(3):
                for flip in (False, True):
                    pp = np.roll(p, rp, axis=0)
                    qq = np.roll(q, rq, axis=0)
                    items.append((pp, qq[::-1] if flip else qq))
                    expected.append(want)
    assert np.array_equal(pair_flags(items), expected)


def _random_triangle(coords):
    while True:
        t = coords()
        if not naive.triangle_is_degenerate(t):
            return t


def _random_pairs(kind, n):
    grid = lambda: rng.integers(0, 3, (3, 3)).astype(float)  # noqa: E731 - many exact coincidences
    pairs = []
    for _ in range(n):
        if kind == "grid":
            p, q = _random_triangle(grid), _random_triangle(grid)
        elif kind == "grid_shared_vertex":
            p = _random_triangle(grid)
            q = _random_triangle(lambda: np.vstack([p[rng.integers(3)], rng.integers(0, 3, (2, 3))]).astype(float))
        elif kind == "grid_shared_edge":
            p = _random_triangle(grid)
            k = rng.integers(3)
            q = _random_triangle(lambda: np.vstack([p[(k + 1) % 3], p[k], rng.integers(-1, 3, 3)]).astype(float))
        elif kind == "coplanar_float":  # on one plane through rounding-free z = x + 2y, sizes mixed
            def on_plane():
                xy = rng.integers(-8, 9, (3, 2)) * 0.25
                return np.column_stack([xy, xy[:, 0] + 2 * xy[:, 1]])
            p, q = _random_triangle(on_plane), _random_triangle(on_plane)
        elif kind == "coplanar_shared_vertex":  # fans on a plane: axis-aligned or z = x + 2y
            tilted = rng.random() < 0.5

            def lift(xy):
                return np.column_stack([xy, xy[:, 0] + 2 * xy[:, 1] if tilted else np.zeros(len(xy))])
            p = _random_triangle(lambda: lift(rng.integers(-2, 3, (3, 2)).astype(float)))
            q = _random_triangle(lambda: np.vstack([p[rng.integers(3)], lift(rng.integers(-2, 3, (2, 2)).astype(float))]))
        elif kind == "uniform":
            p = _random_triangle(lambda: rng.uniform(-1, 1, (3, 3)))
            q = _random_triangle(lambda: rng.uniform(-1, 1, (3, 3)))
        else:
            raise ValueError(kind)
        pairs.append((p, q))
    return pairs


@pytest.mark.parametrize("kind", ["grid", "grid_shared_vertex", "grid_shared_edge", "coplanar_float",
                                  "coplanar_shared_vertex", "uniform"])
def test_pairs_match_fractions(kind):
    pairs = _random_pairs(kind, 250)
    expected = [naive.triangles_improper(p, q) for p, q in pairs]
    assert np.array_equal(pair_flags(pairs, shared_indices=True), expected)
    assert np.array_equal(pair_flags(pairs, shared_indices=False), expected)


def test_zero_area_faces_are_counted_and_skipped_by_the_pair_test():
    vertices = T((0, 0, 0), (1, 0, 0), (2, 0, 0), (0, 1, 0), (1, 1, 1), (1, 1, 1))
    faces = np.array([[0, 1, 2],   # collinear
                      [0, 4, 5],   # coincident corners (distinct indices)
                      [0, 1, 1],   # repeated index
                      [0, 1, 3]])  # fine
    assert projection_axes((vertices, faces)).tolist() == [-1, -1, -1, 2]
    assert not improper_flags((vertices, faces), [[0, 3], [1, 3], [2, 3]]).any()
    assert check((vertices, faces)).zero_area == 3


# ------------------------------------------------------------------ meshes


def box(lo=(0, 0, 0), hi=(1, 1, 1)):
    return Mesh.box(lo, hi)


def join(*meshes):
    """One mesh from several, each keeping its own vertices (duplicated where they touch)."""
    vertices, faces, offset = [], [], 0
    for m in meshes:
        vertices.append(m.vertices)
        faces.append(m.faces + offset)
        offset += len(m.vertices)
    return Mesh(np.vstack(vertices), np.vstack(faces))


def test_box_is_valid():
    r = check(box())
    assert r.is_valid and r.closed and r.oriented
    assert (r.faces, r.vertices, r.components, r.genus) == (12, 8, 1, 0)
    assert r.volume == 1.0
    assert r.summary().startswith("valid: 12 faces")


@pytest.mark.parametrize("subdivisions", [0, 3])
def test_icosphere_is_valid(subdivisions):
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    r = check(sphere)
    assert r.is_valid, r.summary()
    assert r.genus == 0 and r.components == 1
    assert r.volume == pytest.approx(sphere.volume, rel=1e-12)


def test_mesh_with_a_hole_is_not_closed():
    b = box()
    r = check(Mesh(b.vertices, b.faces[1:]))
    assert not r.closed and not r.is_valid
    assert r.boundary_edges == 3 and r.nonmanifold_edges == 0
    assert r.oriented  # an open patch can still be consistently oriented
    assert "not closed" in r.summary()


def test_flipped_face_is_not_oriented():
    b = box()
    faces = b.faces.copy()
    faces[5] = faces[5, ::-1]
    r = check(Mesh(b.vertices, faces))
    assert r.closed and not r.oriented and not r.is_valid
    assert r.self_intersections == 0
    assert "not oriented" in r.summary()


def test_reversed_mesh_is_oriented_with_negative_volume():
    r = check(box().reversed())
    assert r.is_valid and r.volume == -1.0


def test_overlapping_boxes_self_intersect():
    r = check(join(box(), box((0.5, 0.5, 0.5), (1.5, 1.5, 1.5))))
    assert r.closed and r.oriented and not r.is_valid
    assert r.self_intersections > 0 and r.components == 2
    assert r.intersecting_pairs.shape == (r.self_intersections, 2)
    assert np.all(r.intersecting_pairs[:, 0] < r.intersecting_pairs[:, 1])
    assert np.all(r.intersecting_pairs[:, 0] < 12) and np.all(r.intersecting_pairs[:, 1] >= 12)
    assert "self-intersecting" in r.summary()


@pytest.mark.parametrize("lo, hi", [((1, 1, 0), (2, 2, 1)), ((1, 1, 1), (2, 2, 2))], ids=["edge", "corner"])
def test_boxes_touching_with_duplicated_vertices_are_valid(lo, hi):
    r = check(join(box(), box(lo, hi)))
    assert r.is_valid, r.summary()
    assert r.components == 2 and r.genus == 0 and r.volume == 2.0


def test_boxes_touching_along_part_of_an_edge_are_flagged():
    # the contact is a segment whose ends are no common corner positions (a T-junction between
    # the two solids), so it counts; a Boolean result splits both edges there first
    r = check(join(box(), box((1, 1, 0.5), (2, 2, 1.5))))
    assert r.self_intersections > 0
    assert [tuple(p) for p in r.intersecting_pairs.tolist()] == naive.self_intersecting_pairs(
        join(box(), box((1, 1, 0.5), (2, 2, 1.5))).vertices, join(box(), box((1, 1, 0.5), (2, 2, 1.5))).faces)


def test_boxes_sharing_a_face_are_invalid():
    # the two walls lie on each other: duplicate faces by position
    r = check(join(box(), box((1, 0, 0), (2, 1, 1))))
    assert r.self_intersections == 2 and not r.is_valid


def test_zero_area_triangle_in_a_closed_mesh():
    b = box()
    vertices = np.vstack([b.vertices, [[0.5, 0.0, 0.0]]])  # midpoint m of the edge 0-1
    m = len(vertices) - 1
    faces = [f for f in b.faces.tolist() if f != [0, 2, 1]]
    faces += [[0, 2, m], [m, 2, 1], [1, 0, m]]  # split the bottom face, close with a sliver
    r = check(Mesh(vertices, np.array(faces)))
    assert r.closed and r.oriented
    assert r.zero_area == 1 and not r.is_valid
    assert "zero-area" in r.summary()
    # the sliver hides a T-junction: m lies on the edge 0-1 of the side face [0, 1, 4], which the
    # two halves of the bottom face touch along a segment beyond their common corner
    assert r.self_intersections == 2
    assert [tuple(p) for p in r.intersecting_pairs.tolist()] == naive.self_intersecting_pairs(vertices, faces)


def test_torus_has_genus_one():
    r = check(trimesh.creation.torus(major_radius=1.0, minor_radius=0.3, major_sections=24, minor_sections=12))
    assert r.is_valid and r.genus == 1 and r.components == 1


def test_two_tori_and_a_box():
    torus = Mesh.from_trimesh(trimesh.creation.torus(1.0, 0.3, major_sections=16, minor_sections=8))
    r = check(join(torus, torus.transformed(translation=(5, 0, 0)), box((10, 0, 0), (11, 1, 1))))
    assert r.is_valid and r.components == 3 and r.genus == 2


def test_components_of_disjoint_boxes():
    r = check(join(*(box((3 * k, 0, 0), (3 * k + 1, 1, 1)) for k in range(4))))
    assert r.is_valid and r.components == 4 and r.genus == 0 and r.volume == 4.0


def test_pinched_vertex_is_reported():
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    tet_faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    vertices = np.vstack([tet, -tet[1:]])  # a mirrored tetrahedron through vertex 0
    faces = np.vstack([tet_faces, np.where(tet_faces == 0, 0, tet_faces + 3)[:, ::-1]])
    r = check((vertices, faces))
    assert r.closed and r.oriented and r.self_intersections == 0
    assert r.nonmanifold_vertices == 1 and r.components == 2


def test_empty_mesh():
    r = check(Mesh.empty())
    assert r.is_valid and r.components == 0 and r.volume == 0.0 and r.faces == 0


def test_accepts_mesh_trimesh_and_tuple():
    b = box()
    reports = [check(b), check(b.to_trimesh()), check((b.vertices, b.faces)), check((b.vertices.tolist(), b.faces))]
    assert all(r == reports[0] for r in reports)


@pytest.mark.parametrize("bad", [
    "a string",
    (np.zeros((3, 3)), np.array([[0, 1, 3]])),
    (np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]]), np.array([[0, 1, 2]])),
    (np.zeros((3, 2)), np.array([[0, 1, 2]])),
    (np.zeros((3, 3)), np.array([[0.0, 1.0, 2.0]])),
])
def test_bad_input_raises(bad):
    with pytest.raises(InputError):
        check(bad)


def test_check_or_raise():
    assert isinstance(check_or_raise(box(), "stock"), CheckReport)
    b = box()
    with pytest.raises(BooleanError, match=r"^after cut 3: INVALID: .*not closed"):
        check_or_raise(Mesh(b.vertices, b.faces[1:]), "after cut 3")


def test_report_is_frozen():
    r = check(box())
    with pytest.raises(AttributeError):
        r.closed = False


# ------------------------------------------------------------------ against the references


def _random_topology(n_vertices, n_faces):
    faces = []
    while len(faces) < n_faces:
        f = rng.choice(n_vertices, 3, replace=False)
        faces.append(f)
    return np.array(faces)


@pytest.mark.parametrize("case", range(6))
def test_topology_matches_reference(case):
    sphere = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=1))
    if case == 0:
        faces = _random_topology(6, 10)
    elif case == 1:
        faces = _random_topology(12, 40)
    elif case == 2:  # a sphere with random faces removed, flipped and repeated
        faces = sphere.faces.copy()
        faces[rng.choice(len(faces), 5, replace=False)] = faces[rng.choice(len(faces), 5, replace=False)]
        faces[:3] = faces[:3, ::-1]
        faces = faces[rng.permutation(len(faces))[:-4]]
    elif case == 3:  # pinches: two spheres glued at vertex indices
        faces = np.vstack([sphere.faces, sphere.faces + len(sphere.vertices) - 3])
    elif case == 4:
        faces = np.vstack([sphere.faces, sphere.faces[:7]])  # non-manifold edges
    else:
        faces = sphere.faces[rng.permutation(len(sphere.faces))]
    n = int(faces.max()) + 1
    vertices = rng.uniform(-1, 1, (n, 3))
    r = check((vertices, faces))
    want = naive.mesh_topology(faces)
    got = {k: getattr(r, k) for k in want}
    assert got == want


@pytest.mark.parametrize("seed", range(4))
def test_self_intersections_match_reference(seed):
    local = np.random.default_rng(100 + seed)
    if seed < 2:  # random triangles on a small grid: touching, coplanar, duplicated positions
        vertices = local.integers(0, 4, (30, 3)).astype(float)
        faces = np.array([local.choice(30, 3, replace=False) for _ in range(40)])
    else:  # a sphere with a few vertices pulled through the surface
        sphere = trimesh.creation.icosphere(subdivisions=1)
        vertices = np.array(sphere.vertices)
        pulled = local.choice(len(vertices), 3, replace=False)
        vertices[pulled] *= local.uniform(-0.5, 0.6, (3, 1))
        faces = np.array(sphere.faces)
    r = check((vertices, faces))
    assert [tuple(p) for p in r.intersecting_pairs.tolist()] == naive.self_intersecting_pairs(vertices, faces)


def test_volume_matches_mesh_volume_and_fractions():
    sphere = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=2))
    r = check(sphere)
    assert r.volume == pytest.approx(sphere.volume, rel=1e-14)
    assert r.volume == pytest.approx(float(naive.mesh_volume(sphere.vertices, sphere.faces)), rel=1e-14)


# ------------------------------------------------------------------ strict switch


def test_strict_switch():
    before = tolerance.is_strict()
    try:
        assert tolerance.strict(True) == before
        assert tolerance.is_strict() and tolerance.tol.strict
        assert tolerance.strict(False) is True
        assert not tolerance.is_strict()
    finally:
        tolerance.strict(before)


@pytest.mark.parametrize("value, on", [("1", True), ("true", True), ("ON", True), ("0", False), ("", False)])
def test_strict_from_environment(monkeypatch, value, on):
    monkeypatch.setenv("MILLSIM_STRICT", value)
    assert tolerance._strict_from_environment() is on


def test_strict_from_environment_rejects_nonsense(monkeypatch):
    monkeypatch.setenv("MILLSIM_STRICT", "perhaps")
    with pytest.warns(UserWarning, match="MILLSIM_STRICT"):
        assert tolerance._strict_from_environment() is False


def test_tolerances_are_sane():
    t = tolerance.tol
    assert 0 < t.snap <= 2.0 ** -10 and np.log2(t.snap) == int(np.log2(t.snap))  # a power of two
    assert t.cleanup < t.chord


def test_new_face_problems_are_checks_pairs_with_a_fresh_face():
    """new_face_problems (the fresh faces against all, or against `others`, alike pairs left out)
    finds exactly the improper pairs `check` finds among the pairs it is asked about."""
    from millsim.geometry.check import new_face_counts, new_face_problems

    a = Mesh.from_trimesh(trimesh.creation.icosphere(2, 1.0))
    b = a.transformed(translation=(0.4, 0.3, 0.2))
    m = Mesh(np.concatenate([a.vertices, b.vertices]), np.concatenate([a.faces, b.faces + len(a.vertices)]))
    every = {frozenset(map(int, p)) for p in check(m).intersecting_pairs}
    assert every
    rng = np.random.default_rng(4)
    for _ in range(5):
        fresh = np.sort(rng.choice(len(m.faces), 200, replace=False))
        alike = np.zeros(len(m.faces), dtype=bool)
        alike[rng.choice(fresh, 80, replace=False)] = True
        others = np.setdiff1d(rng.choice(len(m.faces), 300, replace=False), fresh)
        in_fresh = set(fresh.tolist())
        cases = [
            (dict(), {p for p in every if p & in_fresh}),
            (dict(alike=alike), {p for p in every if p & in_fresh and not all(alike[list(p)])}),
            (dict(others=others), {p for p in every if p & in_fresh and p & set(others.tolist())}),
        ]
        for kwargs, want in cases:
            zero, bad = new_face_problems(m.vertices, m.faces, fresh, **kwargs)
            assert zero == 0
            got = [frozenset(map(int, p)) for p in bad]
            assert len(got) == len(set(got)) and set(got) == want
            # the one-kernel count (the milling fast path) agrees
            others_ = kwargs.get("others", np.zeros(0, dtype=np.int64))
            alike_ = kwargs.get("alike", np.zeros(0, dtype=bool))
            assert new_face_counts(m.vertices, m.faces, fresh, others_, alike_) == (0, len(want))


def test_new_face_counts_count_zero_area_faces():
    """new_face_counts counts the fresh zero-area faces as new_face_problems does."""
    from millsim.geometry.check import new_face_counts, new_face_problems

    m = Mesh.box([0, 0, 0], [1, 1, 1])
    V = np.concatenate([m.vertices, [[0.25, 0.5, 0.5], [0.5, 0.5, 0.5], [0.75, 0.5, 0.5]]])
    F = np.concatenate([m.faces, [[8, 9, 10]]])  # a collinear face inside the box
    fresh = np.array([len(F) - 1, 0])
    zero, bad = new_face_problems(V, F, fresh)
    assert zero == 1
    assert new_face_counts(V, F, fresh, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)) == (zero, len(bad))
