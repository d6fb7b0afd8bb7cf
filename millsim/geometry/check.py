"""`check(mesh)`: millsim's invariant checker (topology, zero-area faces, exact self-intersections).

Notation (Manifold's): P and Q are the two faces of a candidate pair, p0 p1 p2 and q0 q1 q2 their
corners in counter-clockwise order; `o3(P, x)` = orient3d(p0, p1, p2, x), `o2` the exact orient2d
in the coordinate plane where a face's projection is not degenerate (its *projection axis*, the one
dropped). Every decision below is the sign of one of those two predicates or an exact comparison of
coordinates: no epsilon anywhere.

Improper intersection of two faces
----------------------------------
S is the set of corner *positions* P and Q have in common (a shared vertex index is a common
position; so is a Manifold-style duplicated vertex where two solids touch), A = conv(S): nothing,
a point or an edge. The pair intersects improperly when |S| = 3 (a duplicate face), or when the
closed point sets meet outside A:

    |S| = 0   any contact at all, a touching point included
    |S| = 1   anything but the common corner v
    |S| = 2   anything but the common edge vw: the faces are coplanar and on the same side (a fold)

so faces touching only along duplicated vertices/edges are fine, and crossing or overlapping ones
are not. The reduction that makes this a few segment tests: P ∩ Q is convex and its extreme points
lie on edges of P or of Q, and A is convex, so P ∩ Q leaves A iff some edge e of one face meets the
other outside A. For an edge e = [v, b] from the common corner that means "b is coplanar and the
direction v→b lies in the other face's closed angle at v"; for an edge away from S it means
"e meets the other face at all".

Faces whose corners are exactly collinear have no plane; `zero_area` counts them and the pair test
skips them (a mesh with one is invalid anyway).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import prange

from millsim.compile.jit import inner, leaf, njit
from millsim.errors import BooleanError, InputError
from millsim.geometry.predicates import (
    O3D_ERRBOUND,
    _rows_equal,
    orient2d,
    orient3d_exact_shared,
    orient3d_filter,
    orient3d_filter_of,
)
from millsim.geometry.spatial import (
    _face_boxes,
    near_boxes,
    stable_order,
    sweep_axis,
    sweep_pairs,
    sweep_pairs_sorting,
    triangle_pairs,
)


@dataclass(frozen=True)
class CheckReport:
    """What `check` found.

    closed              every undirected edge has exactly two faces
    oriented            no directed edge is used twice (so each interior edge is used once each
                        way); on a closed mesh: every directed edge once and its twin once
    boundary_edges      edges with one face
    nonmanifold_edges   edges with more than two faces
    nonmanifold_vertices vertices whose faces form more than one fan (pinched, or at a
                        non-manifold edge); informational, not part of `is_valid`
    zero_area           faces whose three corners are exactly collinear
    self_intersections  face pairs that intersect improperly (see the module docstring)
    components          connected parts, faces connected by shared edges
    genus               sum over components of (2 - chi) / 2; meaningful when closed and oriented
    volume              signed enclosed volume (float)
    intersecting_pairs  (self_intersections, 2) int64 face pairs, i < j
    """

    faces: int
    vertices: int
    closed: bool
    oriented: bool
    boundary_edges: int
    nonmanifold_edges: int
    nonmanifold_vertices: int
    zero_area: int
    self_intersections: int
    components: int
    genus: int
    volume: float
    intersecting_pairs: np.ndarray = field(repr=False, compare=False)

    @property
    def is_valid(self) -> bool:
        return self.closed and self.oriented and self.zero_area == 0 and self.self_intersections == 0

    def summary(self) -> str:
        """One line, e.g. 'valid: 12 faces, 8 vertices, 1 component, genus 0, volume 1'."""
        parts = [f"{self.faces} faces", f"{self.vertices} vertices",
                 f"{self.components} component{'s' if self.components != 1 else ''}",
                 f"genus {self.genus}", f"volume {self.volume:.9g}"]
        problems = []
        if not self.closed:
            problems.append(f"not closed ({self.boundary_edges} boundary edges, "
                            f"{self.nonmanifold_edges} non-manifold edges)")
        if not self.oriented:
            problems.append("not oriented")
        if self.zero_area:
            problems.append(f"{self.zero_area} zero-area faces")
        if self.self_intersections:
            shown = ", ".join(f"{i}-{j}" for i, j in self.intersecting_pairs[:3])
            more = ", ..." if self.self_intersections > 3 else ""
            problems.append(f"{self.self_intersections} self-intersecting face pairs ({shown}{more})")
        if self.nonmanifold_vertices:
            parts.append(f"{self.nonmanifold_vertices} non-manifold vertices")
        head = "valid" if self.is_valid else "INVALID"
        return f"{head}: " + ", ".join(parts) + ("; " + "; ".join(problems) if problems else "")


def check(mesh) -> CheckReport:
    """Check a mesh: topology, zero-area faces and exact self-intersections.

    mesh : `Mesh`, a trimesh.Trimesh, or a (vertices (n, 3) float64, faces (m, 3) int64) tuple
    """
    vertices, faces = as_arrays(mesh)
    n = len(vertices)
    m = len(faces)
    order = _edge_slots_by_key(faces, n)
    (boundary, nonmanifold, duplicated, n_edges, face_parent, corner_parent) = _edge_runs(faces, order)
    components, vertex_components, used, pinched = _vertex_counts(faces, n, face_parent, corner_parent)
    euler = vertex_components - n_edges + m
    axis = _projection_axes(vertices, faces)
    pairs = _intersecting_pairs(vertices, faces, axis)
    return CheckReport(
        faces=m,
        vertices=int(used),
        closed=bool(boundary == 0 and nonmanifold == 0),
        oriented=bool(duplicated == 0),
        boundary_edges=int(boundary),
        nonmanifold_edges=int(nonmanifold),
        nonmanifold_vertices=int(pinched),
        zero_area=int(np.count_nonzero(axis < 0)),
        self_intersections=len(pairs),
        components=int(components),
        genus=int((2 * components - euler) // 2),
        volume=volume(vertices, faces),
        intersecting_pairs=pairs,
    )


def check_or_raise(mesh, what: str) -> CheckReport:
    """`check(mesh)`, raising `BooleanError('<what>: <summary>')` when the mesh is not valid."""
    report = check(mesh)
    if not report.is_valid:
        raise BooleanError(f"{what}: {report.summary()}")
    return report


def as_arrays(mesh):
    """(vertices (n, 3) float64, faces (m, 3) int64), validated, from a Mesh, trimesh or tuple."""
    if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        vertices, faces = mesh
    elif hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        vertices, faces = mesh.vertices, mesh.faces
    else:
        raise InputError(f"check needs a Mesh, a trimesh or (vertices, faces), got {type(mesh).__name__}")
    try:
        vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"vertices must be an (n, 3) array of numbers ({exc})") from exc
    faces = np.asarray(faces)
    if vertices.size == 0:
        vertices = vertices.reshape(0, 3)
    if faces.size == 0:
        faces = np.zeros((0, 3), dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError(f"vertices must be (n, 3) and faces (m, 3), got {vertices.shape} and {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise InputError(f"faces must be integers, got {faces.dtype}")
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise InputError(f"face indices must lie in [0, {len(vertices)}), got [{faces.min()}, {faces.max()}]")
    if not np.isfinite(vertices).all():
        raise InputError("vertices must be finite")
    return vertices, faces


def volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed enclosed volume, as `Mesh.volume` computes it (divergence sum about the lowest
    corner), with a numba kernel and numpy's pairwise sum.

    vertices : (n, 3) float64;  faces : (m, 3) int64
    """
    if len(faces) == 0:
        return 0.0
    return float(_signed_volumes(vertices, faces, vertices.min(axis=0)).sum() / 6.0)


def projection_axes(mesh) -> np.ndarray:
    """Per face, the coordinate axis to drop so that its projection is not degenerate (decided
    exactly, the face's dominant normal component tried first), or -1 for a zero-area face.

    mesh : anything `check` accepts  ->  (m,) int64
    """
    return _projection_axes(*as_arrays(mesh))


def intersecting_pairs(mesh) -> np.ndarray:
    """Face pairs that intersect improperly, exact (see the module docstring).

    mesh : anything `check` accepts  ->  (k, 2) int64 pairs (i, j), i < j, sorted
    """
    vertices, faces = as_arrays(mesh)
    return _intersecting_pairs(vertices, faces, _projection_axes(vertices, faces))


#: Meshes from which new_face_problems gathers the faces near the fresh ones before pairing
#: (below it the grid costs more than sweeping all faces).
NEAR_FILTER_FACES = 20_000


def new_face_problems(vertices: np.ndarray, faces: np.ndarray, fresh: np.ndarray, others=None, alike=None):
    """What `check` would find wrong with the faces `fresh` of a mesh whose other faces are known
    to be valid among themselves (an operation's output: only what it made is tested).

    vertices : (n, 3) float64;  faces : (m, 3) int64;  fresh : (k,) int64 face ids
    others : (j,) int64 face ids, none of them fresh: test fresh faces against these only (the
    fresh faces were tested among themselves already); default every face, fresh ones included
    alike : (m,) bool or None, faces valid among themselves although fresh (the faces of one
    valid input kept whole): a pair of two of them is not tested
    Returns (number of zero-area faces among fresh, (p, 2) int64 improper pairs with a fresh face).
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    fresh = np.asarray(fresh, dtype=np.int64)
    if len(fresh) == 0:
        return 0, np.zeros((0, 2), dtype=np.int64)
    axis, lo, hi, planes = _axes_and_boxes(vertices, faces)
    if others is not None:
        others = np.asarray(others, dtype=np.int64)
        pairs = _pairs_of(sweep_pairs(lo[fresh], hi[fresh], lo[others], hi[others]), fresh, others)
    else:
        if len(faces) > NEAR_FILTER_FACES and len(faces) > 8 * len(fresh):
            # only faces near the fresh ones can meet them (a grid over the fresh faces' boxes)
            near = np.flatnonzero(near_boxes(lo, hi, lo[fresh], hi[fresh]))
            pairs = _pairs_of(sweep_pairs(lo[fresh], hi[fresh], lo[near], hi[near]), fresh, near)
        else:
            pairs = _pairs_of(sweep_pairs(lo[fresh], hi[fresh], lo, hi), fresh, np.arange(len(faces)))
        # a pair of two fresh faces comes out both ways (and a face with itself): kept once; a
        # pair of two alike faces is not tested
        pairs = _kept_pairs(pairs, fresh, np.int64(len(faces)),
                            np.zeros(0, dtype=np.bool_) if alike is None else np.ascontiguousarray(alike, dtype=np.bool_))
    bad = pairs[_improper_flags(vertices, faces, axis, planes, pairs).view(np.bool_)]
    return _count_zero(axis, fresh), bad


@njit(shared=True)
def new_face_counts(vertices, faces, fresh, others, alike):
    """`new_face_problems` counted in one kernel, for callers that only need to know whether
    the faces pass (the milling fast path): (zero-area faces among fresh, improper pairs). others:
    (j,) int64 face ids, or an empty array for every face; alike: (m,) bool or empty. Always the
    serial test, with the pairs from `sweep_pairs_sorting` (for patch-sized meshes)."""
    if len(fresh) == 0:
        return 0, 0
    axis, lo, hi, planes = _axes_and_boxes(vertices, faces)
    if len(others) == 0:
        return _count_zero(axis, fresh), _improper_count_among(vertices, faces, axis, planes, lo, hi, fresh, alike)
    pairs = _pairs_of(sweep_pairs_sorting(_rows_of(lo, fresh), _rows_of(hi, fresh), _rows_of(lo, others),
                                          _rows_of(hi, others)), fresh, others)
    bad = 0
    for r in range(pairs.shape[0]):
        if _improper(vertices, faces, axis, planes, pairs[r, 0], pairs[r, 1]):
            bad += 1
    return _count_zero(axis, fresh), bad


@inner(shared=True)
def _improper_count_among(V, F, axis, planes, lo, hi, fresh, alike):
    """The improper pairs `_kept_pairs` keeps of every fresh face against every face, counted
    in one box sweep over all the faces (along the axis `sweep_axis` picks): no pair array, and
    each pair of two fresh faces met once instead of both ways. alike: (m,) bool or empty."""
    m = F.shape[0]
    is_fresh = np.zeros(m, dtype=np.bool_)
    for f in fresh:
        is_fresh[f] = True
    use_alike = len(alike) > 0
    ax = sweep_axis(lo, hi, lo, hi)
    u = 1 if ax == 0 else 0  # the two other axes
    w = 1 if ax == 2 else 2
    order = stable_order(lo[:, ax].copy())
    opened = np.empty(m, dtype=np.int64)
    n_open = 0
    bad = 0
    for r in range(m):
        f = order[r]
        x = lo[f, ax]
        kept = 0
        for k in range(n_open):
            g = opened[k]
            if hi[g, ax] < x:
                continue  # closed before x: it meets no later box
            opened[kept] = g
            kept += 1
            if not (is_fresh[f] or is_fresh[g]) or (use_alike and alike[f] and alike[g]):
                continue
            if lo[f, u] <= hi[g, u] and lo[g, u] <= hi[f, u] and lo[f, w] <= hi[g, w] and lo[g, w] <= hi[f, w]:
                # as `_kept_pairs` orders it: the fresh face first, the lower id of two fresh ones
                a, b = (f, g) if is_fresh[f] and (not is_fresh[g] or f < g) else (g, f)
                if _improper(V, F, axis, planes, a, b):
                    bad += 1
        opened[kept] = f
        n_open = kept + 1
    return bad


@njit
def _rows_of(a, rows):
    """a[rows] for a (m, 3) float64 array."""
    out = np.empty((len(rows), 3))
    for r in range(len(rows)):
        for k in range(3):
            out[r, k] = a[rows[r], k]
    return out


@njit
def _axes_and_boxes(vertices, faces):
    """_projection_axes, the faces' boxes (spatial.triangle_boxes) and their planes
    (`_face_planes`), in one call."""
    lo = np.empty((faces.shape[0], 3))
    hi = np.empty((faces.shape[0], 3))
    _face_boxes(vertices, faces, lo, hi)
    return _projection_axes(vertices, faces), lo, hi, _face_planes(vertices, faces)


@njit
def _pairs_of(local, rows_a, rows_b):
    """Pairs of positions in rows_a and rows_b, as the rows themselves ((k, 2) int64)."""
    out = np.empty((local.shape[0], 2), dtype=np.int64)
    for r in range(local.shape[0]):
        out[r, 0] = rows_a[local[r, 0]]
        out[r, 1] = rows_b[local[r, 1]]
    return out


@njit
def _kept_pairs(pairs, fresh, m, alike):
    """The pairs (fresh face, any face) to test: a pair of two fresh faces once (the lower id
    first, no face with itself), none of two faces both `alike` (when alike is given)."""
    is_fresh = np.zeros(m, dtype=np.bool_)
    for f in fresh:
        is_fresh[f] = True
    use_alike = len(alike) > 0
    out = np.empty((pairs.shape[0], 2), dtype=np.int64)
    n = 0
    for r in range(pairs.shape[0]):
        f = pairs[r, 0]
        g = pairs[r, 1]
        if is_fresh[g] and not f < g:
            continue
        if use_alike and alike[f] and alike[g]:
            continue
        out[n, 0] = f
        out[n, 1] = g
        n += 1
    return out[:n]


@njit
def _count_zero(axis, fresh):
    n = 0
    for f in fresh:
        if axis[f] < 0:
            n += 1
    return n


def improper_flags(mesh, pairs) -> np.ndarray:
    """For given face pairs, whether each intersects improperly: (k,) bool. For tests and tools.

    mesh : anything `check` accepts;  pairs : (k, 2) int64 face indices
    """
    vertices, faces = as_arrays(mesh)
    pairs = np.ascontiguousarray(pairs, dtype=np.int64).reshape(-1, 2)
    if pairs.size and (pairs.min() < 0 or pairs.max() >= len(faces)):
        raise InputError(f"face pairs must index faces in [0, {len(faces)})")
    return _improper_flags(vertices, faces, _projection_axes(vertices, faces), _face_planes(vertices, faces),
                           pairs).view(np.bool_)


def _intersecting_pairs(vertices, faces, axis):
    if len(faces) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    candidates = triangle_pairs(vertices, faces)
    pairs = candidates[_improper_flags(vertices, faces, axis, _face_planes(vertices, faces), candidates).view(np.bool_)]
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


# ------------------------------------------------------------------ topology kernels


@leaf(inlined=True)
def _slot_ends(faces, s):
    """Directed edge slot s = 3 f + k runs from corner k of face f to corner k + 1."""
    f = s // 3
    k = s - 3 * f
    return faces[f, k], faces[f, (k + 1) % 3]


@njit
def _edge_slots_by_key(faces, n):
    """The 3m directed edge slots sorted by (low end, high end, direction): two stable counting
    sorts, O(m + n). Returns (3m,) int64."""
    total = 3 * faces.shape[0]
    counts = np.zeros(2 * n + 1, dtype=np.int64)
    for s in range(total):
        a, b = _slot_ends(faces, s)
        counts[2 * max(a, b) + (1 if a > b else 0) + 1] += 1
    for i in range(2 * n):
        counts[i + 1] += counts[i]
    by_high = np.empty(total, dtype=np.int64)
    for s in range(total):
        a, b = _slot_ends(faces, s)
        key = 2 * max(a, b) + (1 if a > b else 0)
        by_high[counts[key]] = s
        counts[key] += 1
    counts = np.zeros(n + 1, dtype=np.int64)
    for s in range(total):
        a, b = _slot_ends(faces, s)
        counts[min(a, b) + 1] += 1
    for i in range(n):
        counts[i + 1] += counts[i]
    order = np.empty(total, dtype=np.int64)
    for r in range(total):
        s = by_high[r]
        a, b = _slot_ends(faces, s)
        order[counts[min(a, b)]] = s
        counts[min(a, b)] += 1
    return order


@leaf(inlined=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@leaf
def _union(parent, i, j):
    ri = _find(parent, i)
    rj = _find(parent, j)
    if ri != rj:
        if ri < rj:
            parent[rj] = ri
        else:
            parent[ri] = rj


@njit
def _edge_runs(faces, order):
    """Walk the sorted edge slots one undirected edge at a time: count boundary, non-manifold and
    doubly-directed edges, join the faces of each edge (components) and, across each manifold
    edge, the corners at its two ends (vertex fans)."""
    m = faces.shape[0]
    total = 3 * m
    face_parent = np.arange(m)
    corner_parent = np.arange(total)
    boundary = 0
    nonmanifold = 0
    duplicated = 0
    n_edges = 0
    r = 0
    while r < total:
        s = order[r]
        a, b = _slot_ends(faces, s)
        lo = min(a, b)
        hi = max(a, b)
        t = r + 1
        while t < total:
            c, d = _slot_ends(faces, order[t])
            if min(c, d) != lo or max(c, d) != hi:
                break
            t += 1
        n_edges += 1
        if t - r == 1:
            boundary += 1
        elif t - r > 2:
            nonmanifold += 1
        twice = False
        for q in range(r + 1, t):
            a0, _ = _slot_ends(faces, order[q - 1])
            a1, _ = _slot_ends(faces, order[q])
            if a0 == a1:  # sorted by direction inside the run: repeats are adjacent
                twice = True
            _union(face_parent, order[r] // 3, order[q] // 3)
        if twice:
            duplicated += 1
        elif t - r == 2:
            s1 = order[r]
            s2 = order[r + 1]
            head1 = 3 * (s1 // 3) + (s1 % 3 + 1) % 3
            head2 = 3 * (s2 // 3) + (s2 % 3 + 1) % 3
            _union(corner_parent, s1, head2)  # tail of one slot is the head of its twin
            _union(corner_parent, head1, s2)
        r = t
    return boundary, nonmanifold, duplicated, n_edges, face_parent, corner_parent


@njit
def _vertex_counts(faces, n, face_parent, corner_parent):
    """components, sum over components of their vertex counts, used vertices, vertices with
    more than one fan."""
    m = faces.shape[0]
    components = 0
    for f in range(m):
        if _find(face_parent, f) == f:
            components += 1
    for c in range(3 * m):
        _find(corner_parent, c)
    # corners grouped by vertex (counting sort)
    starts = np.zeros(n + 1, dtype=np.int64)
    for c in range(3 * m):
        starts[faces[c // 3, c % 3] + 1] += 1
    for v in range(n):
        starts[v + 1] += starts[v]
    fill = starts[:-1].copy()
    corners = np.empty(3 * m, dtype=np.int64)
    for c in range(3 * m):
        v = faces[c // 3, c % 3]
        corners[fill[v]] = c
        fill[v] += 1
    seen_component = np.full(m, -1, dtype=np.int64)
    seen_fan = np.full(3 * m, -1, dtype=np.int64)
    vertex_components = 0
    used = 0
    pinched = 0
    for v in range(n):
        if starts[v] == starts[v + 1]:
            continue
        used += 1
        fans = 0
        for r in range(starts[v], starts[v + 1]):
            c = corners[r]
            comp = face_parent[c // 3]
            if seen_component[comp] != v:
                seen_component[comp] = v
                vertex_components += 1
            fan = corner_parent[c]
            if seen_fan[fan] != v:
                seen_fan[fan] = v
                fans += 1
        if fans > 1:
            pinched += 1
    return components, vertex_components, used, pinched


# ------------------------------------------------------------------ geometric kernels


@njit
def _signed_volumes(vertices, faces, origin):
    """Six times the signed volume of the tetrahedron (origin, face), per face: (m,) float64."""
    m = faces.shape[0]
    out = np.empty(m)
    for f in range(m):
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        ax = vertices[a, 0] - origin[0]
        ay = vertices[a, 1] - origin[1]
        az = vertices[a, 2] - origin[2]
        bx = vertices[b, 0] - origin[0]
        by = vertices[b, 1] - origin[1]
        bz = vertices[b, 2] - origin[2]
        cx = vertices[c, 0] - origin[0]
        cy = vertices[c, 1] - origin[1]
        cz = vertices[c, 2] - origin[2]
        out[f] = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
    return out


@njit
def _projection_axes(vertices, faces):
    m = faces.shape[0]
    axis = np.empty(m, dtype=np.int64)
    for f in range(m):
        a = vertices[faces[f, 0]]
        b = vertices[faces[f, 1]]
        c = vertices[faces[f, 2]]
        # float normal only to choose which exact test to try first
        nx = abs((b[1] - a[1]) * (c[2] - a[2]) - (b[2] - a[2]) * (c[1] - a[1]))
        ny = abs((b[2] - a[2]) * (c[0] - a[0]) - (b[0] - a[0]) * (c[2] - a[2]))
        nz = abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))
        first = 0 if (nx >= ny and nx >= nz) else (1 if ny >= nz else 2)
        axis[f] = -1
        for t in range(3):
            k = (first + t) % 3
            if _o2(vertices, k, faces[f, 0], faces[f, 1], faces[f, 2]) != 0:
                axis[f] = k
                break
    return axis


@leaf(inlined=True)
def _o2(V, ax, a, b, c):
    """orient2d of vertices a, b, c projected along axis ax (cyclic axes, so the sign is that of
    the normal's component ax)."""
    i = (ax + 1) % 3
    j = (ax + 2) % 3
    return orient2d(V[a, i], V[a, j], V[b, i], V[b, j], V[c, i], V[c, j])


@leaf
def _o3(V, a, b, c, d):
    """orient3d of vertices a, b, c, d. The first stage of `orient3d` (the same static filter with
    the same bound) runs here on scalars, because building the four (3,) views costs more than
    the filter; whatever it cannot certify goes to `orient3d` itself. Same sign, always."""
    det, bound = orient3d_filter(V[a, 0], V[a, 1], V[a, 2], V[b, 0], V[b, 1], V[b, 2],
                                 V[c, 0], V[c, 1], V[c, 2], V[d, 0], V[d, 1], V[d, 2])
    if det > bound:
        return 1
    if det < -bound:
        return -1
    if bound == 0.0:
        return 0  # as in orient3d: every product is exactly zero (an axis-aligned plane)
    if (_same_position(V, a, b) or _same_position(V, a, c) or _same_position(V, a, d)
            or _same_position(V, b, c) or _same_position(V, b, d) or _same_position(V, c, d)):
        return 0  # as in orient3d: two equal rows
    return orient3d_exact_shared(V[a], V[b], V[c], V[d])


@njit
def _face_planes(V, F):
    """(m, 6) per face f = p0 p1 p2: the minors of its plane, m = (p1 - p0) x (p2 - p0), and
    their sums of absolute products, so that `_side` tests a point against the plane with one
    dot product."""
    out = np.empty((F.shape[0], 6))
    for f in range(F.shape[0]):
        a, b, c = F[f, 0], F[f, 1], F[f, 2]
        ux, uy, uz = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
        vx, vy, vz = V[c, 0] - V[a, 0], V[c, 1] - V[a, 1], V[c, 2] - V[a, 2]
        out[f, 0] = uy * vz - uz * vy
        out[f, 1] = uz * vx - ux * vz
        out[f, 2] = ux * vy - uy * vx
        out[f, 3] = abs(uy * vz) + abs(uz * vy)
        out[f, 4] = abs(uz * vx) + abs(ux * vz)
        out[f, 5] = abs(ux * vy) + abs(uy * vx)
    return out


@leaf
def _side(V, F, planes, f, d):
    """o3(f, d) = _o3(V, p0, p1, p2, d) for face f = p0 p1 p2, with its plane's minors given
    (`_face_planes`): the determinant expanded along d's row, a sum of three products of a
    difference and a minor like orient3d's own, so the same static error bound holds; a sign
    the filter cannot certify comes from `_o3`."""
    a = F[f, 0]
    wx, wy, wz = V[d, 0] - V[a, 0], V[d, 1] - V[a, 1], V[d, 2] - V[a, 2]
    det = wx * planes[f, 0] + wy * planes[f, 1] + wz * planes[f, 2]
    bound = O3D_ERRBOUND * (abs(wx) * planes[f, 3] + abs(wy) * planes[f, 4] + abs(wz) * planes[f, 5])
    if det > bound:
        return 1
    if det < -bound:
        return -1
    if bound == 0.0:
        return 0  # every product exactly zero (d on an axis-aligned face's plane), as in `_o3`
    return _o3(V, a, F[f, 1], F[f, 2], d)


@leaf(inlined=True)
def _same_position(V, a, b):
    return a == b or _rows_equal(V, a, V, b)


@leaf
def _point_in_triangle_2d(V, ax, p, t0, t1, t2):
    """Closed triangle t0 t1 t2 (not degenerate in projection ax) contains coplanar point p."""
    s = _o2(V, ax, t0, t1, t2)
    return (_o2(V, ax, t0, t1, p) * s >= 0 and _o2(V, ax, t1, t2, p) * s >= 0
            and _o2(V, ax, t2, t0, p) * s >= 0)


@leaf
def _segments_meet_2d(V, ax, p1, p2, p3, p4):
    """Closed coplanar segments [p1, p2] and [p3, p4] meet (projection ax)."""
    d1 = _o2(V, ax, p3, p4, p1)
    d2 = _o2(V, ax, p3, p4, p2)
    if d1 * d2 > 0:
        return False
    d3 = _o2(V, ax, p1, p2, p3)
    d4 = _o2(V, ax, p1, p2, p4)
    if d3 * d4 > 0:
        return False
    if d1 == 0 and d2 == 0:  # collinear: their bounding boxes decide
        for k in ((ax + 1) % 3, (ax + 2) % 3):
            if max(V[p1, k], V[p2, k]) < min(V[p3, k], V[p4, k]):
                return False
            if max(V[p3, k], V[p4, k]) < min(V[p1, k], V[p2, k]):
                return False
    return True


@leaf
def _edge_separates(V, ax, t0, t1, t2, q0, q1, q2):
    """Some edge of triangle t0 t1 t2 (not degenerate in projection ax) has q0, q1, q2 strictly
    on the side away from the triangle."""
    s = _o2(V, ax, t0, t1, t2)
    for e in range(3):
        a = t0 if e == 0 else (t1 if e == 1 else t2)
        b = t1 if e == 0 else (t2 if e == 1 else t0)
        if _o2(V, ax, a, b, q0) * s < 0 and _o2(V, ax, a, b, q1) * s < 0 and _o2(V, ax, a, b, q2) * s < 0:
            return True
    return False


@leaf
def _coplanar_triangles_meet(V, ax, p0, p1, p2, q0, q1, q2):
    """Closed coplanar triangles meet (projection ax is not degenerate for either)."""
    # apart when an edge of one has the other's three corners strictly on its outer side (the
    # usual answer for the neighbours of a flat region: settled before the full tests)
    if _edge_separates(V, ax, p0, p1, p2, q0, q1, q2) or _edge_separates(V, ax, q0, q1, q2, p0, p1, p2):
        return False
    if _point_in_triangle_2d(V, ax, p0, q0, q1, q2) or _point_in_triangle_2d(V, ax, q0, p0, p1, p2):
        return True
    for e in range(3):
        a = p0 if e == 0 else (p1 if e == 1 else p2)
        b = p1 if e == 0 else (p2 if e == 1 else p0)
        if (_segments_meet_2d(V, ax, a, b, q0, q1) or _segments_meet_2d(V, ax, a, b, q1, q2)
                or _segments_meet_2d(V, ax, a, b, q2, q0)):
            return True
    return False


@leaf
def _segment_meets_triangle(V, a, b, oa, ob, t0, t1, t2, ax):
    """Closed segment [a, b] meets closed triangle t0 t1 t2; oa, ob = o3(T, a), o3(T, b)."""
    if oa * ob > 0:
        return False
    if oa == 0 and ob == 0:
        if _point_in_triangle_2d(V, ax, a, t0, t1, t2):
            return True
        return (_segments_meet_2d(V, ax, a, b, t0, t1) or _segments_meet_2d(V, ax, a, b, t1, t2)
                or _segments_meet_2d(V, ax, a, b, t2, t0))
    if oa == 0:
        return _point_in_triangle_2d(V, ax, a, t0, t1, t2)
    if ob == 0:
        return _point_in_triangle_2d(V, ax, b, t0, t1, t2)
    # a and b strictly on both sides: the line ab crosses the closed triangle iff it passes on no
    # two edges from opposite sides
    s0, s1, s2 = _line_sides(V, a, b, t0, t1, t2)
    return not ((s0 > 0 or s1 > 0 or s2 > 0) and (s0 < 0 or s1 < 0 or s2 < 0))


@leaf
def _line_sides(V, a, b, t0, t1, t2):
    """(_o3(a, b, t0, t1), _o3(a, b, t1, t2), _o3(a, b, t2, t0)): the filter of each as
    `orient3d_filter` computes it, bit for bit, from the differences t - a taken once; a sign it
    cannot certify comes from `_o3`."""
    ux, uy, uz = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
    x0, y0, z0 = V[t0, 0] - V[a, 0], V[t0, 1] - V[a, 1], V[t0, 2] - V[a, 2]
    x1, y1, z1 = V[t1, 0] - V[a, 0], V[t1, 1] - V[a, 1], V[t1, 2] - V[a, 2]
    x2, y2, z2 = V[t2, 0] - V[a, 0], V[t2, 1] - V[a, 1], V[t2, 2] - V[a, 2]
    return (_filtered_o3(V, a, b, t0, t1, ux, uy, uz, x0, y0, z0, x1, y1, z1),
            _filtered_o3(V, a, b, t1, t2, ux, uy, uz, x1, y1, z1, x2, y2, z2),
            _filtered_o3(V, a, b, t2, t0, ux, uy, uz, x2, y2, z2, x0, y0, z0))


@leaf
def _filtered_o3(V, a, b, c, d, ux, uy, uz, vx, vy, vz, wx, wy, wz):
    """_o3(V, a, b, c, d) given u = b - a, v = c - a, w = d - a: `orient3d_filter_of` on them,
    then `_o3` for what it cannot certify."""
    det, bound = orient3d_filter_of(ux, uy, uz, vx, vy, vz, wx, wy, wz)
    if det > bound:
        return 1
    if det < -bound:
        return -1
    return _o3(V, a, b, c, d)


@leaf(inlined=True)
def _in_angle(V, ax, v, t1, t2, b):
    """Coplanar point b lies in the closed angle of triangle v t1 t2 at corner v."""
    s = _o2(V, ax, v, t1, t2)
    return _o2(V, ax, v, t1, b) * s >= 0 and _o2(V, ax, v, b, t2) * s >= 0


@leaf
def _match(V, F, f, i, g):
    """Which corner of face g is at the position of corner i of face f, or -1."""
    a = F[f, i]
    for j in range(3):
        if _same_position(V, a, F[g, j]):
            return j
    return -1


@leaf
def _improper(V, F, axis, planes, f, g):
    """Faces f and g intersect improperly (module docstring). Zero-area faces are skipped.
    planes: `_face_planes(V, F)`."""
    axf = axis[f]
    axg = axis[g]
    if axf < 0 or axg < 0:
        return False
    m0 = _match(V, F, f, 0, g)
    m1 = _match(V, F, f, 1, g)
    m2 = _match(V, F, f, 2, g)
    shared = (m0 >= 0) + (m1 >= 0) + (m2 >= 0)
    p0, p1, p2 = F[f, 0], F[f, 1], F[f, 2]
    q0, q1, q2 = F[g, 0], F[g, 1], F[g, 2]
    if shared == 3:
        return True
    if shared == 2:
        # c1 = the corner of f not in S, c2 = the one of g; S = {v, w}
        i0 = 0 if m0 < 0 else (1 if m1 < 0 else 2)
        j0 = 3 - (m0 + m1 + m2 + 1)  # the corner of g matched by none: 0 + 1 + 2 - (the two matched)
        c1 = F[f, i0]
        v = F[f, (i0 + 1) % 3]
        w = F[f, (i0 + 2) % 3]
        c2 = F[g, j0]
        if _side(V, F, planes, f, c2) != 0:  # (v, w, c1) is f's corner order rotated
            return False
        return _o2(V, axf, v, w, c1) == _o2(V, axf, v, w, c2)
    if shared == 1:
        i0 = 0 if m0 >= 0 else (1 if m1 >= 0 else 2)
        j0 = m0 if m0 >= 0 else (m1 if m1 >= 0 else m2)
        v = F[f, i0]
        b = F[f, (i0 + 1) % 3]
        c = F[f, (i0 + 2) % 3]
        vg = F[g, j0]
        d = F[g, (j0 + 1) % 3]
        e = F[g, (j0 + 2) % 3]
        ob = _side(V, F, planes, g, b)
        oc = _side(V, F, planes, g, c)
        if ob * oc > 0:  # f meets the plane of g only at v
            return False
        od = _side(V, F, planes, f, d)
        oe = _side(V, F, planes, f, e)
        if od * oe > 0:
            return False
        if ob == 0 and _in_angle(V, axg, vg, d, e, b):
            return True
        if oc == 0 and _in_angle(V, axg, vg, d, e, c):
            return True
        if od == 0 and _in_angle(V, axf, v, b, c, d):
            return True
        if oe == 0 and _in_angle(V, axf, v, b, c, e):
            return True
        if ob == 0 and oc == 0:
            # coplanar: each face lies in its angle at v, and two such angles (each under a
            # half turn) meet beyond v only if a side ray of one lies in the other, which the
            # four tests above rule out
            return False
        return (_segment_meets_triangle(V, b, c, ob, oc, q0, q1, q2, axg)
                or _segment_meets_triangle(V, d, e, od, oe, p0, p1, p2, axf))
    # no common position: any contact
    oq0 = _side(V, F, planes, f, q0)
    oq1 = _side(V, F, planes, f, q1)
    oq2 = _side(V, F, planes, f, q2)
    if (oq0 > 0 and oq1 > 0 and oq2 > 0) or (oq0 < 0 and oq1 < 0 and oq2 < 0):
        return False
    if oq0 == 0 and oq1 == 0 and oq2 == 0:
        return _coplanar_triangles_meet(V, axf, p0, p1, p2, q0, q1, q2)
    op0 = _side(V, F, planes, g, p0)
    op1 = _side(V, F, planes, g, p1)
    op2 = _side(V, F, planes, g, p2)
    if (op0 > 0 and op1 > 0 and op2 > 0) or (op0 < 0 and op1 < 0 and op2 < 0):
        return False
    return (_segment_meets_triangle(V, p0, p1, op0, op1, q0, q1, q2, axg)
            or _segment_meets_triangle(V, p1, p2, op1, op2, q0, q1, q2, axg)
            or _segment_meets_triangle(V, p2, p0, op2, op0, q0, q1, q2, axg)
            or _segment_meets_triangle(V, q0, q1, oq0, oq1, p0, p1, p2, axf)
            or _segment_meets_triangle(V, q1, q2, oq1, oq2, p0, p1, p2, axf)
            or _segment_meets_triangle(V, q2, q0, oq2, oq0, p0, p1, p2, axf))


#: Pair counts from which the improper-pair test runs on all cores: below it, waking the
#: thread pool costs more than the test (and on a busy machine up to milliseconds a call).
PARALLEL_PAIRS = 50_000


def _improper_flags(V, F, axis, planes, pairs):
    """(k,) uint8: whether each face pair intersects improperly (planes: `_face_planes`)."""
    if len(pairs) >= PARALLEL_PAIRS:
        return _improper_flags_parallel(V, F, axis, planes, pairs)
    return _improper_flags_serial(V, F, axis, planes, pairs)


@leaf
def _flag_improper(V, F, axis, planes, pairs, flags, lo, hi):
    """flags[r] = 1 where pair r (lo <= r < hi) intersects improperly."""
    for r in range(lo, hi):
        if _improper(V, F, axis, planes, pairs[r, 0], pairs[r, 1]):
            flags[r] = 1


@njit
def _improper_flags_serial(V, F, axis, planes, pairs):
    flags = np.zeros(pairs.shape[0], dtype=np.uint8)
    _flag_improper(V, F, axis, planes, pairs, flags, 0, pairs.shape[0])
    return flags


@njit(parallel=True)
def _improper_flags_parallel(V, F, axis, planes, pairs):
    k = pairs.shape[0]
    flags = np.zeros(k, dtype=np.uint8)
    chunks = 256
    for c in prange(chunks):
        _flag_improper(V, F, axis, planes, pairs, flags, c * k // chunks, (c + 1) * k // chunks)
    return flags
