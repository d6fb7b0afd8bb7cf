"""Tests of millsim.milling.cutter: closed, outward, strictly convex, grid-snapped cutter meshes."""
from fractions import Fraction

import numpy as np
import pytest

from millsim.milling.cutter import (
    DEFAULT_SEGMENTS, GRID, MAX_SEGMENTS, MIN_CHORD_TOLERANCE, Cutter, ball_end, bull_nose,
    deviation_bound, flat_end, snap_to_grid)
from millsim.errors import InputError
from millsim.geometry.mesh import Mesh

O3D_ERRBOUND = 8.0e-16  # Shewchuk's o3derrboundA = (7 + 56 eps) eps, eps = 2**-53, rounded up


# ---------------------------------------------------------------------------------------- naive
def grid_integers(points: np.ndarray) -> np.ndarray:
    """(k, 3) object array of the exact integers points / GRID (points must be on the grid)."""
    scaled = points / GRID
    assert np.array_equal(scaled, np.round(scaled)), "off the grid"
    return np.array([[int(x) for x in row] for row in scaled], dtype=object)


def orient_signs(mesh: Mesh, vertices=None) -> np.ndarray:
    """(m, q) exact sign of orient3d(face, vertex) for the given vertex indices (default all):
    +1 behind the outward face, 0 on its plane, -1 in front."""
    if vertices is None:
        vertices = np.arange(len(mesh.vertices))
    chunk = max(1, 2_000_000 // len(vertices))
    return np.vstack([_orient_block(mesh, mesh.faces[i:i + chunk], vertices)
                      for i in range(0, len(mesh.faces), chunk)])


def _orient_block(mesh: Mesh, f: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    v = mesh.vertices[vertices]
    a, b, c = (mesh.vertices[f[:, k]][:, None, :] for k in range(3))
    ad, bd, cd = a - v[None], b - v[None], c - v[None]
    det = (ad[..., 0] * (bd[..., 1] * cd[..., 2] - bd[..., 2] * cd[..., 1])
           + bd[..., 0] * (cd[..., 1] * ad[..., 2] - cd[..., 2] * ad[..., 1])
           + cd[..., 0] * (ad[..., 1] * bd[..., 2] - ad[..., 2] * bd[..., 1]))
    permanent = ((np.abs(bd[..., 0] * cd[..., 1]) + np.abs(cd[..., 0] * bd[..., 1])) * np.abs(ad[..., 2])
                 + (np.abs(cd[..., 0] * ad[..., 1]) + np.abs(ad[..., 0] * cd[..., 1])) * np.abs(bd[..., 2])
                 + (np.abs(ad[..., 0] * bd[..., 1]) + np.abs(bd[..., 0] * ad[..., 1])) * np.abs(cd[..., 2]))
    signs = np.sign(det).astype(np.int8)
    unsure = (np.abs(det) <= O3D_ERRBOUND * permanent) & (permanent > 0)
    if np.any(unsure):
        xi = grid_integers(mesh.vertices)
        fi, qi = np.nonzero(unsure)
        vi = vertices[qi]
        ad, bd, cd = xi[f[fi, 0]] - xi[vi], xi[f[fi, 1]] - xi[vi], xi[f[fi, 2]] - xi[vi]
        exact = (ad[:, 0] * (bd[:, 1] * cd[:, 2] - bd[:, 2] * cd[:, 1])
                 + bd[:, 0] * (cd[:, 1] * ad[:, 2] - cd[:, 2] * ad[:, 1])
                 + cd[:, 0] * (ad[:, 1] * bd[:, 2] - ad[:, 2] * bd[:, 1]))
        signs[fi, qi] = [(e > 0) - (e < 0) for e in exact]
    return signs


def assert_valid_cutter(mesh: Mesh, length: float) -> None:
    """Closed, oriented, on the grid, no zero-area face, strictly convex but for the disks."""
    v, f = mesh.vertices, mesh.faces
    n = len(v)
    tails, heads = f.ravel(), np.roll(f, -1, axis=1).ravel()
    keys = tails * n + heads
    assert len(np.unique(keys)) == len(keys), "a directed edge occurs twice"
    assert np.all(np.isin(heads * n + tails, keys)), "an edge has no twin"
    assert np.array_equal(np.unique(f), np.arange(n)), "unused vertex"
    assert n - len(keys) // 2 + len(f) == 2, "not a sphere"
    xi = grid_integers(v)
    e1, e2 = xi[f[:, 1]] - xi[f[:, 0]], xi[f[:, 2]] - xi[f[:, 0]]
    normal_z = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    normal_x = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    normal_y = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    assert not np.any((normal_x == 0) & (normal_y == 0) & (normal_z == 0)), "zero-area face"
    assert mesh.volume > 0, "inward"
    top = float(snap_to_grid(length))
    assert v[:, 2].min() == 0.0 and v[:, 2].max() == top
    # every vertex against every face plane; for big meshes a random sample of vertices (all
    # vertices of the neighbouring faces included via the far corner of each edge's twin)
    if len(f) * n <= 4_000_000:
        queries = np.arange(n)
    else:
        rng = np.random.default_rng(5)
        queries = np.unique(np.concatenate([rng.choice(n, 100, replace=False), [0, n - 1]]))
    signs = orient_signs(mesh, queries)
    assert signs.min() >= 0, "not convex"
    _assert_locally_strictly_convex(mesh, xi, top)
    # a vertex on a face plane is one of its corners, or both lie in a flat disk
    on_plane = signs == 0
    on_plane &= ~np.any(f[:, :, None] == queries[None, None, :], axis=1)
    fi, qi = np.nonzero(on_plane)
    vi = queries[qi]
    face_z = v[f[fi]][:, :, 2]
    in_disk = np.all(face_z == face_z[:, :1], axis=1) & np.isin(face_z[:, 0], (0.0, top))
    assert np.all(in_disk & (v[vi, 2] == face_z[:, 0])), "coplanar faces off the flat disks"


def _assert_locally_strictly_convex(mesh: Mesh, xi: np.ndarray, top: float) -> None:
    """Exact dihedral test at every edge: the far corner of the twin face is strictly behind,
    or on the plane only inside a flat disk."""
    v, f = mesh.vertices, mesh.faces
    n = len(v)
    tails, heads = f.ravel(), np.roll(f, -1, axis=1).ravel()
    order = np.argsort(tails * n + heads)
    twin = order[np.searchsorted((tails * n + heads)[order], heads * n + tails)]
    far = f.ravel()[3 * (twin // 3) + (twin % 3 + 2) % 3]
    face = np.arange(3 * len(f)) // 3
    a, b, c, d = xi[f[face, 0]], xi[f[face, 1]], xi[f[face, 2]], xi[far]
    e1, e2, e3 = b - a, c - a, d - a
    side = (e3[:, 0] * (e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1])
            + e3[:, 1] * (e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2])
            + e3[:, 2] * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]))
    assert all(s <= 0 for s in side), "reflex edge"
    flat = np.array([s == 0 for s in side])
    z = v[f[face[flat]]][:, :, 2]
    assert np.all((z == z[:, :1]) & np.isin(z[:, :1], (0.0, top))), "coplanar pair off the disks"


def true_support(u: np.ndarray, radius: float, corner_radius: float, length: float) -> np.ndarray:
    """Support function of the true cutter solid for unit directions u (k, 3)."""
    uh, uz = np.hypot(u[:, 0], u[:, 1]), u[:, 2]
    inner = radius - corner_radius
    upper = radius * uh + length * uz                      # top rim
    lower = inner * uh + corner_radius * uz + corner_radius  # bottom arc / rim (|u| = 1)
    return np.where(uz >= 0, upper, lower)


def sampled_hausdorff(mesh: Mesh, radius, corner_radius, length, count=6000) -> float:
    """max over sampled directions of h_true(u) - h_mesh(u): the Hausdorff distance of convex
    bodies when the mesh is inside the true solid (sampling can only underestimate it)."""
    rng = np.random.default_rng(3)
    u = rng.normal(size=(count, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    chunk = max(1, 4_000_000 // len(mesh.vertices))
    h_mesh = np.concatenate([np.max(u[i:i + chunk] @ mesh.vertices.T, axis=1)
                             for i in range(0, count, chunk)])
    return float(np.max(true_support(u, radius, corner_radius, length) - h_mesh))


def true_profile_gap(mesh: Mesh, radius, corner_radius, length) -> float:
    """Largest distance of a mesh vertex outside the true solid (radially, in the profile)."""
    v = mesh.vertices
    rho, z = np.hypot(v[:, 0], v[:, 1]), v[:, 2]
    inner = radius - corner_radius
    on_arc = z < corner_radius
    arc_distance = np.hypot(np.maximum(rho - inner, 0), z - corner_radius) - corner_radius
    outside = np.where(on_arc, arc_distance, rho - radius)
    return float(max(outside.max(), (-z).max(), (z - length).max()))


# ---------------------------------------------------------------------------------------- shapes
SHAPES = [
    ("ball-default", lambda: ball_end(10, 30), 5.0, 5.0, 30.0),
    ("ball-8", lambda: ball_end(6, 20, segments=8), 3.0, 3.0, 20.0),
    ("ball-3", lambda: ball_end(6, 20, segments=3), 3.0, 3.0, 20.0),
    ("ball-odd", lambda: ball_end(6, 20, segments=13), 3.0, 3.0, 20.0),
    ("ball-stubby", lambda: ball_end(10, 5.01), 5.0, 5.0, 5.01),
    ("ball-tiny", lambda: ball_end(0.2, 3, segments=24), 0.1, 0.1, 3.0),
    ("flat-default", lambda: flat_end(6, 20), 3.0, 0.0, 20.0),
    ("flat-3", lambda: flat_end(6, 20, segments=3), 3.0, 0.0, 20.0),
    ("flat-short", lambda: flat_end(20, 0.5, segments=64), 10.0, 0.0, 0.5),
    ("bull", lambda: bull_nose(10, 1, 25), 5.0, 1.0, 25.0),
    ("bull-tiny-corner", lambda: bull_nose(10, 0.01, 20), 5.0, 0.01, 20.0),
    ("bull-nearly-ball", lambda: bull_nose(10, 4.9, 20), 5.0, 4.9, 20.0),
    ("bull-as-ball", lambda: bull_nose(10, 5, 20), 5.0, 5.0, 20.0),
    ("bull-zero-corner", lambda: bull_nose(10, 0, 20), 5.0, 0.0, 20.0),
    ("bull-stubby", lambda: bull_nose(12, 3, 3.0001, segments=48), 6.0, 3.0, 3.0001),
    ("ball-fine", lambda: ball_end(6, 20, segments=256), 3.0, 3.0, 20.0),
]


@pytest.mark.parametrize("name,build,radius,corner,length", SHAPES, ids=[s[0] for s in SHAPES])
def test_cutter_meshes_are_valid(name, build, radius, corner, length):
    mesh = build()
    assert_valid_cutter(mesh, length)
    assert true_profile_gap(mesh, radius, corner, length) <= GRID
    rho = np.hypot(mesh.vertices[:, 0], mesh.vertices[:, 1])
    assert rho.max() <= radius + GRID


def test_project_checker_accepts_cutters():
    from millsim.geometry.check import check

    for _, build, _, _, _ in SHAPES[:-1]:
        report = check(build())
        assert report.is_valid and report.components == 1 and report.genus == 0, report.summary()


def test_ball_tip_is_at_the_origin():
    mesh = ball_end(8, 20)
    assert np.any(np.all(mesh.vertices == 0.0, axis=1))


def test_ball_volume_converges():
    r, length = 4.0, 15.0
    true = 2 / 3 * np.pi * r ** 3 + np.pi * r ** 2 * (length - r)
    errors = [(true - ball_end(2 * r, length, segments=n).volume) / true for n in (8, 16, 32, 64, 128)]
    assert all(e > 0 for e in errors)  # inscribed
    assert all(a > 2.5 * b for a, b in zip(errors[:-1], errors[1:]))  # about quadratic
    assert errors[-1] < 1e-3


@pytest.mark.parametrize("shape", [("ball", 6.0, 3.0, 20.0), ("flat", 8.0, 0.0, 15.0),
                                   ("bull", 12.0, 2.0, 25.0), ("bull", 10.0, 0.3, 12.0)])
@pytest.mark.parametrize("tolerance", [0.1, 0.01, 0.001])
def test_chord_tolerance_is_met(shape, tolerance):
    kind, diameter, corner, length = shape
    cutter = Cutter(kind, diameter, length, corner_radius=corner, chord_tolerance=tolerance)
    mesh = cutter.mesh()
    assert deviation_bound(cutter) <= tolerance
    assert sampled_hausdorff(mesh, diameter / 2, corner, length) <= tolerance + GRID
    assert true_profile_gap(mesh, diameter / 2, corner, length) <= GRID


def test_chord_tolerance_is_not_wasteful():
    """The bound is within a small factor of the real deviation, so meshes are not oversized."""
    cutter = Cutter("ball", 10, 30, chord_tolerance=0.01)
    measured = sampled_hausdorff(cutter.mesh(), 5.0, 5.0, 30.0)
    assert measured > 0.25 * 0.01
    finer = Cutter("ball", 10, 30, chord_tolerance=0.0025)
    assert len(finer.mesh().faces) > 2.5 * len(cutter.mesh().faces)


def test_fine_chord_tolerance_still_strictly_convex():
    mesh = bull_nose(4, 0.5, 8, chord_tolerance=0.0005)
    assert_valid_cutter(mesh, 8.0)


def test_grid():
    assert GRID == 2.0 ** -20
    assert snap_to_grid(0.1) * 2 ** 20 == round(0.1 * 2 ** 20)
    assert snap_to_grid(-0.0) == 0.0 and np.signbit(snap_to_grid(-1e-9)) == False  # noqa: E712
    mesh = ball_end(6.123456789, 17.3)
    assert np.array_equal(mesh.vertices, snap_to_grid(mesh.vertices))


def test_cutter_dataclass():
    cutter = Cutter("ball_end", 6, 20, segments=16)
    assert cutter.type == "ball" and cutter.corner_radius == 3.0 and cutter.radius == 3.0
    assert cutter.mesh() is cutter.mesh()  # cached: the sweep plan is built once
    same = ball_end(6, 20, segments=16)
    assert np.array_equal(same.vertices, cutter.mesh().vertices)
    assert np.array_equal(same.faces, cutter.mesh().faces)
    assert Cutter("bull_nose", 10, 25, corner_radius=1).type == "bull"
    assert Cutter("flat", 6, 20).mesh().vertices.shape == (2 * DEFAULT_SEGMENTS, 3)


@pytest.mark.parametrize("call,parameter", [
    (lambda: ball_end(-1, 10), "diameter"),
    (lambda: ball_end(0, 10), "diameter"),
    (lambda: ball_end(float("nan"), 10), "diameter"),
    (lambda: ball_end("6", 10), "diameter"),
    (lambda: flat_end(6, 0), "length"),
    (lambda: flat_end(6, -3), "length"),
    (lambda: ball_end(6, 3), "length"),
    (lambda: bull_nose(6, 1, 1), "length"),
    (lambda: bull_nose(6, 3.5, 10), "corner_radius"),
    (lambda: bull_nose(6, -0.5, 10), "corner_radius"),
    (lambda: ball_end(6, 10, segments=2), "segments"),
    (lambda: ball_end(6, 10, segments=MAX_SEGMENTS + 1), "segments"),
    (lambda: ball_end(6, 10, segments=12.0), "segments"),
    (lambda: ball_end(6, 10, segments=True), "segments"),
    (lambda: ball_end(6, 10, chord_tolerance=0), "chord_tolerance"),
    (lambda: ball_end(6, 10, chord_tolerance=MIN_CHORD_TOLERANCE / 2), "chord_tolerance"),
    (lambda: ball_end(6, 10, segments=16, chord_tolerance=0.01), "chord_tolerance"),
    (lambda: ball_end(200, 300, chord_tolerance=MIN_CHORD_TOLERANCE), "chord_tolerance"),
    (lambda: Cutter("drill", 6, 10), "type"),
    (lambda: Cutter("ball", 6, 10, corner_radius=1), "corner_radius"),
    (lambda: Cutter("flat", 6, 10, corner_radius=1), "corner_radius"),
])
def test_bad_parameters_raise_naming_them(call, parameter):
    with pytest.raises(InputError, match=parameter):
        call()


def test_too_fine_for_the_grid_raises():
    with pytest.raises(InputError, match="segments"):
        ball_end(0.01, 1, segments=1024)


def test_exact_helper_sees_coplanarity():
    """The naive predicate itself: a unit cube has exactly coplanar pairs and nothing in front."""
    box = Mesh.box([0, 0, 0], [1, 1, 1])
    signs = orient_signs(box)
    assert signs.min() == 0 and np.count_nonzero(signs == 0) == 12 * 4
    assert Fraction(float(snap_to_grid(1 / 3))).denominator <= 2 ** 20


@pytest.mark.parametrize("spec", [dict(type="ball", diameter=6, length=30, segments=32),
                                  dict(type="flat", diameter=6, length=30, segments=16),
                                  dict(type="bull", diameter=10, length=40, corner_radius=1, chord_tolerance=0.01),
                                  dict(type="ball", diameter=3.175, length=25.4, segments=32)])
def test_the_shank_lies_inside_every_section_of_the_cutters_flank(spec):
    """cutter.shank: a closed convex prism on the cutter's top plane, whose section fits inside
    the cutter's flank at every height (moved down over the flank, nothing of it is outside the
    cutter), and nearly fills it."""
    from booleans_oracle import to_manifold

    from millsim import check
    from millsim.milling.cutter import Cutter, shank
    from millsim.milling.sweep import prepare

    cutter = Cutter(**spec).mesh()
    levels = np.unique(cutter.vertices[:, 2])
    height = levels[-1] - levels[-2]   # the flank: the band from the ring below the top to the top
    prism = shank(cutter, 7)
    assert check(prism).is_valid and prism.vertices[:, 2].min() == levels[-1]
    prepare(prism)   # strictly convex, as a sweep needs
    over_flank = shank(cutter, height)   # a multiple of the grid step, as the levels are
    lowered = Mesh(over_flank.vertices - [0.0, 0.0, height], over_flank.faces)
    assert (to_manifold(lowered) - to_manifold(cutter)).volume() < 1e-9 * lowered.volume
    r = spec["diameter"] / 2
    assert 0.95 * np.pi * r * r * 7 < prism.volume < np.pi * r * r * 7   # 16 segments: 0.956
