"""Arc geometry and linearisation: LinuxCNC's centre checks, swept angles, chord tolerance."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcode_reference import deviation_from_arc
from millsim.errors import GCodeError, InputError
from millsim.toolpath.arcs import (
    PLANE_AXES, arc_geometry, arc_points, center_from_radius, check_center, chord_count, linearize,
)
from millsim.toolpath.gcode import Move

TAU = 2.0 * math.pi


def make_arc(start, end, center, *, plane="XY", clockwise=False, turns=1):
    return Move(kind="arc", start=tuple(map(float, start)), end=tuple(map(float, end)), line=1,
                feed=100.0, tool=1, center=tuple(map(float, center)), plane=plane,
                clockwise=clockwise, turns=turns)


def parametric_deviation(points, geometry, samples=33):
    """max |chord(t) - arc(t)| over equal-parameter chords: bounds the distance both ways."""
    n = len(points) - 1
    t = np.linspace(0.0, 1.0, samples)
    s = ((np.arange(n)[:, None] + t[None, :]) / n).reshape(-1)
    chords = (points[:-1, None, :] + t[None, :, None] * (points[1:] - points[:-1])[:, None, :]).reshape(-1, 3)
    return float(np.linalg.norm(chords - geometry.points(s), axis=1).max())


# ------------------------------------------------------------------------------------ planes
@pytest.mark.parametrize("plane", ["XY", "XZ", "YZ"])
def test_planes_are_right_handed(plane):
    first, second, normal = PLANE_AXES[plane]
    eye = np.eye(3)
    assert np.array_equal(np.cross(eye[first], eye[second]), eye[normal])


def test_g18_ccw_turns_from_z_towards_x():
    # G18 G3 from +Z to +X about the origin: a quarter turn, positive about +Y.
    move = make_arc((0, 0, 10), (10, 0, 0), (0, 0, 0), plane="XZ", clockwise=False)
    geometry = arc_geometry(move)
    assert geometry.sweep == pytest.approx(math.pi / 2)
    mid = geometry.points([0.5])[0]
    assert mid == pytest.approx([10 / math.sqrt(2), 0, 10 / math.sqrt(2)])


# ------------------------------------------------------------------- LinuxCNC centre checks
@pytest.mark.parametrize("radius, error, inches, ok", [
    (10.0, 0.02, False, True),     # under the absolute limit 0.028 mm
    (10.0, 0.03, False, False),    # over it, and over 0.1 %
    (100.0, 0.09, False, True),    # over 0.028 mm but under 0.1 %
    (100.0, 0.11, False, False),   # over both
    (10000.0, 2.9, False, False),  # over 100 x the absolute limit, whatever the ratio
    (20.0, 0.05, True, True),      # inch programs allow 0.00283 in = 0.0718 mm
    (20.0, 0.08, True, False),
])
def test_ijk_radius_tolerance_as_linuxcnc(radius, error, inches, ok):
    start, center, end = (0.0, 0.0), (radius, 0.0), (2 * radius + error, 0.0)
    if ok:
        check_center(start, end, center, inches=inches)
    else:
        with pytest.raises(GCodeError, match="radius to end of arc differs"):
            check_center(start, end, center, inches=inches)


def test_zero_radius_arc_raises():
    with pytest.raises(GCodeError, match="zero-radius"):
        check_center((0.0, 0.0), (0.0, 0.0), (0.0005, 0.0), inches=False)


@pytest.mark.parametrize("radius, clockwise, expected", [
    (5.0, True, (5.0, 0.0)),      # semicircle: centre at the midpoint either way
    (5.0, False, (5.0, 0.0)),
    (10.0, True, (5.0, -math.sqrt(75.0))),    # G2, short arc: centre right of the chord
    (10.0, False, (5.0, math.sqrt(75.0))),
    (-10.0, True, (5.0, math.sqrt(75.0))),    # negative R: the long arc, centre on the other side
    (-10.0, False, (5.0, -math.sqrt(75.0))),
])
def test_center_from_radius(radius, clockwise, expected):
    center = center_from_radius((0.0, 0.0), (10.0, 0.0), radius, clockwise)
    assert center == pytest.approx(expected, abs=1e-12)
    assert math.hypot(*center) == pytest.approx(abs(radius))


def test_center_from_radius_limits():
    # LinuxCNC lets R fall short of half the chord by its radius tolerance (0.00005 in = 0.00127 mm).
    assert center_from_radius((0, 0), (10, 0), 4.999, True) == pytest.approx((5.0, 0.0))
    with pytest.raises(GCodeError, match="too small to reach"):
        center_from_radius((0, 0), (10, 0), 4.998, True)
    with pytest.raises(GCodeError, match="same as end point"):
        center_from_radius((1, 1), (1, 1), 3.0, True)


# --------------------------------------------------------------------------- swept angles
@pytest.mark.parametrize("clockwise, sweep", [(False, math.pi / 2), (True, 1.5 * math.pi)])
def test_quarter_arc_sweep(clockwise, sweep):
    geometry = arc_geometry(make_arc((10, 0, 0), (0, 10, 0), (0, 0, 0), clockwise=clockwise))
    assert geometry.sweep == pytest.approx(sweep)
    assert geometry.start_radius == geometry.end_radius == 10.0


def test_full_circle_and_turns():
    full = arc_geometry(make_arc((10, 0, 0), (10, 0, -3), (0, 0, 0), turns=3))
    assert full.sweep == pytest.approx(3 * TAU)
    assert full.height == -3.0
    # An end within posemath's CIRCLE_FUZZ (1e-6 rad) of the start is a full circle, too.
    near = arc_geometry(make_arc((10, 0, 0), (10 * math.cos(5e-7), 10 * math.sin(5e-7), 0), (0, 0, 0)))
    assert near.sweep == pytest.approx(TAU)
    beyond = arc_geometry(make_arc((10, 0, 0), (10 * math.cos(2e-6), 10 * math.sin(2e-6), 0), (0, 0, 0)))
    assert beyond.sweep == pytest.approx(2e-6)


def test_helix_and_spiral_interpolate_linearly():
    move = make_arc((10, 0, 0), (0, 12, 4), (0, 0, 0))
    geometry = arc_geometry(move)
    mid = arc_points(move, [0.5])[0]
    assert np.hypot(mid[0], mid[1]) == pytest.approx(11.0)
    assert mid[2] == pytest.approx(2.0)
    assert math.atan2(mid[1], mid[0]) == pytest.approx(math.pi / 4)
    assert geometry.end_radius == pytest.approx(12.0)


def test_center_carries_the_start_height():
    geometry = arc_geometry(make_arc((10, 0, 5), (-10, 0, 1), (0, 0, 99)))
    assert geometry.center.tolist() == [0.0, 0.0, 5.0]


# --------------------------------------------------------------------------- linearisation
def test_straight_move_is_its_two_end_points():
    move = Move(kind="feed", start=(0.0, 0.0, 0.0), end=(1.0, 2.0, 3.0), line=1, feed=1.0, tool=0)
    points = linearize(move)
    assert points.dtype == np.float64 and points.shape == (2, 3)
    assert points.tolist() == [[0, 0, 0], [1, 2, 3]]


def test_end_points_are_exact():
    move = make_arc((0.1, 0.2, 0.3), (-3.3, 7.7, -1.1), (2.0, 3.0, 0.0), clockwise=True, turns=2)
    points = linearize(move, 0.001)
    assert tuple(points[0]) == move.start
    assert tuple(points[-1]) == move.end


def test_planar_chords_match_the_sagitta_formula():
    r, tol = 10.0, 0.01
    move = make_arc((r, 0, 0), (r, 0, 0), (0, 0, 0))
    points = linearize(move, tol)
    n = len(points) - 1
    assert n == math.ceil(TAU / (2 * math.acos(1 - tol / r)))
    sagitta = r * (1 - math.cos(TAU / n / 2))
    assert sagitta <= tol
    assert r * (1 - math.cos(TAU / (n - 1) / 2)) > tol      # one chord fewer would not do
    radii = np.hypot(points[:, 0], points[:, 1])
    assert np.allclose(radii, r)


def test_coarse_tolerance_still_follows_the_arc():
    # A tolerance larger than the radius: chords may not span more than half a turn.
    move = make_arc((1, 0, 0), (1, 0, 0), (0, 0, 0))
    assert len(linearize(move, 5.0)) == 3


def test_finer_tolerance_never_gives_fewer_chords():
    geometry = arc_geometry(make_arc((10, 0, 0), (0, 10, 2), (0, 0, 0)))
    counts = [chord_count(geometry, tol) for tol in (1.0, 0.1, 0.01, 0.001, 0.0001)]
    assert counts == sorted(counts)


@pytest.mark.parametrize("tolerance", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_tolerance_raises(tolerance):
    with pytest.raises(InputError):
        linearize(make_arc((1, 0, 0), (0, 1, 0), (0, 0, 0)), tolerance)


def test_named_degenerate_arcs():
    # tiny radius, huge radius, steep helix, spiral in, many turns: all within tolerance.
    cases = [
        make_arc((0.002, 0, 0), (0, 0.002, 0), (0, 0, 0)),
        make_arc((5000, 0, 0), (0, 5000, 0), (0, 0, 0)),
        make_arc((1, 0, 0), (1, 0, 50), (0, 0, 0)),
        make_arc((10, 0, 0), (0, 9.99, 0), (0, 0, 0), clockwise=True),
        make_arc((3, 0, 0), (3, 0, -2), (0, 0, 0), turns=7),
    ]
    for move in cases:
        points = linearize(move, 0.01)
        geometry = arc_geometry(move)
        assert parametric_deviation(points, geometry) <= 0.01 * (1 + 1e-9)
        assert deviation_from_arc(points, geometry) <= 0.01 * (1 + 1e-9)


# ------------------------------------------------------------------------------ properties
_coordinate = st.floats(-200, 200, allow_nan=False, allow_infinity=False)


@st.composite
def arcs(draw):
    plane = draw(st.sampled_from(["XY", "XZ", "YZ"]))
    first, second, normal = PLANE_AXES[plane]
    center = [draw(_coordinate) for _ in range(3)]
    radius = draw(st.floats(0.005, 500))
    spiral = draw(st.floats(-0.002, 0.002)) * radius
    a0 = draw(st.floats(-math.pi, math.pi))
    a1 = draw(st.floats(-math.pi, math.pi))
    start = list(center)
    start[first] += radius * math.cos(a0)
    start[second] += radius * math.sin(a0)
    end = list(center)
    end[first] += (radius + spiral) * math.cos(a1)
    end[second] += (radius + spiral) * math.sin(a1)
    end[normal] += draw(st.floats(-50, 50))
    return make_arc(start, end, center, plane=plane, clockwise=draw(st.booleans()),
                    turns=draw(st.integers(1, 3)))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(move=arcs(), tolerance=st.floats(1e-3, 1.0))
def test_chord_tolerance_is_always_respected(move, tolerance):
    points = linearize(move, tolerance)
    geometry = arc_geometry(move)
    assert tuple(points[0]) == move.start and tuple(points[-1]) == move.end
    slack = 1e-9 * (1.0 + float(np.abs(points).max()))   # rounding of coordinates ~ 200 mm
    assert parametric_deviation(points, geometry) <= tolerance + slack
    assert np.all(np.isfinite(points))
