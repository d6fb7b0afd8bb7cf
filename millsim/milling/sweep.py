"""The solid swept by a convex cutter along a straight move, built directly as a convex hull.

Notation. P is the cutter: a closed, outward-oriented, convex mesh. A move goes from p0 to p1,
d = p1 - p0 (exact real, never rounded for a decision). The swept solid is the convex hull of
P + p0 and P + p1, which is the Minkowski sum P ⊕ [p0, p1]. Its faces, by the normal-cone
argument for Minkowski sums, are:

* every face f of P with s_f = sign(n_f · d) < 0 ("back"), translated by p0;
* every face with s_f > 0 ("front"), translated by p1;
* every silhouette edge of P (between a back and a front face) extruded along d: one planar
  parallelogram, two triangles;
* every planar facet ("group": maximal set of coplanar adjacent faces, e.g. the flat bottom of
  an end mill, else one triangle) with s = 0, stretched into the convex polygon facet ⊕ [0, d].
  Its vertices follow from the signs σ of the faces across the facet's boundary edges alone
  (table in `_assemble`); it is strip-triangulated, so no triangle has zero area. Two stretched
  facets meet along an edge parallel to d, and quads meet them at their transition edges, so
  the result is closed without any geometric computation.

Every topological decision is one exact sign s_f. Face normals are exact integer vectors
(coordinates scaled by their common power-of-two denominator), so s_f is the sign of an integer
vector dotted with the exact difference p1 - p0: a floating-point filter with a proved error
bound decides almost all faces, exact integer arithmetic (Python ints) the rest (faces nearly or exactly
parallel to d).

Output vertices are `fl(c + p0)` and `fl(c + p1)` for cutter vertices c. When c and the points are
multiples of the cutter grid (`millsim.milling.cutter.GRID`, 2**-20 mm) and below 2**32 mm in magnitude
the additions are exact, so the output is exactly the convex hull (closed, oriented, convex, no
zero-area triangles). Off the grid, each vertex is off by at most half an ulp; the combinatorics
are still those of the exact hull.
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

from millsim.compile.jit import njit
from millsim.errors import InputError
from millsim.geometry.mesh import Mesh

__all__ = ["SweepPlan", "prepare", "sweep"]

# s_f filter: |fl(ñ·d̃) - n·d| <= 5.1 u Σ|ñ_i d̃_i| + 3 * 2**-1075 (u = 2**-53: rounding of the
# normal, of p1 - p0, of three products and two sums; subnormal products add an absolute error).
# 8u and 2**-1000 leave room for the rounding of the bound itself.
_SIGN_FILTER_RELATIVE = 2.0 ** -50
_SIGN_FILTER_ABSOLUTE = 2.0 ** -1000
_AMBIGUOUS = 2  # kernel result for a face whose sign the filter cannot certify


# ---------------------------------------------------------------------------------------- plan
@dataclass(eq=False)
class SweepPlan:
    """Everything about a convex cutter that does not depend on the move.

    vertices     : (n, 3) float64 cutter vertices
    faces        : (m, 3) int64 outward CCW
    normals      : (m, 3) float64 exact integer normals, rounded (for the sign filter)
    normals_exact: list of m (int, int, int), the exact normals of the integer-scaled
                   vertices (scaled by their common power-of-two denominator)
    edges        : (E, 4) int64 rows (u, v, left face holding u->v, right face), only edges
                   between different groups (edges inside a planar facet never matter)
    face_group   : (m,) int64 planar facet of each face
    group_face   : (G,) int64 one face of each group (its sign is the group's sign)
    group_ptr    : (G + 1,) int64 CSR offsets into group_verts / group_nbrs
    group_verts  : (Σ,) int64 boundary vertices of each group, CCW seen from outside
    group_nbrs   : (Σ,) int64 face across boundary edge group_verts[i] -> group_verts[i + 1]
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    normals_exact: list
    edges: np.ndarray
    face_group: np.ndarray
    group_face: np.ndarray
    group_ptr: np.ndarray
    group_verts: np.ndarray
    group_nbrs: np.ndarray
    max_polygon: int

    @property
    def group_sizes(self) -> np.ndarray:
        """(G,) int64 number of cutter faces in each planar facet."""
        return np.bincount(self.face_group, minlength=len(self.group_face))

    def face_signs(self, p0, p1) -> np.ndarray:
        """(m,) int8 exact sign(n_f · (p1 - p0)) of every face; p0, p1 (3,) float-like."""
        return self._signs(_point(p0, "p0"), _point(p1, "p1"))

    def _signs(self, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        d = p1 - p0
        signs = np.empty(len(self.faces), dtype=np.int8)
        ambiguous = _face_signs(self.normals, d, signs)
        if ambiguous:
            dx, dy, dz = _exact_difference(p0, p1)
            for f in np.flatnonzero(signs == _AMBIGUOUS).tolist():
                nx, ny, nz = self.normals_exact[f]
                dot = nx * dx + ny * dy + nz * dz
                signs[f] = (dot > 0) - (dot < 0)
        return signs

    def sweep(self, p0, p1) -> Mesh | None:
        """The convex solid swept from p0 to p1, or None for a zero-length move.

        p0, p1 : (3,) float-like, finite
        """
        p0 = _point(p0, "p0")
        p1 = _point(p1, "p1")
        if np.array_equal(p0, p1):
            return None
        return self.sweep_between(p0, p1)

    def sweep_between(self, p0: np.ndarray, p1: np.ndarray) -> Mesh:
        """`sweep` of two points it has checked: (3,) float64 arrays, finite, without -0.0, and
        different (the simulation's snapped cut ends)."""
        # the signs and the solid in one kernel call when the float filter settles every sign
        ambiguous, vertices, faces = _sweep_kernel(
            self.normals, self.vertices, p0, p1, self.faces, self.edges, self.group_face, self.group_ptr,
            self.group_verts, self.group_nbrs, self.max_polygon)
        if ambiguous:
            vertices, faces = _assemble(
                self.vertices, p0, p1, self.faces, self._signs(p0, p1), self.edges, self.group_face,
                self.group_ptr, self.group_verts, self.group_nbrs, self.max_polygon)
        return Mesh(vertices, faces)


_PLANS: "weakref.WeakKeyDictionary[Mesh, tuple]" = weakref.WeakKeyDictionary()


def prepare(cutter_mesh: Mesh) -> SweepPlan:
    """The `SweepPlan` of a closed convex mesh, cached per Mesh object (do not mutate it after).

    Raises InputError unless the mesh is closed and oriented (each directed edge once, with its
    twin), of genus 0, without zero-area faces, convex at every edge (checked exactly), and its
    planar facets are strictly convex polygons.
    """
    cached = _PLANS.get(cutter_mesh)
    if cached is not None and cached[0] is cutter_mesh.vertices and cached[1] is cutter_mesh.faces:
        return cached[2]
    plan = _build_plan(cutter_mesh)
    _PLANS[cutter_mesh] = (cutter_mesh.vertices, cutter_mesh.faces, plan)
    return plan


def sweep(cutter_mesh: Mesh, p0, p1) -> Mesh | None:
    """The solid swept by the convex `cutter_mesh` translated along p0 -> p1 (None if p0 == p1).

    cutter_mesh : closed convex Mesh, tool tip at the origin (see `millsim.milling.cutter`)
    p0, p1      : (3,) float-like, the two placements of the tool tip
    Returns a closed, outward-oriented, convex Mesh without zero-area triangles whose vertices
    are cutter vertices + p0 or + p1 (see the module notes on exactness).
    """
    return prepare(cutter_mesh).sweep(p0, p1)


def _exact_difference(p0: np.ndarray, p1: np.ndarray) -> list:
    """p1 - p0 exactly, as 3 Python ints times a common positive power-of-two scale."""
    ratios = [x.as_integer_ratio() for x in p0.tolist() + p1.tolist()]
    denominator = max(den for _, den in ratios)  # all powers of two: the max is their lcm
    scaled = [num * (denominator // den) for num, den in ratios]
    return [scaled[3 + i] - scaled[i] for i in range(3)]


def _point(p, name: str) -> np.ndarray:
    try:
        p = np.asarray(p, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be 3 numbers, got {p!r}") from exc
    if p.shape != (3,) or not all(math.isfinite(x) for x in p.tolist()):
        raise InputError(f"{name} must be 3 finite numbers, got {p.tolist()}")
    return p + 0.0  # fold -0.0, own copy


# ---------------------------------------------------------------------------------------- build
def _exact_integer_coordinates(vertices: np.ndarray) -> np.ndarray:
    """(n, 3) vertices times their smallest common power of two that makes them all integers:
    int64 when every coordinate is below 2**30 in magnitude (then edge vectors stay below 2**31
    and normals below 2**63), else an object array of Python ints."""
    scale = 1.0
    while scale < 2.0 ** 64:  # grid meshes finish here, in about GRID_BITS steps
        scaled = vertices * scale  # exact: scaling by a power of two
        if np.array_equal(scaled, np.floor(scaled)):
            if scaled.size == 0 or np.abs(scaled).max() < 2.0 ** 30:
                return scaled.astype(np.int64)
            break
        scale *= 2.0
    ratios = [[x.as_integer_ratio() for x in row] for row in vertices.tolist()]
    denominator = max((den for row in ratios for _, den in row), default=1)  # powers of two
    return np.array([[num * (denominator // den) for num, den in row] for row in ratios],
                    dtype=object).reshape(-1, 3)


def _exact_signs_of_dots(normals, vectors) -> np.ndarray:
    """(k,) int8 exact sign of normals[i] · vectors[i] for integer (k, 3) arrays.

    int64 inputs (|normal| < 2**63, |vector| < 2**31) go through a float filter — the same bound
    as the sweep's `_face_signs`, with vectors exact in float — and Python ints only for the
    few it leaves undecided; object arrays are computed exactly.
    """
    if normals.dtype == object or vectors.dtype == object:
        dots = (normals.astype(object) * vectors.astype(object)).sum(axis=1)
        return np.array([(x > 0) - (x < 0) for x in dots], dtype=np.int8)
    terms = normals.astype(np.float64) * vectors.astype(np.float64)
    dot = terms.sum(axis=1)
    bound = _SIGN_FILTER_RELATIVE * np.abs(terms).sum(axis=1)
    signs = np.sign(dot).astype(np.int8)
    exact_zero = np.all((normals == 0) | (vectors == 0), axis=1)
    signs[exact_zero] = 0
    unsure = np.flatnonzero(~exact_zero & (np.abs(dot) <= bound))
    for i in unsure.tolist():
        x = sum(int(n) * int(v) for n, v in zip(normals[i].tolist(), vectors[i].tolist()))
        signs[i] = (x > 0) - (x < 0)
    return signs


def _build_plan(mesh: Mesh) -> SweepPlan:
    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    n, m = len(vertices), len(faces)
    if m < 4:
        raise InputError(f"cutter mesh must be a closed solid, got {m} faces")
    if not np.all(np.isfinite(vertices)):
        raise InputError("cutter mesh has non-finite vertices")
    if faces.min() < 0 or faces.max() >= n:
        raise InputError("cutter mesh faces index missing vertices")

    # half-edge h = 3 f + k runs faces[f, k] -> faces[f, (k + 1) % 3]
    tails = faces.ravel()
    heads = np.roll(faces, -1, axis=1).ravel()
    keys = tails * n + heads
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    if np.any(sorted_keys[1:] == sorted_keys[:-1]) or np.any(tails == heads):
        raise InputError("cutter mesh is not a manifold: a directed edge occurs twice")
    twin_keys = heads * n + tails
    pos = np.searchsorted(sorted_keys, twin_keys)
    pos = np.minimum(pos, len(sorted_keys) - 1)
    if not np.array_equal(sorted_keys[pos], twin_keys):
        raise InputError("cutter mesh is not closed or not consistently oriented")
    twin = order[pos]  # half-edge index of the twin
    used = np.unique(faces)
    euler = len(used) - len(tails) // 2 + m
    if euler != 2:
        raise InputError(f"cutter mesh must be one closed genus-0 solid (Euler characteristic {euler})")

    # exact integer geometry
    xi = _exact_integer_coordinates(vertices)
    a, b, c = xi[faces[:, 0]], xi[faces[:, 1]], xi[faces[:, 2]]
    e1, e2 = b - a, c - a
    normals_int = np.stack([e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1],
                            e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
                            e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]], axis=1)
    if np.any(np.all(normals_int == 0, axis=1)):
        raise InputError("cutter mesh has a zero-area face")

    # convexity at every edge: the far vertex of the twin face is behind or on the face plane
    face_of = np.arange(3 * m) // 3
    twin_face = face_of[twin]
    far = faces.ravel()[3 * twin_face + (twin % 3 + 2) % 3]
    side = _exact_signs_of_dots(normals_int[face_of], xi[far] - a[face_of])
    if np.any(side > 0):
        raise InputError("cutter mesh is not convex")

    # planar facets: faces joined across coplanar edges (union-find with path halving)
    parent = np.arange(m)

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for h in np.flatnonzero(side == 0):
        ra, rb = root(face_of[h]), root(twin_face[h])
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = parent.copy()
    for i in np.flatnonzero(parent != np.arange(m)).tolist():
        roots[i] = root(i)
    group_face, face_group = np.unique(roots, return_inverse=True)
    face_group = face_group.astype(np.int64)

    # boundary loop of every group, CCW from outside, with the face across each boundary edge
    boundary = face_group[face_of] != face_group[twin_face]
    g_of_h = face_group[face_of]
    counts = np.bincount(g_of_h[boundary], minlength=len(group_face))
    group_ptr = np.zeros(len(group_face) + 1, dtype=np.int64)
    np.cumsum(counts, out=group_ptr[1:])
    group_verts = np.empty(group_ptr[-1], dtype=np.int64)
    group_nbrs = np.empty(group_ptr[-1], dtype=np.int64)
    sizes = np.bincount(face_group, minlength=len(group_face))
    single = sizes[face_group] == 1
    # one-triangle groups: the triangle itself, in face order
    fs = np.flatnonzero(single)
    base = group_ptr[face_group[fs]]
    for k in range(3):
        group_verts[base + k] = faces[fs, k]
        group_nbrs[base + k] = twin_face[3 * fs + k]
    for g in np.flatnonzero(sizes > 1):
        hs = np.flatnonzero(boundary & (g_of_h == g))
        nxt = {int(tails[h]): h for h in hs}
        if len(nxt) != len(hs):
            raise InputError("a planar facet of the cutter mesh is not a disk")
        h = hs[0]
        loop = []
        for _ in range(len(hs)):
            loop.append(h)
            h = nxt.get(int(heads[h]))
            if h is None:
                break
        if len(loop) != len(hs) or h != hs[0]:
            raise InputError("a planar facet of the cutter mesh is not a disk")
        loop = np.array(loop)
        group_verts[group_ptr[g]:group_ptr[g + 1]] = tails[loop]
        group_nbrs[group_ptr[g]:group_ptr[g + 1]] = twin_face[loop]
        # strictly convex polygon: every corner turns towards the outward normal (Python ints)
        q = xi[tails[loop]].astype(object)
        u = q - np.roll(q, 1, axis=0)
        w = np.roll(q, -1, axis=0) - q
        nx, ny, nz = (int(x) for x in normals_int[group_face[g]])
        turn = ((u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1]) * nx
                + (u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2]) * ny
                + (u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]) * nz)
        if not all(t > 0 for t in turn):
            raise InputError("a planar facet of the cutter mesh is not a strictly convex polygon")

    left = face_of
    keep = (tails < heads) & boundary
    edges = np.stack([tails[keep], heads[keep], left[keep], twin_face[keep]], axis=1).astype(np.int64)
    normals_exact = [tuple(int(x) for x in row) for row in normals_int.tolist()]
    normals = normals_int.astype(np.float64)  # correctly rounded
    return SweepPlan(
        vertices=vertices.copy(), faces=faces.copy(), normals=normals, normals_exact=normals_exact,
        edges=np.ascontiguousarray(edges), face_group=face_group,
        group_face=group_face.astype(np.int64), group_ptr=group_ptr, group_verts=group_verts,
        group_nbrs=group_nbrs, max_polygon=int(counts.max()) + 2)


# ---------------------------------------------------------------------------------------- kernels
@njit
def _face_signs(normals, d, out):
    """out[f] = sign(normals[f] · d) where the filter certifies it, else _AMBIGUOUS.

    normals : (m, 3) float64;  d : (3,) float64 = fl(p1 - p0);  out : (m,) int8
    Returns the number of ambiguous faces. A term is exactly zero when a factor is exactly
    zero (fl(p1_i - p0_i) == 0 iff p1_i == p0_i; a rounded integer is zero iff it is zero).
    """
    ambiguous = 0
    d0, d1, d2 = d[0], d[1], d[2]
    for f in range(normals.shape[0]):
        n0, n1, n2 = normals[f, 0], normals[f, 1], normals[f, 2]
        if (n0 == 0.0 or d0 == 0.0) and (n1 == 0.0 or d1 == 0.0) and (n2 == 0.0 or d2 == 0.0):
            out[f] = 0
            continue
        t0, t1, t2 = n0 * d0, n1 * d1, n2 * d2
        s = t0 + t1 + t2
        bound = _SIGN_FILTER_RELATIVE * (abs(t0) + abs(t1) + abs(t2)) + _SIGN_FILTER_ABSOLUTE
        if s > bound:
            out[f] = 1
        elif s < -bound:
            out[f] = -1
        else:
            out[f] = _AMBIGUOUS
            ambiguous += 1
    return ambiguous


@njit
def _sweep_kernel(normals, cv, p0, p1, faces, edges, group_face, group_ptr, group_verts, group_nbrs, max_polygon):
    """(whether a face's sign is ambiguous, then `_assemble`'s vertices and faces from the signs
    `_face_signs` certifies, or empty arrays when one is not)."""
    d = np.empty(3)
    for k in range(3):
        d[k] = p1[k] - p0[k]
    signs = np.empty(faces.shape[0], dtype=np.int8)
    if _face_signs(normals, d, signs):
        return True, np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    vertices, out = _assemble(cv, p0, p1, faces, signs, edges, group_face, group_ptr, group_verts, group_nbrs,
                              max_polygon)
    return False, vertices, out


@njit
def _assemble(cv, p0, p1, faces, signs, edges, group_face, group_ptr, group_verts, group_nbrs,
              max_polygon):
    """Faces of P ⊕ [p0, p1] from the exact face signs; see the module notes.

    cv (n, 3) float64 cutter vertices; p0, p1 (3,) float64; faces (m, 3) int64; signs (m,) int8
    in {-1, 0, 1}; edges (E, 4) int64; group arrays as in SweepPlan.
    Returns vertices (k, 3) float64, faces (t, 3) int64. Index i < n is vertex i at p0, n + i at p1
    before compaction.
    """
    n = cv.shape[0]
    m = faces.shape[0]
    capacity = m + 2 * edges.shape[0] + group_verts.shape[0] + 2 * group_face.shape[0]
    out = np.empty((capacity, 3), dtype=np.int64)
    t = 0
    for f in range(m):
        s = signs[f]
        if s != 0:
            shift = 0 if s < 0 else n
            out[t, 0] = faces[f, 0] + shift
            out[t, 1] = faces[f, 1] + shift
            out[t, 2] = faces[f, 2] + shift
            t += 1
    for e in range(edges.shape[0]):
        u, v = edges[e, 0], edges[e, 1]
        sl, sr = signs[edges[e, 2]], signs[edges[e, 3]]
        if sl < 0 and sr > 0:  # left at p0 holds u0->v0, right at p1 holds v1->u1
            out[t, 0], out[t, 1], out[t, 2] = v, u, u + n
            out[t + 1, 0], out[t + 1, 1], out[t + 1, 2] = v, u + n, v + n
            t += 2
        elif sl > 0 and sr < 0:  # left at p1 holds u1->v1, right at p0 holds v0->u0
            out[t, 0], out[t, 1], out[t, 2] = u, v, v + n
            out[t + 1, 0], out[t + 1, 1], out[t + 1, 2] = u, v + n, u + n
            t += 2
    polygon = np.empty(max_polygon, dtype=np.int64)
    for g in range(group_face.shape[0]):
        if signs[group_face[g]] != 0:
            continue
        start, count = group_ptr[g], group_ptr[g + 1] - group_ptr[g]
        w = 0
        for i in range(count):
            q = group_verts[start + i]
            before = signs[group_nbrs[start + (i + count - 1) % count]]  # edge q_{i-1} -> q_i
            after = signs[group_nbrs[start + i]]                          # edge q_i -> q_{i+1}
            # q + p0 is a vertex iff an incident boundary edge faces back, q + p1 iff one faces
            # front; walking CCW, the copy of the incoming edge comes first.
            if before < 0:
                polygon[w] = q
                w += 1
                if after > 0:
                    polygon[w] = q + n
                    w += 1
            elif before > 0:
                polygon[w] = q + n
                w += 1
                if after < 0:
                    polygon[w] = q
                    w += 1
            elif after < 0:
                polygon[w] = q
                w += 1
            elif after > 0:
                polygon[w] = q + n
                w += 1
        # strip triangulation of the strictly convex polygon: no zero-area triangle
        lo, hi = 0, w - 1
        from_low = True
        while hi - lo >= 2:
            if from_low:
                out[t, 0], out[t, 1], out[t, 2] = polygon[lo], polygon[lo + 1], polygon[hi]
                lo += 1
            else:
                out[t, 0], out[t, 1], out[t, 2] = polygon[lo], polygon[hi - 1], polygon[hi]
                hi -= 1
            from_low = not from_low
            t += 1
    # keep only the vertices in use, in index order
    remap = np.full(2 * n, -1, dtype=np.int64)
    for i in range(t):
        for k in range(3):
            remap[out[i, k]] = 0
    k_used = 0
    for i in range(2 * n):
        if remap[i] == 0:
            remap[i] = k_used
            k_used += 1
    vertices = np.empty((k_used, 3), dtype=np.float64)
    for i in range(2 * n):
        j = remap[i]
        if j >= 0:
            if i < n:
                for a in range(3):
                    vertices[j, a] = cv[i, a] + p0[a]
            else:
                for a in range(3):
                    vertices[j, a] = cv[i - n, a] + p1[a]
    result = np.empty((t, 3), dtype=np.int64)
    for i in range(t):
        for k in range(3):
            result[i, k] = remap[out[i, k]]
    return vertices, result
