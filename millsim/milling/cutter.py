"""Cutter shapes: closed convex meshes of end mills, tool tip at the origin, axis +Z.

Every shape is a surface of revolution tessellated by rings: horizontal regular polygons at
heights along the profile, from the tip (ball) or the rim of the flat bottom up to the top of the
cylinder at z = length. The ball's hemisphere (a bull nose's quarter torus) is cut by latitude
rings. `segments` (N) is the vertex count of the widest rings; rings near the axis have N / 2^k
(see `_Layout`). Neighbouring rings are rotated against each other (half a segment between
equal counts), so every band between two rings is the convex hull of the two polygons with no two
coplanar triangles (aligned rings would give planar quads, i.e. coplanar triangle pairs). Only the
flat bottom and top disks are planar facets; they are strip-triangulated (zig-zag, no zero-area
triangle, no centre vertex).

Where the profile bends too little for that staggering (a bull nose with a tiny corner radius, a
cylinder shorter than a ring spacing), a ring edge would be reflex; such rings are dropped
(`_Layout.without_reflex_rings`), which keeps the surface strictly convex and is accounted for in
the deviation bound.

Every vertex coordinate is snapped to the binary grid `GRID` (2**-20 mm). On that grid, points of
one plane (the disks) stay exactly coplanar and translating the cutter by grid points (the
toolpath, snapped the same way) is exact in floating point. Snapping moves a vertex by at most
GRID * sqrt(3) / 2, far less than the convexity margins a valid tessellation has, and the final
mesh is checked exactly (`millsim.milling.sweep.prepare`), so convexity never rests on rounding.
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
#: Angular phase of every ring, in segments. A whole or half segment would make the cutter
#: mirror-symmetric about vertical planes through its axis (x-z and y-z among them); then two
#: placements mirrored about a plane (neighbouring raster rows, a pass and its return) have
#: every edge that crosses the mirror plane meet its mirror image exactly, thousands of exact
#: edge-edge degeneracies a cut. An irrational-looking phase leaves no such mirror plane; the
#: cutter is as round as before (the deviation bound does not depend on the phase).
PHASE = 0.3819660112501051  # 2 - golden ratio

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
    segments      : vertices of the widest rings (3 .. MAX_SEGMENTS), or None; rings near the
                    axis halve it while it is even, so counts like m * 2**k (m <= 7) suit best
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
    layout = _profile(cutter.radius, cutter.corner_radius, cutter.length, _segments_for(cutter))
    return layout.deviation(cutter.corner_radius)


# ---------------------------------------------------------------------------------------- checks
def _number(value, name: str) -> float:
    if isinstance(value, (bool, str, bytes)):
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

    A ring edge at radius ρ, where the surface normal makes angle ψ with -Z, is convex when the
    arc bends by more than the staggering pulls the edge in: rc β²/2 > ρ α² sinψ / 8 for arc step
    β and segment angle α. β = α sqrt(R / rc) gives a factor 4 of margin at the widest ring and
    balances the two chord errors (R α² / 8 each); the exact check in `_Layout` has the last word.
    """
    alpha = 2 * math.pi / segments
    step = alpha * math.sqrt(radius / corner_radius)
    return max(1, int(round((math.pi / 2) / step)))


def _profile(radius: float, corner_radius: float, length: float, segments: int) -> "_Layout":
    """The ring layout of a cutter: arc rings bottom to top, then the top ring at z = length."""
    if corner_radius == 0:
        return _Layout.of([(radius, 0.0, 0.0), (radius, length, None)], False, segments, radius)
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
    return _Layout.of(rings, tip, segments, radius).without_reflex_rings()


@dataclass(frozen=True)
class _Layout:
    """Rings bottom to top: radius ρ, height z, arc angle ψ (None on the top ring), vertex count
    and angular offset of vertex 0; `tip` says the bottom is a point (ball), else a flat disk.

    Counts halve towards the axis (while ρ 2^k stays under sqrt(2) R) so that edges keep about
    the length they have at the rim: a ball's polar rings do not crowd N vertices into a tiny
    circle, whose chords would be too flat for the grid. Neighbouring counts differ by at most a
    factor 2. Equal neighbours are staggered by half a segment; halving neighbours share the
    coarse ring's angles, which puts every edge normal of one ring midway between two of the
    other's, so the band between them (their convex hull) has no two coplanar triangles.
    """

    rings: tuple
    counts: tuple
    offsets: tuple
    tip: bool
    segments: int
    radius: float

    @classmethod
    def of(cls, rings, tip, segments, radius):
        shifts = []
        for rho, _, _ in rings:
            k = 0
            while (segments % 2 ** (k + 1) == 0 and segments // 2 ** (k + 1) >= 3
                   and rho * 2 ** (k + 1) <= math.sqrt(2) * radius):
                k += 1
            shifts.append(k)
        for i in range(len(shifts) - 2, -1, -1):  # at most a factor 2 between neighbours
            shifts[i] = min(shifts[i], shifts[i + 1] + 1)
        counts = [segments >> k for k in shifts]
        offsets = [PHASE * 2 * math.pi / segments]
        for i in range(1, len(rings)):
            same = counts[i] == counts[i - 1]
            offsets.append(offsets[-1] + (math.pi / counts[i - 1] if same else 0.0))
        return cls(tuple(rings), tuple(counts), tuple(offsets), tip, segments, radius)

    def angles(self, i: int, j) -> np.ndarray:
        return self.offsets[i] + (2 * math.pi / self.counts[i]) * np.asarray(j, dtype=np.float64)

    def point(self, i: int, j) -> np.ndarray:
        rho, z, _ = self.rings[i]
        theta = self.angles(i, j)
        return np.stack([rho * np.cos(theta), rho * np.sin(theta), np.full(np.shape(theta), z)], axis=-1)

    def nearest(self, i: int, theta) -> np.ndarray:
        """Index of the ring-i vertex nearest in angle to theta (the ring's extreme vertex in
        that direction); the layout guarantees no ties."""
        step = 2 * math.pi / self.counts[i]
        return np.rint((np.asarray(theta) - self.offsets[i]) / step).astype(np.int64) % self.counts[i]

    def ring_edge_bulges(self) -> np.ndarray:
        """(rings - 2 + tip,) how far (mm) the lower apex of each interior ring's edges lies
        behind the plane of the upper triangle on them: positive means convex. Edges 0 and 1
        suffice: the pattern repeats with period 2 since neighbouring counts differ by at most
        a factor 2. Interior rings are 0 .. -2 above a tip, else 1 .. -2."""
        rho = np.array([r[0] for r in self.rings])
        z = np.array([r[1] for r in self.rings])
        counts = np.array(self.counts, dtype=np.float64)
        offsets = np.array(self.offsets)
        first = 0 if self.tip else 1
        i = np.arange(first, len(self.rings) - 1)[:, None]
        j = np.arange(2)[None, :]

        def point(ring, theta):
            return np.stack([rho[ring] * np.cos(theta), rho[ring] * np.sin(theta),
                             np.broadcast_to(z[ring], np.shape(theta))], axis=-1)

        def nearest_angle(ring, theta):
            step = 2 * np.pi / counts[ring]
            return offsets[ring] + step * np.rint((theta - offsets[ring]) / step)

        step = 2 * np.pi / counts[i]
        a0 = point(i, offsets[i] + step * j)
        a1 = point(i, offsets[i] + step * (j + 1))
        normal_angle = offsets[i] + step * (j + 0.5)
        upper = point(i + 1, nearest_angle(i + 1, normal_angle))
        below = np.maximum(i - 1, 0)
        lower = point(below, nearest_angle(below, normal_angle))
        lower = np.where((i == 0)[..., None], 0.0, lower)  # ring 0 is interior only above the tip
        n = np.cross(a1 - a0, upper - a0)
        bulge = -np.einsum("...k,...k->...", n, lower - a0) / np.linalg.norm(n, axis=-1)
        return bulge.min(axis=1)

    def without_reflex_rings(self) -> "_Layout":
        """Drop, worst first, interior rings whose edges are not convex by _RING_MARGIN (a bull
        nose with a tiny corner radius, a cylinder shorter than a ring spacing). The first ring is
        interior only above a tip (else it bounds the bottom disk); the top ring never is."""
        layout = self
        while len(layout.rings) > (1 if layout.tip else 2):
            bulges = layout.ring_edge_bulges()
            worst = int(np.argmin(bulges))
            if bulges[worst] > _RING_MARGIN:
                break
            rings = list(layout.rings)
            rings.pop(worst + (0 if layout.tip else 1))
            layout = _Layout.of(rings, layout.tip, layout.segments, layout.radius)
        return layout

    def deviation(self, corner_radius: float) -> float:
        """Max over bands of `_band_deviation` (the disks lie in the true bottom / top planes)."""
        rows = [(rho, psi, n) for (rho, _, psi), n in zip(self.rings, self.counts)]
        if self.tip:
            rows.insert(0, (0.0, 0.0, 1))
        return max(_band_deviation(lo, hi, self.radius, corner_radius) for lo, hi in zip(rows[:-1], rows[1:]))


def _band_deviation(lower, upper, radius, corner_radius) -> float:
    """Deviation bound of the band between two rings given as (ρ, ψ, count).

    Mesh to true surface: each triangle is measured against the tangent plane T at the normal
    angle of its ring edge and the mid-profile angle ψ_m, a supporting plane of the true convex
    solid, so a point of the triangle is no further from the true surface than from T, which is
    at most its vertices' distance. A vertex on the arc at angle ψ, longitude offset
    Δθ <= π / count of its ring, lies exactly ρ sinψ_m (1 - cos Δθ) + rc (1 - cos(ψ - ψ_m))
    below T. True surface to mesh: for a true point at ψ_s take the ring nearer in ψ and its
    vertex nearest in θ; the same formula holds with ψ_s for ψ_m, and sinψ_s <= sinψ_b bounds
    both. Up the cylinder (upper ring on top) T is the vertical tangent plane: R - ρ cos Δθ;
    if the arc's last ring was dropped, the arc above the lower ring is bounded as above.
    """
    (rho_a, psi_a, n_a), (rho_b, psi_b, n_b) = lower, upper
    chord_a, chord_b = 1 - math.cos(math.pi / n_a), 1 - math.cos(math.pi / n_b)
    if psi_b is None:
        vertical = radius - min(rho_a * (1 - chord_a), rho_b * (1 - chord_b))
        arc_rest = rho_a * chord_a + corner_radius * (1 - math.cos(math.pi / 2 - psi_a))
        return max(vertical, arc_rest)
    lean = math.sin(psi_b)
    return lean * max(rho_a * chord_a, rho_b * chord_b) + corner_radius * (1 - math.cos((psi_b - psi_a) / 2))


def _segments_for(cutter: Cutter) -> int:
    if cutter.segments is not None:
        return int(cutter.segments)
    if cutter.chord_tolerance is None:
        return DEFAULT_SEGMENTS
    tol = float(cutter.chord_tolerance)
    r, rc, length = cutter.radius, cutter.corner_radius, cutter.length
    # smallest count of the form m 2^k (m = 3..7) that meets the tolerance: such counts halve
    # down to m vertices near the axis, and consecutive candidates differ by at most 4/3
    for segments in _CANDIDATE_SEGMENTS:
        if r * (1 - math.cos(math.pi / segments)) > tol:
            continue  # the circumferential chord alone is too coarse
        if _profile(r, rc, length, segments).deviation(rc) <= tol:
            return segments
    raise InputError(f"chord_tolerance {tol!r} mm needs more than {MAX_SEGMENTS} segments")


_CANDIDATE_SEGMENTS = sorted({m << k for m in range(3, 8) for k in range(11) if m << k <= MAX_SEGMENTS})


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


def _build(layout: _Layout) -> Mesh:
    """Snapped mesh of a layout: bottom tip cone or disk, bands between rings, top disk.

    Band between ring A (below) and ring B (above), both CCW seen from above: each A edge takes
    as apex the B vertex nearest to its normal angle, each B edge the nearest A vertex; these are
    the lateral faces of conv(A ∪ B).
    """
    first = 1 if layout.tip else 0
    points = [np.zeros((1, 3))] if layout.tip else []
    ring = []
    for i, count in enumerate(layout.counts):
        points.append(layout.point(i, np.arange(count)))
        ring.append(first + sum(layout.counts[:i]) + np.arange(count))
    vertices = snap_to_grid(np.concatenate(points))
    faces = []
    if layout.tip:  # cone from the tip to the lowest ring
        tip_index = np.zeros(len(ring[0]), dtype=np.int64)
        faces.append(np.stack([tip_index, np.roll(ring[0], -1), ring[0]], axis=1))
    else:  # the flat bottom, CCW seen from below
        faces.append(_strip(ring[0][::-1]))
    for i in range(len(ring) - 1):
        a, b = ring[i], ring[i + 1]
        ja, jb = np.arange(len(a)), np.arange(len(b))
        apex_b = b[layout.nearest(i + 1, layout.angles(i, ja + 0.5))]
        apex_a = a[layout.nearest(i, layout.angles(i + 1, jb + 0.5))]
        faces.append(np.stack([a, np.roll(a, -1), apex_b], axis=1))
        faces.append(np.stack([b, apex_a, np.roll(b, -1)], axis=1))
    faces.append(_strip(ring[-1]))
    return Mesh(vertices, np.concatenate(faces).astype(np.int64))


def shank(cutter: Mesh, height: float) -> Mesh:
    """The solid above a cutter mesh's top, where its shank and holder are, which do not cut:
    a prism `height` mm high on the cutter's top plane. Its section lies inside every section
    of the cutter's flank (the band between its top ring and the ring below, each ring turned
    half a segment from the next), so that a shank running where the flank cut meets nothing:
    the circle inscribed in both rings' polygons (a grid step or two less), through both rings'
    angles. height : a multiple of the grid step (a whole number of mm, say), so that the upper
    face stays on the grid."""
    vertices = cutter.vertices
    levels = np.unique(vertices[:, 2])
    radius = np.inf
    angles = []
    for z in levels[-2:]:  # the top ring and the ring below it
        ring = vertices[vertices[:, 2] == z]
        radius = min(radius, np.hypot(ring[:, 0], ring[:, 1]).min() * np.cos(np.pi / len(ring)))
        angles.append(np.arctan2(ring[:, 1], ring[:, 0]))
    theta = np.unique(np.concatenate(angles))  # ascending: CCW seen from above
    radius -= 2 * GRID
    ring = snap_to_grid(np.stack([radius * np.cos(theta), radius * np.sin(theta), np.full(len(theta), levels[-1])],
                                 axis=1))
    n = len(ring)
    lower, upper = np.arange(n), n + np.arange(n)
    after = np.roll(lower, -1)
    faces = [_strip(lower[::-1]), _strip(upper),
             np.stack([lower, after, after + n], axis=1), np.stack([lower, after + n, upper], axis=1)]
    return Mesh(np.concatenate([ring, ring + [0.0, 0.0, float(height)]]), np.concatenate(faces).astype(np.int64))


@functools.lru_cache(maxsize=64)
def _cutter_mesh(cutter: Cutter) -> Mesh:
    from millsim.milling.sweep import (
        prepare,  # the sweep's exact validator is the convexity check
    )

    segments = _segments_for(cutter)
    mesh = _build(_profile(cutter.radius, cutter.corner_radius, cutter.length, segments))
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
