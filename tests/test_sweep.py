"""Tests of millsim.milling.sweep: the swept solid of a convex cutter along a line is exactly the convex
hull of its two placements.

Exactness argument used by `assert_exact_hull`: the result is closed and oriented, every one of
its vertices is a placement vertex, and every placement vertex is behind or on every face plane
(exact predicate). A closed oriented surface all of whose vertices lie behind all its face planes
bounds a convex solid; it contains both placements and is spanned by their points, so it is their
hull. Volumes are then compared with qhull (trimesh) and manifold3d as independent oracles.
"""
from fractions import Fraction

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from manifold3d import Manifold

from millsim.milling.cutter import GRID, ball_end, bull_nose, flat_end, snap_to_grid
from millsim.errors import InputError
from millsim.geometry.mesh import Mesh
from millsim.milling.sweep import prepare, sweep

# ---------------------------------------------------------------------------------------- naive
O3D_ERRBOUND = 8.0e-16  # Shewchuk's o3derrboundA = (7 + 56 eps) eps, eps = 2**-53, rounded up


def exact_integers(points: np.ndarray) -> np.ndarray:
    """(k, 3) object array of ints: points times their common power-of-two denominator."""
    den = max(Fraction(float(x)).denominator for x in np.unique(points))
    return np.array([[int(Fraction(float(x)) * den) for x in row] for row in points], dtype=object)


def orient_signs(points: np.ndarray, faces: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """(m, q) int8 exact sign of Shewchuk's orient3d(a, b, c, x) for every face (a, b, c) and query
    point x: +1 when x is strictly behind the outward face, 0 on its plane, -1 in front."""
    chunk = max(1, 2_000_000 // max(1, len(queries)))
    return np.vstack([_orient_block(points, faces[i:i + chunk], queries)
                      for i in range(0, len(faces), chunk)])


def _orient_block(points: np.ndarray, faces: np.ndarray, queries: np.ndarray) -> np.ndarray:
    a, b, c = (points[faces[:, k]][:, None, :] for k in range(3))
    x = queries[None, :, :]
    ad, bd, cd = a - x, b - x, c - x
    det = (ad[..., 0] * (bd[..., 1] * cd[..., 2] - bd[..., 2] * cd[..., 1])
           + bd[..., 0] * (cd[..., 1] * ad[..., 2] - cd[..., 2] * ad[..., 1])
           + cd[..., 0] * (ad[..., 1] * bd[..., 2] - ad[..., 2] * bd[..., 1]))
    permanent = ((np.abs(bd[..., 0] * cd[..., 1]) + np.abs(cd[..., 0] * bd[..., 1])) * np.abs(ad[..., 2])
                 + (np.abs(cd[..., 0] * ad[..., 1]) + np.abs(ad[..., 0] * cd[..., 1])) * np.abs(bd[..., 2])
                 + (np.abs(ad[..., 0] * bd[..., 1]) + np.abs(bd[..., 0] * ad[..., 1])) * np.abs(cd[..., 2]))
    signs = np.sign(det).astype(np.int8)
    unsure = np.abs(det) <= O3D_ERRBOUND * permanent
    unsure &= permanent > 0  # a zero permanent means every term is exactly zero
    if np.any(unsure):
        ints = exact_integers(np.vstack([points, queries]))
        pi, qi = ints[: len(points)], ints[len(points):]
        fi, xi = np.nonzero(unsure)
        a, b, c, x = pi[faces[fi, 0]], pi[faces[fi, 1]], pi[faces[fi, 2]], qi[xi]
        ad, bd, cd = a - x, b - x, c - x
        exact = (ad[:, 0] * (bd[:, 1] * cd[:, 2] - bd[:, 2] * cd[:, 1])
                 + bd[:, 0] * (cd[:, 1] * ad[:, 2] - cd[:, 2] * ad[:, 1])
                 + cd[:, 0] * (ad[:, 1] * bd[:, 2] - ad[:, 2] * bd[:, 1]))
        signs[fi, xi] = [(e > 0) - (e < 0) for e in exact]
    return signs


def assert_closed_oriented(mesh: Mesh) -> None:
    """Every directed edge exactly once, and its twin present; no unused vertex."""
    f = mesh.faces
    tails, heads = f.ravel(), np.roll(f, -1, axis=1).ravel()
    n = len(mesh.vertices)
    keys = tails * n + heads
    assert len(np.unique(keys)) == len(keys), "a directed edge occurs twice"
    assert np.all(np.isin(heads * n + tails, keys)), "an edge has no twin"
    assert np.array_equal(np.unique(f), np.arange(n)), "unused vertices"
    assert len(np.unique(mesh.vertices, axis=0)) == n, "two vertices at one point"


def assert_no_zero_area(mesh: Mesh) -> None:
    xi = exact_integers(mesh.vertices)
    a, b, c = (xi[mesh.faces[:, k]] for k in range(3))
    e1, e2 = b - a, c - a
    n = np.stack([e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1], e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
                  e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]], axis=1)
    assert not np.any(np.all(n == 0, axis=1)), "zero-area triangle"


def assert_no_folds(mesh: Mesh) -> None:
    """No two adjacent faces are coplanar with opposite normals (a zero-volume fin)."""
    f = mesh.faces
    n = len(mesh.vertices)
    tails, heads = f.ravel(), np.roll(f, -1, axis=1).ravel()
    position = {k: h for h, k in enumerate((tails * n + heads).tolist())}
    twin_face = np.array([position[k] for k in (heads * n + tails).tolist()]) // 3
    t = mesh.triangles
    normals = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    cosines = np.einsum("ij,ij->i", normals[np.arange(3 * len(f)) // 3], normals[twin_face])
    assert cosines.min() > -1 + 1e-9


def assert_exact_hull(result: Mesh, cutter: Mesh, p0, p1) -> None:
    """`result` is exactly conv(cutter + p0, cutter + p1); see the module notes."""
    assert_closed_oriented(result)
    assert_no_zero_area(result)
    placements = np.vstack([cutter.vertices + p0, cutter.vertices + p1])
    as_rows = {tuple(v) for v in placements.tolist()}
    assert all(tuple(v) in as_rows for v in result.vertices.tolist()), "vertex not a placement vertex"
    sides = orient_signs(result.vertices, result.faces, np.vstack([result.vertices, placements]))
    assert sides.min() >= 0, "not convex or does not contain both placements"
    assert result.volume > 0


def hull_volumes(cutter: Mesh, p0, p1):
    points = np.vstack([cutter.vertices + p0, cutter.vertices + p1])
    qhull = trimesh.convex.convex_hull(points)
    manifold = Manifold.hull_points(points)
    return qhull.volume, qhull.area, manifold.volume()


def shadow_area(mesh: Mesh, direction) -> float:
    """Area of the projection of a convex mesh on the plane normal to `direction`."""
    u = np.asarray(direction, float) / np.linalg.norm(direction)
    t = mesh.triangles
    crosses = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    return 0.25 * np.abs(crosses @ u).sum()


# ---------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def ball():
    return ball_end(10, 30, segments=32)


@pytest.fixture(scope="module")
def cutters(ball):
    return {"ball": ball, "flat": flat_end(6, 20, segments=24), "bull": bull_nose(12, 2, 25, segments=32)}


def facet_directions(cutter: Mesh):
    """Directions exactly parallel to a non-disk facet of the ball: along one of its edges, and
    inside its plane but along no edge; on the hemisphere and on the cylinder."""
    v, f = cutter.vertices, cutter.faces
    centroid_z = v[f].mean(axis=1)[:, 2]
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    slanted = np.flatnonzero((np.abs(normals[:, 2]) > 1e-9) & (np.abs(normals[:, 0]) > 1e-9))
    sphere = slanted[np.argmin(np.abs(centroid_z[slanted] - 2.0))]
    cylinder = slanted[np.argmax(centroid_z[slanted])]
    out = {}
    for name, face in (("sphere", sphere), ("cylinder", cylinder)):
        a, b, c = v[f[face]]
        out[f"{name}-edge"] = 7 * (b - a)
        out[f"{name}-inside"] = 3 * (b - a) + 2 * (c - a)
        out[f"{name}-edge-back"] = -(c - b)
    return out


NAMED = {
    "plunge-down": (0, 0, -5),
    "plunge-up": (0, 0, 5),
    "x": (12, 0, 0),
    "-x": (-12, 0, 0),
    "y": (0, 12, 0),
    "xy-diagonal": (5, 5, 0),
    "horizontal-skew": (3, -7, 0),
    "ramp-45-x": (4, 0, -4),
    "ramp-45-y": (0, -4, 4),
    "ramp-3d": (3, 4, -5),
    "tiny-x": (GRID, 0, 0),
    "tiny-z": (0, 0, -GRID),
    "tiny-1e-6": tuple(snap_to_grid([1e-6, 0, 0])),
    "tiny-3d": (GRID, 2 * GRID, -3 * GRID),
    "long-x": (1000, 0, 0),
    "long-ramp": (1000, 250, -10),
    "long-down": (0, 0, -1000),
}


# ---------------------------------------------------------------------------------------- tests
@pytest.mark.parametrize("kind", ["ball", "flat", "bull"])
@pytest.mark.parametrize("name", list(NAMED))
def test_named_directions_are_exact_hulls(cutters, kind, name):
    cutter = cutters[kind]
    p0 = snap_to_grid([1.25, -3.5, 2.0])
    p1 = p0 + np.array(NAMED[name], dtype=float)
    result = sweep(cutter, p0, p1)
    assert_exact_hull(result, cutter, p0, p1)
    qhull_volume, qhull_area, manifold_volume = hull_volumes(cutter, p0, p1)
    d = p1 - p0
    assert result.volume == pytest.approx(qhull_volume, rel=1e-9)
    # manifold3d is an oracle only for moves beyond its own epsilon (~1e-6 relative to the
    # extent): for grid-sized moves 3.x merged the two copies (the cutter's volume) and 4.0.0
    # returns a hull of about twice the cutter's volume (4486.04 mm^3 for the ball's tiny-z
    # move, whose exact hull qhull and the shadow formula give as 2211.37 mm^3)
    if np.linalg.norm(d) > 1e-3:
        assert result.volume == pytest.approx(manifold_volume, rel=1e-9)
    assert result.area == pytest.approx(qhull_area, rel=1e-9)  # no doubled coplanar faces
    expected = cutter.volume + np.linalg.norm(d) * shadow_area(cutter, d)
    assert result.volume == pytest.approx(expected, rel=1e-11)


@pytest.mark.parametrize("name", ["sphere-edge", "sphere-inside", "sphere-edge-back",
                                  "cylinder-edge", "cylinder-inside", "cylinder-edge-back"])
def test_directions_parallel_to_a_facet(ball, name):
    d = facet_directions(ball)[name]
    plan = prepare(ball)
    p0 = snap_to_grid([0.5, 0.25, -1.0])
    signs = plan.face_signs(p0, p0 + d)
    assert np.count_nonzero(signs == 0) >= 1  # the facet is exactly parallel
    result = sweep(ball, p0, p0 + d)
    assert_exact_hull(result, ball, p0, p0 + d)
    qhull_volume, qhull_area, manifold_volume = hull_volumes(ball, p0, p0 + d)
    assert result.volume == pytest.approx(qhull_volume, rel=1e-9)
    assert result.volume == pytest.approx(manifold_volume, rel=1e-9)
    assert result.area == pytest.approx(qhull_area, rel=1e-9)


def test_horizontal_move_stretches_the_top_disk(ball):
    """The top disk is parallel to a horizontal move: one planar facet on top, no duplicate."""
    result = sweep(ball, np.zeros(3), np.array([20.0, 0, 0]))
    t = result.triangles
    on_top = np.all(t[:, :, 2] == 30.0, axis=1)
    assert np.count_nonzero(on_top) >= 1
    normals = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    assert np.all(normals[on_top, 2] > 0)
    top_area = 0.5 * normals[on_top, 2].sum()
    disk = ball.triangles[np.all(ball.triangles[:, :, 2] == 30.0, axis=1)]
    disk_area = 0.5 * np.cross(disk[:, 1] - disk[:, 0], disk[:, 2] - disk[:, 0])[:, 2].sum()
    width = np.ptp(ball.vertices[ball.vertices[:, 2] == 30.0][:, 1])
    assert top_area == pytest.approx(disk_area + 20.0 * width, rel=1e-12)
    assert_no_folds(result)


def test_vertices_are_exact_translates(ball):
    p0 = snap_to_grid([101.3, -7.7, 3.3])
    p1 = snap_to_grid([-55.1, 12.9, -0.4])
    result = sweep(ball, p0, p1)
    exact = {tuple(v) for v in np.vstack([ball.vertices + p0, ball.vertices + p1]).tolist()}
    assert all(tuple(v) in exact for v in result.vertices.tolist())
    # on the grid, float addition is exact: subtracting gives back the cutter vertex bit for bit
    back = {tuple(v) for v in ball.vertices.tolist()}
    assert all(tuple(v - p0) in back or tuple(v - p1) in back for v in result.vertices)


def test_project_checker_accepts_sweeps(cutters):
    from millsim.geometry.check import check

    for cutter in cutters.values():
        for d in [(0, 0, -5), (12, 0, 0), (5, 5, 0), (3, 4, -5), (GRID, 0, 0)]:
            report = check(sweep(cutter, np.zeros(3), np.array(d, dtype=float)))
            assert report.is_valid and report.components == 1 and report.genus == 0, report.summary()


def test_plan_is_built_once_per_mesh(ball):
    assert prepare(ball) is prepare(ball)
    assert prepare(ball).face_signs([0, 0, 0], [0, 0, 1]).dtype == np.int8


def test_zero_length_move_is_none(ball):
    assert sweep(ball, [1, 2, 3], [1, 2, 3]) is None
    assert sweep(ball, np.array([0.0, 0, 0]), np.array([-0.0, 0, 0])) is None


def test_off_grid_points_keep_exact_combinatorics(ball):
    """Points off the grid: the decision is still exact; coordinates are rounded sums."""
    p0, p1 = np.array([0.1, 0.2, 0.3]), np.array([5.1, 5.2, 0.3])
    result = sweep(ball, p0, p1)
    assert_closed_oriented(result)
    qhull_volume, _, _ = hull_volumes(ball, p0, p1)
    assert result.volume == pytest.approx(qhull_volume, rel=1e-9)


@pytest.mark.parametrize("bad", [[0, 0], [0, 0, np.nan], [0, 0, np.inf], "abc", [[0, 0, 0]]])
def test_bad_points_raise(ball, bad):
    with pytest.raises(InputError):
        sweep(ball, bad, [1, 2, 3])


def test_non_convex_or_open_cutter_is_rejected():
    box = Mesh.box([0, 0, 0], [1, 1, 1])
    with pytest.raises(InputError, match="closed"):
        prepare(Mesh(box.vertices, box.faces[:-1]))
    dented = box.vertices.copy()
    dented[7] = [0.5, 0.5, 0.5]  # pull a corner inside
    with pytest.raises(InputError, match="convex"):
        prepare(Mesh(dented, box.faces))


def test_box_cutter_with_coplanar_pairs():
    """A general convex mesh whose facets are all two-triangle squares."""
    box = Mesh.box([-1, -1, 0], [1, 1, 2])
    for d in [(3, 0, 0), (0, 0, 3), (2, 2, 0), (2, 2, 2), (1, 0, 1), (0, 3, -1)]:
        p1 = np.array(d, dtype=float)
        result = sweep(box, np.zeros(3), p1)
        assert_exact_hull(result, box, np.zeros(3), p1)
        assert_no_folds(result)
        assert result.volume == pytest.approx(hull_volumes(box, np.zeros(3), p1)[0], rel=1e-12)


def test_general_convex_mesh_with_huge_and_fine_coordinates():
    """Coordinates no int64 grid can hold exactly take the Python-int path."""
    box = Mesh.box([0.1, 0.2, 1e-7], [1e9, 3.7, 0.3])
    for d in [(1.0, 1.0, 1.0), (0.0, 0.0, 1.0), (5.0, 0.0, 0.0), (0.0, 1e-9, 0.0)]:
        result = sweep(box, np.zeros(3), np.array(d))
        assert_exact_hull(result, box, np.zeros(3), np.array(d))
        expected = box.volume + np.linalg.norm(d) * shadow_area(box, d)
        assert result.volume == pytest.approx(expected, rel=1e-12)


def naive_face_signs(cutter: Mesh, p0, p1) -> np.ndarray:
    """sign(n_f · (p1 - p0)) with Fractions throughout."""
    d = [Fraction(float(b)) - Fraction(float(a)) for a, b in zip(p0, p1)]
    out = []
    for face in cutter.faces:
        a, b, c = ([Fraction(float(x)) for x in cutter.vertices[i]] for i in face)
        e1 = [b[k] - a[k] for k in range(3)]
        e2 = [c[k] - a[k] for k in range(3)]
        n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]]
        dot = sum(n[k] * d[k] for k in range(3))
        out.append((dot > 0) - (dot < 0))
    return np.array(out, dtype=np.int8)


def test_face_signs_match_naive_reference(ball):
    plan = prepare(ball)
    rng = np.random.default_rng(7)
    cases = [np.array(v, float) for v in NAMED.values()] + list(facet_directions(ball).values())
    cases += [rng.normal(size=3) for _ in range(5)]
    cases += [np.array([1e-300, 1.0, 0.0]), np.array([5e-324, 0.0, 0.0])]
    for d in cases:
        for p0 in (np.zeros(3), np.array([0.1, -0.7, 1e8])):
            p1 = p0 + d
            if np.array_equal(p0, p1):
                continue
            assert np.array_equal(plan.face_signs(p0, p1), naive_face_signs(ball, p0, p1))


def test_sweep_kernel_is_the_signs_and_the_assembly(ball):
    """sweep._sweep_kernel (signs and solid in one call) gives _assemble's solid from the exact
    signs, or says a sign is ambiguous (the sweep then takes the exact path)."""
    from millsim.milling.sweep import _assemble, _sweep_kernel

    plan = prepare(ball)
    rng = np.random.default_rng(5)
    cases = [np.array(v, float) for v in NAMED.values()] + [rng.normal(size=3) for _ in range(5)]
    cases += list(facet_directions(ball).values())  # parallel to a facet: the filter cannot tell
    seen = set()
    for d in cases:
        p0 = np.array([0.1, -0.7, 2.0])
        p1 = p0 + d
        if np.array_equal(p0, p1):
            continue
        args = (plan.edges, plan.group_face, plan.group_ptr, plan.group_verts, plan.group_nbrs, plan.max_polygon)
        ambiguous, vertices, faces = _sweep_kernel(plan.normals, plan.vertices, p0, p1, plan.faces, *args)
        seen.add(bool(ambiguous))
        if not ambiguous:
            want = _assemble(plan.vertices, p0, p1, plan.faces, plan.face_signs(p0, p1), *args)
            assert np.array_equal(vertices, want[0]) and np.array_equal(faces, want[1])
    assert seen == {False, True}


def test_horizontal_ball_sweep_matches_analytic_volume():
    """Ball-end cutter along a horizontal line of length L: cutter + L * (rectangle + half disk),
    converging as the tessellation refines."""
    r, length, move = 3.0, 12.0, 40.0
    true_cutter = 2 / 3 * np.pi * r ** 3 + np.pi * r ** 2 * (length - r)
    expected = true_cutter + move * (2 * r * (length - r) + np.pi * r ** 2 / 2)
    errors = []
    for segments in (16, 32, 64):
        cutter = ball_end(2 * r, length, segments=segments)
        result = sweep(cutter, np.zeros(3), np.array([move, 0, 0]))
        errors.append(abs(result.volume - expected) / expected)
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 2e-3


SMALL = {}


def small_cutter(kind):
    if kind not in SMALL:
        SMALL[kind] = {"ball": lambda: ball_end(4, 9, segments=16),
                       "bull": lambda: bull_nose(8, 1.5, 10, segments=16),
                       "flat": lambda: flat_end(3, 8, segments=12)}[kind]()
    return SMALL[kind]


grid_coordinate = st.integers(-2 ** 24, 2 ** 24).map(lambda k: k * GRID * 8)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(["ball", "bull", "flat"]),
       p0=st.tuples(grid_coordinate, grid_coordinate, grid_coordinate),
       d=st.tuples(grid_coordinate, grid_coordinate, grid_coordinate),
       flatten=st.sampled_from([None, 0, 1, 2]))
def test_random_directions_are_exact_hulls(kind, p0, d, flatten):
    cutter = small_cutter(kind)
    p0, d = np.array(p0), np.array(d)
    if flatten is not None:
        d[flatten] = 0.0  # moves in coordinate planes hit the disks' and walls' degeneracies
    p1 = p0 + d
    result = sweep(cutter, p0, p1)
    if np.array_equal(p0, p1):
        assert result is None
        return
    assert_exact_hull(result, cutter, p0, p1)
    expected = cutter.volume + np.linalg.norm(d) * shadow_area(cutter, d)
    assert result.volume == pytest.approx(expected, rel=1e-9)
    assert result.volume == pytest.approx(hull_volumes(cutter, p0, p1)[0], rel=1e-9)
