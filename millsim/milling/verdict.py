"""A cut's options and their verdicts: the fused kernel that runs the Boolean stages on a patch
(`_cut_options`), and the exact tests that decide whether a cut patch may replace the old one
(its boundary kept, no crossing among its new faces or with the faces outside, its fins
counted): `_verdict` in one kernel, `_verdict_reference` as the Python steps it fuses."""
from __future__ import annotations

import dataclasses

import numpy as np

from millsim import arrays
from millsim.compile.jit import inner, leaf, njit
from millsim.engine import cleanup as cleanup_stage
from millsim.engine import simplify as simplify_stage
from millsim.engine.cleanup import (
    cleanup_room,
    cleanup_with_room,
    frozen_mask_of,
    slack_kernel,
    surviving_rows,
)
from millsim.engine.cleanup_kernels import CLEANED, NOTHING_TO_DO
from millsim.engine.pipeline import MADE, WHOLE_A, WHOLE_B
from millsim.engine.topology import outgoing_half_edges
from millsim.geometry.check import new_face_counts, new_face_problems
from millsim.geometry.mesh import Mesh
from millsim.milling.patch import _half_edge_ends, _open_keys, _Patch

FIN_COSINE = 1.0 - 1e-12  # back-to-back faces: dihedral angle below about 1.4e-6 rad


@dataclasses.dataclass(frozen=True)
class _Option:
    """A cut patch on offer: `mesh` in the patch's local ids, `fresh` the faces new to the
    workpiece, `alike` those valid among themselves (the sweep's faces kept whole) or None,
    `fans` the faces growth control made or None, `shift` the sweep's move (NUDGES)."""

    mesh: Mesh
    fresh: np.ndarray
    alike: np.ndarray | None
    fans: np.ndarray | None
    shift: object


_NO_POINTS = np.zeros((0, 3))
_NO_FACES = np.zeros((0, 3), dtype=np.int64)
_NO_FLAGS = np.zeros(0, dtype=np.bool_)


def _verdict(patch: _Patch, option: _Option, outside):
    """(why `option` is not a valid replacement of the patch or None, its fin count); `outside`
    holds the faces outside the patch that growth control's fans may meet
    (`Workpiece._outside_faces`). One kernel decides; only a failure is explained, by
    `_verdict_reference`."""
    if len(option.mesh.faces) == 0:
        return _verdict_reference(patch, option, outside)
    passed, fins = _verdict_counts(patch, option, outside)
    if not passed:
        return _verdict_reference(patch, option, outside)
    return None, fins


def _verdict_reference(patch: _Patch, option: _Option, outside):
    """`_verdict` as the Python steps it fuses, with the reasons spelled out."""
    problem = _patch_problem(option.mesh, patch.boundary, len(patch.va), option.fresh, option.alike)
    if problem is None and outside is not None:
        problem = _outside_problem(*outside)
    if problem is not None:
        return problem, 0
    return None, _fin_count(option.mesh, option.fresh)


def _verdict_counts(patch: _Patch, option: _Option, outside):
    """(whether the non-empty cut patch passes every check of `_verdict_reference`, its fin
    count when it does), from `_verdict_kernel`."""
    status, fins = _verdict_kernel(*_verdict_arguments(patch, option, outside))
    return status == 0, int(fins)


def _verdict_arguments(patch: _Patch, option: _Option, outside) -> tuple:
    """`_verdict_kernel`'s arguments for the cut patch `option` (`_verdict_counts`)."""
    mesh = option.mesh
    ov, of, k = outside if outside is not None else (_NO_POINTS, _NO_FACES, 0)
    alike = _NO_FLAGS if option.alike is None else np.ascontiguousarray(option.alike, dtype=np.bool_)
    c = np.ascontiguousarray
    return (c(mesh.vertices, dtype=np.float64), c(mesh.faces, dtype=np.int64), patch.boundary,
            np.int64(max(len(patch.va), 1)), np.int64(len(patch.va)), c(option.fresh, dtype=np.int64), alike, ov, of,
            np.int64(k), FIN_COSINE)


@njit
def _verdict_kernel(V, F, boundary, n_patch, n_local, fresh, alike, OV, OF, k, fin_cosine):
    """`_verdict_reference` as one kernel on a non-empty cut patch (V, F): (0 when the patch
    passes every check, else 1, its fin count)."""
    n = max(n_local, np.int64(F.max()) + 1)
    start, slot = outgoing_half_edges(F, n)  # shared by the edge and the fin tests
    ends = _half_edge_ends(F, slot)
    if _patch_edges_of(F, n, boundary, n_patch, start, ends) != 0:
        return 1, 0
    # empty arrays made here, not the module's: numba freezes a global array as a read-only
    # constant, and new_face_counts (the whole exact check) would be compiled once more for it
    zero, bad = new_face_counts(V, F, fresh, np.zeros(0, dtype=np.int64), alike)
    if zero != 0 or bad != 0:
        return 1, 0
    if k > 0:
        zero, bad = new_face_counts(OV, OF, np.arange(k), np.arange(k, OF.shape[0]), np.zeros(0, dtype=np.bool_))
        if bad != 0:
            return 1, 0
    return 0, _fins_of(V, F, fresh, fin_cosine, start, slot, ends) if len(fresh) else 0


def _outside_problem(V, F, k):
    """Do the first k faces of (V, F), growth control's fans, cross any of the others, the
    workpiece's faces outside the patch (`Workpiece._outside_faces`)? The fans were tested
    against the patch and each other already: here only against the outside."""
    zero, bad = new_face_problems(V, F, np.arange(k), others=np.arange(k, len(F)))
    if len(bad) == 0:
        return None
    return f"growth control crosses {len(bad)} faces outside the patch"


@njit
def _cut_options(points, faces, origin, first_new, frozen, tol):
    """`Workpiece._options`' steps after the Boolean of an unmoved sweep in one kernel, each the
    kernel its Python path calls: the cleanup (`cleanup_stage.cleanup_sources` with the patch's
    frozen vertices), the rows new to the workpiece (`_made_rows`) and growth control
    (`Workpiece._simplified`, `_simplified_rows`) when tol > 0. Returns (0, the cleaned faces,
    their rows new to the workpiece, which are the sweep's kept whole, whether growth control
    removed anything, its faces, their fresh, alike and fans rows), or (1, ...) with nothing
    else set when the cleanup needs its Python path (faces it could not clean, which may be
    pinches to split, or a face repeating a corner)."""
    n = points.shape[0]
    no_rows = np.zeros(0, dtype=np.int64)
    no_flags = np.zeros(0, dtype=np.bool_)
    status, out, n_left = cleanup_with_room(points, faces, first_new, frozen_mask_of(frozen, np.int64(n)),
                                            slack_kernel(points), np.int64(cleanup_stage.MAX_ROUNDS),
                                            cleanup_room(faces))
    if status == NOTHING_TO_DO:
        cleaned, source = faces, np.arange(len(faces))
    elif status == CLEANED and n_left == 0:
        cleaned, source = out, surviving_rows(faces, out)
    else:
        return 1, faces, no_rows, no_flags, False, faces, no_rows, no_flags, no_rows
    made, whole_b = _made_rows(source, origin)
    if tol > 0 and len(made) > 0:
        candidates, mask = _candidates_and_mask(cleaned, made, frozen, np.int64(n))
        simple = simplify_stage._simplify_kernel(points, cleaned, candidates, mask.copy(), tol)
        if len(simple) != len(cleaned):
            fresh, alike, fans = _simplified_rows(surviving_rows(cleaned, simple), made, whole_b,
                                                  np.int64(len(cleaned)))
            return 0, cleaned, made, whole_b, True, simple, fresh, alike, fans
    return 0, cleaned, made, whole_b, False, cleaned, no_rows, no_flags, no_rows


@njit(shared=True)
def _made_rows(source, origin):
    """The cleaned cut patch's faces new to the workpiece (all but the patch's faces kept whole:
    source -1 is a face the cleanup made) and which are the sweep's kept whole, from each
    face's source row and the rows' origins (engine.WHOLE_A / WHOLE_B / MADE)."""
    made = np.empty(len(source), dtype=np.int64)
    whole_b = np.zeros(len(source), dtype=np.bool_)
    n = 0
    for r in range(len(source)):
        came = MADE if source[r] < 0 else origin[source[r]]
        if came != WHOLE_A:
            made[n] = r
            n += 1
        whole_b[r] = came == WHOLE_B
    return made[:n].copy(), whole_b


@njit(shared=True)
def _simplified_rows(kept, made, tool_faces, n_before):
    """Growth control's result as `_Option` rows, from each face's row before it (`kept`, -1
    for a face it made): (the faces new to the workpiece: made by it or from a new face; those
    that are the sweep's kept whole, when `tool_faces` (n_before,) is given, else empty; the
    faces it made)."""
    is_made = np.zeros(n_before, dtype=np.bool_)
    for f in made:
        is_made[f] = True
    fresh = np.empty(len(kept), dtype=np.int64)
    fans = np.empty(len(kept), dtype=np.int64)
    alike = np.zeros(len(kept) if len(tool_faces) > 0 else 0, dtype=np.bool_)
    n_fresh = 0
    n_fans = 0
    for r in range(len(kept)):
        k = kept[r]
        if k < 0:
            fans[n_fans] = r
            n_fans += 1
        if k < 0 or is_made[k]:
            fresh[n_fresh] = r
            n_fresh += 1
        if len(tool_faces) > 0:
            alike[r] = k >= 0 and tool_faces[k]
    return fresh[:n_fresh].copy(), alike, fans[:n_fans].copy()


@njit(shared=True)
def _candidates_and_mask(faces, fresh, frozen, n):
    """Growth control's inputs: the distinct corners of the faces `fresh` (ascending, `_corners`)
    and the mask of the `frozen` vertices, (n,) bool."""
    mask = np.zeros(n, dtype=np.bool_)
    for v in frozen:
        mask[v] = True
    return _corners(faces, fresh, n), mask


@njit
def _corners(faces, rows, n):
    """The distinct corners of faces[rows] (ids below n), ascending: a mark per id."""
    seen = np.zeros(n, dtype=np.bool_)
    for r in range(len(rows)):
        for c in range(3):
            seen[faces[rows[r], c]] = True
    return np.flatnonzero(seen)


def _open_half_edges(faces: np.ndarray, n: int) -> np.ndarray:
    """Sorted keys of the directed edges of a patch whose twin is not in the patch."""
    start = faces.reshape(-1)
    end = np.roll(faces, -1, axis=1).reshape(-1)
    key = start * np.int64(n) + end
    twin = end * np.int64(n) + start
    return np.sort(key[~arrays.member(twin, key)])


def _patch_problem(mesh: Mesh, boundary: np.ndarray, n_patch: int, fresh: np.ndarray, alike=None):
    """Why the cut patch is not a valid replacement, or None: it must keep the patch's open
    boundary exactly, repeat no directed edge, and the faces the cut made must have no zero
    area and cross no face of the patch (checked exactly). Faces the cut kept as they were were
    valid before and are not re-tested against each other."""
    faces = mesh.faces
    if len(faces) == 0:
        return None if len(boundary) == 0 else "the cut left the patch boundary open"
    status = _patch_edges(faces, np.int64(max(int(faces.max()) + 1, n_patch)), boundary, np.int64(max(n_patch, 1)))
    if status == 1:
        return "a directed edge repeats"
    if status == 2:
        return "the patch boundary changed"
    zero, bad = new_face_problems(mesh.vertices, faces, fresh, alike=alike)
    if zero == 0 and len(bad) == 0:
        return None
    shown = ", ".join(f"{a}-{b}" for a, b in bad[:3]) + (", ..." if len(bad) > 3 else "")
    return (f"{zero} zero-area faces and {len(bad)} self-intersecting face pairs among the "
            f"{len(fresh)} faces the cut made" + (f" ({shown})" if len(bad) else ""))


@njit
def _patch_edges(faces, n, boundary, n_patch):
    """0 when no directed edge of the cut patch repeats and its open directed edges are the
    patch's `boundary` (keys u * n_patch + v, ascending) exactly; 1 when an edge repeats; 2 when
    the boundary changed. `_patch_edges_reference` is the numpy version."""
    start, slot = outgoing_half_edges(faces, n)
    return _patch_edges_of(faces, n, boundary, n_patch, start, _half_edge_ends(faces, slot))


@inner(shared=True)
def _patch_edges_of(faces, n, boundary, n_patch, start, ends):
    """_patch_edges given the patch's outgoing half-edges (`outgoing_half_edges(faces, n)`)
    and their ends (`_half_edge_ends`)."""
    last = np.full(n, -1, dtype=np.int64)  # the last vertex with a half-edge to each vertex
    for u in range(n):
        for j in range(start[u], start[u + 1]):
            if last[ends[j]] == u:  # the same directed edge again
                return 1
            last[ends[j]] = u
    open_keys = _open_keys(n, start, ends, np.zeros(n, dtype=np.bool_))
    if len(open_keys) != len(boundary):
        return 2
    for i in range(len(open_keys)):
        if open_keys[i] != (boundary[i] // n_patch) * n + boundary[i] % n_patch:
            return 2
    return 0


def _patch_edges_reference(faces, n, boundary, n_patch):
    """_patch_edges in numpy."""
    start = faces.reshape(-1)
    end = np.roll(faces, -1, axis=1).reshape(-1)
    if len(arrays.unique(start * np.int64(n) + end)) != len(start):
        return 1
    old = (boundary // n_patch) * np.int64(n) + boundary % n_patch
    return 0 if np.array_equal(_open_half_edges(faces, n), np.sort(old)) else 2


def _fin_count(mesh: Mesh, fresh: np.ndarray) -> int:
    """Edges of the faces a cut made whose two faces lie back to back (unit normals opposite to
    within FIN_COSINE): the two sides of an infinitesimal skin or slit. A milled surface has no
    such dihedral angle (a fraction of a microradian) otherwise."""
    if len(mesh.faces) == 0 or len(fresh) == 0:
        return 0
    return int(_fins(mesh.vertices, mesh.faces, np.ascontiguousarray(fresh, dtype=np.int64), FIN_COSINE))


@leaf
def _unit_normal(V, F, f, out):
    a, b, c = F[f, 0], F[f, 1], F[f, 2]
    ux, uy, uz = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
    wx, wy, wz = V[c, 0] - V[a, 0], V[c, 1] - V[a, 1], V[c, 2] - V[a, 2]
    out[0] = uy * wz - uz * wy
    out[1] = uz * wx - ux * wz
    out[2] = ux * wy - uy * wx
    length = np.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    if length > 0.0:
        out[0] /= length
        out[1] /= length
        out[2] /= length


@njit
def _fins(V, F, fresh, fin_cosine):
    """_fin_count's kernel: the edges of the fresh faces whose twin's face has the opposite unit
    normal (cosine below -fin_cosine). Twins are found among the half-edges leaving the edge's
    end vertex."""
    start, slot = outgoing_half_edges(F, V.shape[0])
    return _fins_of(V, F, fresh, fin_cosine, start, slot, _half_edge_ends(F, slot))


@inner(shared=True)
def _fins_of(V, F, fresh, fin_cosine, start, slot, ends):
    """_fins given the outgoing half-edges of F (over any vertex count above F's ids) and their
    ends (`_half_edge_ends`)."""
    p = np.empty(3)
    q = np.empty(3)
    count = 0
    for r in range(len(fresh)):
        f = fresh[r]
        _unit_normal(V, F, f, p)
        for k in range(3):
            u = F[f, k]
            v = F[f, (k + 1) % 3]
            for j in range(start[v], start[v + 1]):
                if ends[j] == u:
                    _unit_normal(V, F, slot[j] // 3, q)
                    if p[0] * q[0] + p[1] * q[1] + p[2] * q[2] < -fin_cosine:
                        count += 1
                    break
    return count
