"""Cutter shapes: closed convex meshes of end mills, tool tip at the origin, axis +Z.

Every shape is a surface of revolution tessellated by rings: horizontal regular N-gons
("segments" N around the axis) at heights along the profile, from the tip (or the rim of the flat
bottom) up to the top of the cylinder at z = length. Consecutive rings are rotated against each
other by half a segment, so every band between two rings is an antiprism band: it is the convex
hull of its two rings and no two of its triangles are coplanar (aligned rings would make planar
quads). Only the flat bottom and top disks are planar facets; they are strip-triangulated.

Where the profile bends too little for that staggering (a bull nose with a tiny corner radius, a
cylinder shorter than a ring spacing), a ring edge would be reflex; such rings are dropped
(`_drop_reflex_rings`), which keeps the surface strictly convex and is accounted for in the
deviation bound.

Every vertex coordinate is snapped to the binary grid `GRID` (2**-20 mm). On that grid, points of
one plane (the disks) stay exactly coplanar and translating the cutter by grid points (the
toolpath, snapped the same way) is exact in floating point. Snapping moves a vertex by at most
GRID * sqrt(3) / 2, far less than the convexity margins a valid tessellation has, and the final
mesh is checked exactly (`millsim.sweep.prepare`), so convexity never rests on rounding.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from millsim.errors import InputError
from millsim.geometry.mesh import Mesh

__all__ = [
    "GRID", "GRID_BITS", "DEFAULT_SEGMENTS", "MAX_SEGMENTS", "MIN_CHORD_TOLERANCE",
    "CUTTER_TYPES", "Cutter", "ball_end", "flat_end", "bull_nose", "snap_to_grid",
    "deviation_bound",
]

#: Vertex coordinates are multiples of GRID = 2**-GRID_BITS mm (about 0.95 nm). Sums of two grid
#: values below 2**(53 - GRID_BITS) = 2**33 mm are exact in float64, and the grid is far finer than
#: any machining tolerance.
GRID_BITS = 20
GRID = 2.0 ** -GRID_BITS

DEFAULT_SEGMENTS = 32
#: Above this the tessellation is pointless for milling and meshes grow past a million triangles.
MAX_SEGMENTS = 1024
#: The smallest chord tolerance: 64 grid steps, so convexity margins dwarf the snapping error.
MIN_CHORD_TOLERANCE = 64 * GRID
#: A ring is kept only if its edges stand out of the neighbouring rings' chord by this much
#: (16 grid steps: snapping moves the four points of a dihedral by under one step each).
_RING_MARGIN = 16 * GRID

CUTTER_TYPES = ("flat", "ball", "bull")
_TYPE_ALIASES = {
    "flat": "flat", "flat_end": "flat", "flat-end": "flat", "end": "flat", "endmill": "flat",
    "ball": "ball", "ball_end": "ball", "ball-end": "ball", "ballnose": "ball", "ball_nose": "ball",
    "bull": "bull", "bull_nose": "bull", "bull-nose": "bull", "bullnose": "bull",
    "corner_radius": "bull",
}


def snap_to_grid(x) -> np.ndarray:
    """x rounded to the nearest multiple of GRID (ties to even), as float64 of the same shape."""
    return np.round(np.asarray(x, dtype=np.float64) * (1.0 / GRID)) * GRID + 0.0


# ---------------------------------------------------------------------------------------- API
@dataclass(frozen=True)
class Cutter:
    """A cutter description; `.mesh()` builds (once) its closed convex mesh.

    type          : "flat", "ball" or "bull" (aliases such as "ball_end", "bull_nose" accepted)
    diameter      : mm, > 0
    length        : mm, height of the top of the cylinder above the tip
    corner_radius : mm, 0 <= corner_radius <= diameter / 2 for a bull nose; a ball's is
                    diameter / 2 and a flat end's 0 (leave it 0 or give exactly that)
    segments      : facets around the axis (3 .. MAX_SEGMENTS), or None
    chord_tolerance : mm, maximum deviation from the true surface, or None; at most one of
                    segments / chord_tolerance; neither means DEFAULT_SEGMENTS
    """

    type: str
    diameter: float
    length: float
    corner_radius: float = 0.0
    segments: int | None = None
    chord_tolerance: float | None = None

    def __post_init__(self):
        kind = _TYPE_ALIASES.get(str(self.type).strip().lower()) if isinstance(self.type, str) else None
        if kind is None:
            raise InputError(f"type must be one of {', '.join(CUTTER_TYPES)}, got {self.type!r}")
        object.__setattr__(self, "type", kind)
        diameter = _positive(self.diameter, "diameter")
        object.__setattr__(self, "diameter", diameter)
        object.__setattr__(self, "length", _positive(self.length, "length"))
        corner = _number(self.corner_radius, "corner_radius")
        if kind == "ball":
            if corner not in (0.0, diameter / 2):
                raise InputError(f"corner_radius of a ball cutter is diameter / 2, got {corner!r}")
            corner = diameter / 2
        elif kind == "flat" and corner != 0.0:
            raise InputError(f"corner_radius of a flat cutter is 0, got {corner!r}")
        object.__setattr__(self, "corner_radius", corner)
        _check_shape(diameter, corner, self.length)
        _resolution(self.segments, self.chord_tolerance)

    @property
    def radius(self) -> float:
        return self.diameter / 2

    def mesh(self) -> Mesh:
        """The closed convex Mesh (cached per Cutter value; treat it as read-only)."""
        return _cutter_mesh(self)


def ball_end(diameter, length, segments=None, chord_tolerance=None) -> Mesh:
    """Ball-end mill: hemisphere of radius diameter / 2 with its lowest point at the origin,
    then a cylinder up to z = length (> diameter / 2)."""
    return Cutter("ball", diameter, length, segments=segments, chord_tolerance=chord_tolerance).mesh()


def flat_end(diameter, length, segments=None, chord_tolerance=None) -> Mesh:
    """Flat-end mill: cylinder of the given diameter from z = 0 to z = length."""
    return Cutter("flat", diameter, length, segments=segments, chord_tolerance=chord_tolerance).mesh()


def bull_nose(diameter, corner_radius, length, segments=None, chord_tolerance=None) -> Mesh:
    """Bull-nose (corner-radius) mill: flat bottom of diameter - 2 corner_radius at z = 0, a
    quarter torus of radius corner_radius, then a cylinder up to z = length (> corner_radius)."""
    return Cutter("bull", diameter, length, corner_radius=corner_radius, segments=segments,
                  chord_tolerance=chord_tolerance).mesh()


def deviation_bound(cutter: Cutter) -> float:
    """Upper bound (mm) of the Hausdorff distance between `cutter.mesh()` and the true shape,
    before the sub-GRID snapping (see `_band_deviation`)."""
    segments = _segments_for(cutter)
    rings, tip = _profile(cutter.radius, cutter.corner_radius, cutter.length, segments)
    return _deviation(rings, tip, cutter.radius, cutter.corner_radius, segments)


# ---------------------------------------------------------------------------------------- checks
def _number(value, name: str) -> float:
    if isinstance(value, bool):
        raise InputError(f"{name} must be a number, got {value!r}")
    try:
        value = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(value):
        raise InputError(f"{name} must be finite, got {value!r}")
    return value


def _positive(value, name: str) -> float:
    value = _number(value, name)
    if value <= 0:
        raise InputError(f"{name} must be positive, got {value!r}")
    return value


def _check_shape(diameter: float, corner_radius: float, length: float) -> None:
    if corner_radius < 0:
        raise InputError(f"corner_radius must be >= 0, got {corner_radius!r}")
    if corner_radius > diameter / 2:
        raise InputError(f"corner_radius must be <= diameter / 2 = {diameter / 2!r}, got {corner_radius!r}")
    if length <= corner_radius:
        raise InputError(f"length must exceed the corner radius {corner_radius!r}, got {length!r}")
    if min(diameter, length - corner_radius) < MIN_CHORD_TOLERANCE:
        raise InputError(f"diameter and length must be at least {MIN_CHORD_TOLERANCE!r} mm")
    if max(diameter, length) >= 2.0 ** 20:
        raise InputError("diameter and length must be below 2**20 mm")


def _resolution(segments, chord_tolerance) -> None:
    if segments is not None and chord_tolerance is not None:
        raise InputError("give segments or chord_tolerance, not both")
    if segments is not None:
        if isinstance(segments, bool) or not isinstance(segments, (int, np.integer)):
            raise InputError(f"segments must be an integer, got {segments!r}")
        if not 3 <= segments <= MAX_SEGMENTS:
            raise InputError(f"segments must be in 3..{MAX_SEGMENTS}, got {segments!r}")
    if chord_tolerance is not None:
        tol = _positive(chord_tolerance, "chord_tolerance")
        if tol < MIN_CHORD_TOLERANCE:
            raise InputError(f"chord_tolerance must be >= {MIN_CHORD_TOLERANCE!r} mm, got {tol!r}")


# ---------------------------------------------------------------------------------------- profile
def _arc_bands(radius: float, corner_radius: float, segments: int) -> int:
    """Number of bands on the quarter arc of the profile.

    A ring edge at radius ρ is convex when the arc bends by more than the staggering pulls the
    edge in: corner_radius β²/2 > ρ α²/8 for arc step β and segment angle α. β = α sqrt(R / rc)
    gives a factor 4 of margin at the widest ring and balances the two chord errors.
    """
    alpha = 2 * math.pi / segments
    step = alpha * math.sqrt(radius / corner_radius)
    return max(1, int(round((math.pi / 2) / step)))


def _profile(radius: float, corner_radius: float, length: float, segments: int):
    """Rings bottom to top as (ρ, z, ψ) with ψ the arc angle (None on the top ring), and whether
    the bottom is a tip point (ball) instead of a flat disk."""
    if corner_radius == 0:
        return [(radius, 0.0, 0.0), (radius, length, None)], False
    inner = radius - corner_radius
    bands = _arc_bands(radius, corner_radius, segments)
    rings = []
    for k in range(bands + 1):
        psi = (math.pi / 2) * k / bands
        rings.append((inner + corner_radius * math.sin(psi), corner_radius * (1 - math.cos(psi)), psi))
    rings[-1] = (radius, corner_radius, math.pi / 2)  # exactly, not through sin / cos
    tip = inner < MIN_CHORD_TOLERANCE  # a flat bottom narrower than that is a point
    if tip:
        rings = rings[1:]
    rings.append((radius, length, None))
    return _drop_reflex_rings(rings, tip, segments), tip


def _ring_bulge(rings, tip: bool, i: int, segments: int) -> float:
    """How far (mm) the middle of a ring-i edge stands out of the line joining the neighbouring
    rings' vertices in the same meridian (they sit at mid-edge angle, one ring being staggered).
    Positive means a convex edge."""
    c = math.cos(math.pi / segments)
    lo = (0.0, 0.0) if i == 0 else rings[i - 1][:2]
    hi = rings[i + 1][:2]
    m = (rings[i][0] * c, rings[i][1])
    tr, tz = hi[0] - lo[0], hi[1] - lo[1]
    return ((m[0] - lo[0]) * tz - (m[1] - lo[1]) * tr) / math.hypot(tr, tz)


def _drop_reflex_rings(rings, tip: bool, segments: int):
    """Drop, worst first, interior rings whose edges would not be strictly convex. The first ring
    is interior only above a tip (else it bounds the bottom disk); the top ring never is."""
    rings = list(rings)
    while True:
        first = 0 if tip else 1
        candidates = [(_ring_bulge(rings, tip, i, segments), i) for i in range(first, len(rings) - 1)]
        bad = [c for c in candidates if c[0] <= _RING_MARGIN]
        if not bad:
            return rings
        rings.pop(min(bad)[1])


def _deviation(rings, tip: bool, radius: float, corner_radius: float, segments: int) -> float:
    """Max over bands of `_band_deviation` (the disks lie in the true bottom / top planes)."""
    half = math.pi / segments
    lower = [(0.0, 0.0, 0.0)] + rings if tip else rings
    worst = 0.0
    for (rho_a, _, psi_a), (rho_b, _, psi_b) in zip(lower[:-1], lower[1:]):
        worst = max(worst, _band_deviation(rho_a, psi_a, rho_b, psi_b, radius, corner_radius, half))
    return worst


def _band_deviation(rho_a, psi_a, rho_b, psi_b, radius, corner_radius, half) -> float:
    """Deviation bound of a band between two rings, each triangle against the tangent plane T at
    its middle longitude and mid-profile point, a supporting plane of the true convex solid:
    a vertex at arc angle ψ and longitude offset Δθ <= α/2 lies ρ sinψ_m (1 - cos Δθ)
    + rc (1 - cos(ψ - ψ_m)) below T, and a triangle lies no further below T than its vertices.
    Up the cylinder (upper ring on top) T is the vertical tangent plane: R - ρ cos Δθ.
    The same choice of nearest ring vertex bounds true-surface-to-mesh distances."""
    if psi_b is None:
        return radius - min(rho_a, rho_b) * math.cos(half)
    return max(rho_a, rho_b) * (1 - math.cos(half)) + corner_radius * (1 - math.cos((psi_b - psi_a) / 2))


def _segments_for(cutter: Cutter) -> int:
    if cutter.segments is not None:
        return int(cutter.segments)
    if cutter.chord_tolerance is None:
        return DEFAULT_SEGMENTS
    tol = float(cutter.chord_tolerance)
    r, rc, length = cutter.radius, cutter.corner_radius, cutter.length

    def ok(segments):
        rings, tip = _profile(r, rc, length, segments)
        return _deviation(rings, tip, r, rc, segments) <= tol

    # the circumferential chord alone needs r (1 - cos(π / N)) <= tol; search up from there
    low = max(3, int(math.ceil(math.pi / math.acos(1 - tol / r)))) if tol < r else 3
    if ok(low):
        return low
    high = low
    while not ok(high):
        if high >= MAX_SEGMENTS:
            raise InputError(f"chord_tolerance {tol!r} mm needs more than {MAX_SEGMENTS} segments")
        low, high = high, min(MAX_SEGMENTS, int(math.ceil(high * 1.25)))
    while high - low > 1:  # low fails, high passes
        mid = (low + high) // 2
        low, high = (low, mid) if ok(mid) else (mid, high)
    return high


# ---------------------------------------------------------------------------------------- mesh
def _strip(polygon: np.ndarray) -> np.ndarray:
    """(k - 2, 3) int64 zig-zag triangulation of a strictly convex polygon given CCW."""
    lo, hi = 0, len(polygon) - 1
    out = []
    from_low = True
    while hi - lo >= 2:
        if from_low:
            out.append((polygon[lo], polygon[lo + 1], polygon[hi]))
            lo += 1
        else:
            out.append((polygon[lo], polygon[hi - 1], polygon[hi]))
            hi -= 1
        from_low = not from_low
    return np.array(out, dtype=np.int64).reshape(-1, 3)


def _build(rings, tip: bool, segments: int) -> Mesh:
    """Mesh of staggered rings: ring i is rotated by i half-segments; bottom tip or disk, top disk."""
    count = segments
    alpha = 2 * math.pi / count
    j = np.arange(count)
    points = [np.zeros((1, 3))] if tip else []
    for i, (rho, z, _) in enumerate(rings):
        theta = alpha * (j + 0.5 * (i % 2))
        points.append(np.stack([rho * np.cos(theta), rho * np.sin(theta), np.full(count, z)], axis=1))
    vertices = snap_to_grid(np.concatenate(points))
    first = 1 if tip else 0
    ring = [first + i * count + j for i in range(len(rings))]
    faces = []
    if tip:  # cone from the tip to the lowest ring
        faces.append(np.stack([np.zeros(count, dtype=np.int64), np.roll(ring[0], -1), ring[0]], axis=1))
    else:  # the flat bottom, CCW seen from below
        faces.append(_strip(ring[0][::-1]))
    for i in range(len(rings) - 1):
        a, b = ring[i], np.roll(ring[i + 1], -(i % 2))  # b[j] sits between a[j] and a[j + 1]
        a_next, b_next = np.roll(a, -1), np.roll(b, -1)
        faces.append(np.stack([a, a_next, b], axis=1))
        faces.append(np.stack([b, a_next, b_next], axis=1))
    faces.append(_strip(ring[-1]))
    return Mesh(vertices, np.concatenate(faces).astype(np.int64))


@functools.lru_cache(maxsize=64)
def _cutter_mesh(cutter: Cutter) -> Mesh:
    from millsim.sweep import prepare  # the sweep's exact validator is the convexity check

    segments = _segments_for(cutter)
    rings, tip = _profile(cutter.radius, cutter.corner_radius, cutter.length, segments)
    mesh = _build(rings, tip, segments)
    try:
        plan = prepare(mesh)
    except InputError as exc:
        raise InputError(
            f"{cutter.type} cutter of diameter {cutter.diameter} with {segments} segments is not "
            f"strictly convex on the {GRID} mm grid ({exc}); use fewer segments or a larger "
            "chord_tolerance") from exc
    in_facet = np.flatnonzero(plan.group_sizes[plan.face_group] > 1)
    if any(plan.normals_exact[f][0] != 0 or plan.normals_exact[f][1] != 0 for f in in_facet):
        raise InputError(f"{cutter.type} cutter mesh has coplanar faces off the flat disks")
    return mesh
