"""Arc geometry: centre validation (LinuxCNC's tolerances), the swept angle, and linearisation into chords.

Conventions (LinuxCNC's canonical arcs, `ARC_FEED`):

* a plane names its (first, second, normal) axes: XY (G17) = (X, Y, Z), XZ (G18) = (Z, X, Y),
  YZ (G19) = (Y, Z, X); first x second = normal, so every plane is right-handed;
* counter-clockwise (G3) is a positive rotation about the normal, clockwise (G2) a negative one;
* the swept angle is the angle from the start to the end, in the direction of travel, in (0, 2 pi),
  an end less than `CIRCLE_FUZZ` radians ahead of the start being a full circle (posemath's
  `pmCircleInit`), plus 2 pi for every turn beyond the first (the P word);
* the radius varies linearly with the angle from its start to its end value (an IJK arc whose end is
  slightly off the circle is a spiral, as LinuxCNC moves it) and the normal coordinate varies
  linearly with the angle (helix).

`linearize` turns such an arc into chords no farther than `tolerance` from the true curve.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from millsim.errors import GCodeError, InputError

if TYPE_CHECKING:  # pragma: no cover
    from millsim.toolpath.gcode import Move

__all__ = [
    "PLANE_AXES", "ArcGeometry", "arc_geometry", "arc_points", "linearize", "chord_count",
    "check_center", "center_from_radius", "DEFAULT_ARC_TOLERANCE", "MAX_CHORDS", "too_many_chords",
]

DEFAULT_ARC_TOLERANCE = 0.01  # mm, the largest allowed chord deviation

#: (first, second, normal) axis indices of each plane.
PLANE_AXES: dict[str, tuple[int, int, int]] = {"XY": (0, 1, 2), "XZ": (2, 0, 1), "YZ": (1, 2, 0)}

MM_PER_INCH = 25.4
# LinuxCNC's interp_internal.hh, in program units; the checks below convert them to mm.
CIRCLE_FUZZ = 1e-6                                   # rad, posemath.h: end this close to start = full circle
RADIUS_TOLERANCE_INCH = 0.00005                      # smallest radius; slack for R arcs reaching their end
CENTER_ARC_RADIUS_TOLERANCE_INCH = 2 * 0.001 * math.sqrt(2)
CENTER_ARC_RADIUS_TOLERANCE_MM = 2 * 0.01 * math.sqrt(2)
SPIRAL_RELATIVE_TOLERANCE = 0.001
_TINY = 1e-12                                        # rs274ngc.hh TINY: semicircle snap in R arcs


def _radius_tolerance_mm() -> float:
    # RADIUS_TOLERANCE_MM is defined as RADIUS_TOLERANCE_INCH * 25.4, so both units agree in mm.
    return RADIUS_TOLERANCE_INCH * MM_PER_INCH


def check_center(start: tuple[float, float], end: tuple[float, float], center: tuple[float, float],
                 *, inches: bool) -> None:
    """Validate an IJK arc as LinuxCNC's `arc_data_ijk` does; raise GCodeError if it would refuse it.

    start, end, center : (first, second) plane coordinates in mm.
    inches : the program's units when the arc was read (LinuxCNC's limits are per unit system).

    LinuxCNC refuses a zero radius (< 0.00005 in), and a start and end radius differing by more than
    100 x the absolute limit, or by more than the absolute limit (0.0028 in / 0.028 mm) *and* by more
    than 0.1 % of the radius.
    """
    r1 = math.hypot(start[0] - center[0], start[1] - center[1])
    r2 = math.hypot(end[0] - center[0], end[1] - center[1])
    if r1 < _radius_tolerance_mm() or r2 < _radius_tolerance_mm():
        raise GCodeError(f"zero-radius arc (start radius {r1:.6g} mm, end radius {r2:.6g} mm)")
    abs_tolerance = (CENTER_ARC_RADIUS_TOLERANCE_INCH * MM_PER_INCH if inches
                     else CENTER_ARC_RADIUS_TOLERANCE_MM)
    abs_err = abs(r1 - r2)
    rel_err = abs_err / max(r1, r2)
    if abs_err > 100.0 * abs_tolerance or (rel_err > SPIRAL_RELATIVE_TOLERANCE and abs_err > abs_tolerance):
        raise GCodeError(
            f"radius to end of arc differs from radius to start: r1={r1:.6g} mm, r2={r2:.6g} mm "
            f"(differ by {abs_err:.4g} mm = {rel_err:.3%}; LinuxCNC allows {abs_tolerance:.4g} mm "
            f"or {SPIRAL_RELATIVE_TOLERANCE:.1%})")


def center_from_radius(start: tuple[float, float], end: tuple[float, float], radius: float,
                       clockwise: bool) -> tuple[float, float]:
    """Centre of an R-format arc (LinuxCNC's `arc_data_r`); negative R is the arc longer than half a turn.

    start, end : (first, second) plane coordinates in mm; radius in mm. Raises GCodeError when the
    start equals the end (R cannot make a full circle) or when |R| cannot reach the end point.
    """
    if start[0] == end[0] and start[1] == end[1]:
        raise GCodeError("current point same as end point of arc (an R-format arc cannot be a full circle)")
    abs_radius = abs(radius)
    mid = ((start[0] + end[0]) / 2.0, (start[1] + end[1]) / 2.0)
    half_length = math.hypot(mid[0] - end[0], mid[1] - end[1])
    if half_length - abs_radius > _radius_tolerance_mm():
        raise GCodeError(f"arc radius {abs_radius:.6g} mm too small to reach the end point "
                         f"(needs at least {half_length:.6g} mm)")
    if half_length / abs_radius > 1.0 - _TINY:
        half_length = abs_radius  # semicircle, allowing LinuxCNC's slack
    direction = math.atan2(end[1] - start[1], end[0] - start[0])
    theta = direction - math.pi / 2 if (clockwise == (radius > 0)) else direction + math.pi / 2
    offset = abs_radius * math.cos(math.asin(half_length / abs_radius))
    return mid[0] + offset * math.cos(theta), mid[1] + offset * math.sin(theta)


@dataclass(frozen=True)
class ArcGeometry:
    """An arc move in closed form; `point(s)` runs from the start (s = 0) to the end (s = 1).

    center : (3,) float64, the centre at the start's normal coordinate
    u, v, n : (3,) float64 unit vectors of the first, second and normal axes
    start_angle : angle of the start about the centre in the (u, v) plane, rad
    sweep : swept angle, rad, > 0 (the direction is `direction`)
    direction : +1.0 counter-clockwise (G3), -1.0 clockwise (G2)
    start_radius, end_radius : mm
    height : end minus start along n, mm
    """

    center: np.ndarray
    u: np.ndarray
    v: np.ndarray
    n: np.ndarray
    start_angle: float
    sweep: float
    direction: float
    start_radius: float
    end_radius: float
    height: float

    def points(self, s: np.ndarray) -> np.ndarray:
        """(k, 3) float64 points of the true curve at curve parameters s : (k,) in [0, 1]."""
        s = np.asarray(s, dtype=np.float64).reshape(-1)
        angle = self.start_angle + self.direction * self.sweep * s
        radius = self.start_radius + (self.end_radius - self.start_radius) * s
        return (self.center
                + (radius * np.cos(angle))[:, None] * self.u
                + (radius * np.sin(angle))[:, None] * self.v
                + (self.height * s)[:, None] * self.n)


def arc_geometry(move: "Move") -> ArcGeometry:
    """Closed form of an arc `Move` (kind "arc")."""
    if move.kind != "arc":
        raise InputError(f"arc_geometry needs an arc move, got {move.kind!r}")
    a, b, c = PLANE_AXES[move.plane]
    eye = np.eye(3)
    start = np.asarray(move.start, dtype=np.float64)
    end = np.asarray(move.end, dtype=np.float64)
    center = np.asarray(move.center, dtype=np.float64).copy()
    center[c] = start[c]
    s_vec = (start[a] - center[a], start[b] - center[b])
    e_vec = (end[a] - center[a], end[b] - center[b])
    start_angle = math.atan2(s_vec[1], s_vec[0])
    direction = -1.0 if move.clockwise else 1.0
    delta = direction * (math.atan2(e_vec[1], e_vec[0]) - start_angle)
    delta %= 2.0 * math.pi
    if delta < CIRCLE_FUZZ:
        # A full circle (posemath makes it exactly 2 pi; keeping the sub-microradian remainder
        # makes the curve end exactly at the end point, r * 1e-6 from LinuxCNC's at most).
        delta += 2.0 * math.pi
    sweep = delta + 2.0 * math.pi * (move.turns - 1)
    return ArcGeometry(center=center, u=eye[a], v=eye[b], n=eye[c], start_angle=start_angle,
                       sweep=sweep, direction=direction, start_radius=math.hypot(*s_vec),
                       end_radius=math.hypot(*e_vec), height=float(end[c] - start[c]))


def chord_count(geometry: ArcGeometry, tolerance: float) -> int:
    """Fewest equal-angle chords whose deviation from the curve is at most `tolerance` (mm).

    A planar circle uses the exact sagitta r (1 - cos(d/2)) <= tol. A helix or spiral uses the
    interpolation bound |p - chord| <= d^2/8 max|p''|, with |p''|^2 = r^2 + 4 (dr/dangle)^2 (the normal
    coordinate is linear in the angle and adds nothing), which bounds the distance both ways.
    """
    r_max = max(geometry.start_radius, geometry.end_radius)
    spiral = (geometry.end_radius - geometry.start_radius) / geometry.sweep
    if spiral == 0.0 and geometry.height == 0.0:
        step = 2.0 * math.acos(max(-1.0, 1.0 - tolerance / r_max))
    else:
        step = math.sqrt(8.0 * tolerance / math.hypot(r_max, 2.0 * spiral))
    step = min(step, math.pi)  # beyond half a turn the sagitta no longer bounds the distance
    return max(1, math.ceil(geometry.sweep / step))


#: Most chords one arc may become. Beyond it the program is at fault (thousands of turns, or a
#: radius of kilometres), not the tolerance, and the points alone would fill hundreds of MB.
MAX_CHORDS = 10_000_000


def too_many_chords(count: int, tolerance: float) -> str:
    """The message for an arc beyond MAX_CHORDS (one wording for the linearizer and the job check)."""
    return f"the arc needs {count:,} chords at arc tolerance {tolerance:g} mm (at most {MAX_CHORDS:,})"


def linearize(move: "Move", tolerance: float = DEFAULT_ARC_TOLERANCE) -> np.ndarray:
    """Points of the chords that replace `move`: (k, 3) float64, first = move.start, last = move.end exactly.

    A straight move gives its two end points. An arc gives k - 1 equal-angle chords, each within
    `tolerance` mm of the true arc (helical and spiral arcs included).
    """
    if not (tolerance > 0.0 and math.isfinite(tolerance)):
        raise InputError(f"arc tolerance must be a positive number of mm, got {tolerance!r}")
    start = np.asarray(move.start, dtype=np.float64)
    end = np.asarray(move.end, dtype=np.float64)
    if move.kind != "arc":
        return np.stack([start, end])
    geometry = arc_geometry(move)
    count = chord_count(geometry, tolerance)
    if count > MAX_CHORDS:
        raise GCodeError(too_many_chords(count, tolerance), None, move.line)
    points = geometry.points(np.arange(count + 1) / count)
    points[0] = start
    points[-1] = end
    return points


def arc_points(move: "Move", s: np.ndarray) -> np.ndarray:
    """(k, 3) float64 points of the true arc at curve parameters s : (k,) in [0, 1]."""
    return arc_geometry(move).points(s)
