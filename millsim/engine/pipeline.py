"""The Boolean of two closed meshes as a short list of named stages.

P = A (never perturbed), Q = B (perturbed: grown for union and difference, shrunk for
intersection; see geometry/predicates.py). Global vertex ids: A's vertices, then B's, then one
vertex per crossing; the two sides of the result share the crossing vertices, which welds them.

  1-2  candidates.mesh_pairs        common space, octree, face pairs with overlapping boxes
  3    crossings.find_crossings     edge-face crossings and face-pair segments
  4    retriangulate.subdivide      intersected faces split along the curves
  5    classify.classify            inside / outside labels by region growing
  6    assemble                     union / intersection / difference from the labelled parts
  7    cleanup.cleanup              degenerate elements the operation made
"""
import numpy as np

from millsim import arrays
from millsim.compile import warmup
from millsim.compile.jit import njit
from millsim.engine import candidates
from millsim.engine import classify as classify_stage
from millsim.engine import cleanup as cleanup_stage
from millsim.engine.classify import (
    _edge_end_labels,
    _label_kernel,
    _ray_labels,
    _uncrossed_edges,
    _uncrossed_kernel,
    _vertex_labels,
)
from millsim.engine.crossings import (
    DELTA,
    Crossings,
    _crossing_geometry,
    _crossing_keys,
    _pair_crossings,
    find_crossings,
)
from millsim.engine.retriangulate import (
    _side_groups,
    _subdivide_kernel,
    _triangulate_kernel,
    edge_sequences,
    piece_scales,
    subdivide,
    triangulate_pieces,
)
from millsim.engine.topology import EdgeKeys
from millsim.errors import BooleanError
from millsim.geometry.mesh import Mesh
from millsim.geometry.spatial import LEAF_SIZE, MAX_DEPTH

OPS = ("union", "intersection", "difference")
# sign of B's homothety: grow B for union and difference, shrink it for intersection
GROWTH = {"union": 1, "intersection": -1, "difference": 1}


#: Where a face of boolean_faces' result comes from.
WHOLE_A, WHOLE_B, MADE = 0, 1, 2


def perturbation_centre(vb: np.ndarray) -> np.ndarray:
    """An interior point of B for convex B (the vertex centroid), the homothety centre."""
    return np.ascontiguousarray(vb.mean(axis=0))


def perturbation_motion(va, vb, cr, centre, s):
    """First-order motion of every global vertex under the perturbation: A's vertices stay,
    B's move by s * (p - centre) per eps and by delta per tau, crossings as crossings.py says."""
    return _motion_rows(np.int64(len(va)), np.ascontiguousarray(vb, dtype=np.float64), cr.d_eps, cr.d_tau, centre,
                        np.float64(s), DELTA)


@njit(shared=True)
def _motion_rows(na, vb, cross_eps, cross_tau, centre, s, delta):
    """`perturbation_motion`'s rows: zero for A's na vertices, (p - centre) * s and delta for
    B's, the crossings' own after them."""
    nb = vb.shape[0]
    n = na + nb + cross_eps.shape[0]
    d_eps = np.zeros((n, 3))
    d_tau = np.zeros((n, 3))
    for i in range(nb):
        for k in range(3):
            d_eps[na + i, k] = (vb[i, k] - centre[k]) * s
            d_tau[na + i, k] = delta[k]
    for i in range(cross_eps.shape[0]):
        for k in range(3):
            d_eps[na + nb + i, k] = cross_eps[i, k]
            d_tau[na + nb + i, k] = cross_tau[i, k]
    return d_eps, d_tau


def boolean(a: Mesh, b: Mesh, op: str) -> Mesh:
    """Union, intersection or difference of two valid closed meshes (already validated).

    The faces the operation made are checked exactly (zero area, improper intersections with any
    face), and so are the pairs of faces kept whole from A and from B whose boxes meet: no
    crossing split them, so they do not cross in the perturbed configuration, but they touch
    where the solids do in the limit (a vertex of one on an edge of the other). When rounding the
    constructed points breaks the result, or the limit's contact is not a shared vertex or edge,
    the other sign of the perturbation, an equally valid rule with the same limit, is tried.
    When both fail, each result in turn has its improper contacts split (a vertex copy where a
    corner lies exactly inside an edge or face: cleanup.split_contacts) and is checked whole;
    if neither comes out valid, BooleanError.
    """
    if len(a.faces) == 0 or len(b.faces) == 0:
        return _with_empty(a, b, op)
    problems = []
    failed = []
    known = None
    for growth in (GROWTH[op], -GROWTH[op]):
        points, faces, origin, whole = boolean_faces(a.vertices, a.faces, b.vertices, b.faces, op,
                                                     growth=growth, whole_pairs=True)
        n_inputs = len(a.vertices) + len(b.vertices)
        # input ids survive compaction in order, below the number of distinct ones the result uses
        used = np.zeros(len(points), dtype=np.bool_)
        used[faces.reshape(-1)] = True
        first_new = int(np.count_nonzero(used[:n_inputs]))
        compacted = Mesh(points, faces).compact()
        result, source = cleanup_stage.cleanup_sources(compacted, first_new_vertex=first_new)
        if source is not None:  # the faces made: the pieces and what the cleanup's edits made
            fresh = np.flatnonzero((source < 0) | (origin[np.maximum(source, 0)] == MADE))
            row = np.full(len(faces), -1, dtype=np.int64)
            row[source[source >= 0]] = np.flatnonzero(source >= 0)
            whole = row[whole]
            whole = whole[(whole[:, 0] >= 0) & (whole[:, 1] >= 0)]
        else:  # pinches were split: tell the new faces and the whole ones by their corners
            if known is None:
                known = (np.sort(_corner_hashes(a.vertices[a.faces])),
                         np.sort(np.concatenate([_corner_hashes(b.vertices[b.faces]),
                                                 _corner_hashes(b.vertices[b.faces[:, ::-1]])])))
            hashes = _corner_hashes(result.vertices[result.faces]) if len(result.faces) else np.zeros(0, np.uint64)
            from_a = arrays.member(hashes, known[0], pool_sorted=True)
            from_b = arrays.member(hashes, known[1], pool_sorted=True)
            fresh = np.flatnonzero(~from_a & ~from_b)
            whole = (np.flatnonzero(from_a), np.flatnonzero(from_b))
        problem, bad = _new_face_problem(result, fresh)
        if problem is None:
            problem, bad = _contact_problem(result, whole)
        if problem is None:
            return result
        problems.append(f"with B {'grown' if growth > 0 else 'shrunk'}: {problem}")
        failed.append((result, bad))
    for result, bad in failed:
        repaired = cleanup_stage.split_contacts(result, bad) if len(bad) else None
        if repaired is not None and _new_face_problem(repaired, np.arange(len(repaired.faces)))[0] is None:
            return repaired
    raise BooleanError(f"{op}: the rounded result is not valid ({'; '.join(problems)})")


def _contact_problem(result: Mesh, whole):
    """Improper contacts between faces of `result` kept whole from A and from B: `whole` is the
    (p, 2) rows of the candidate pairs, or (A's rows, B's rows) to pair by their boxes.
    Returns (what is wrong or None, the (p, 2) improper pairs)."""
    from millsim.geometry.check import improper_flags, new_face_problems

    if isinstance(whole, tuple):
        _, bad = new_face_problems(result.vertices, result.faces, whole[1], others=whole[0])
        bad = bad[bad[:, 0] != bad[:, 1]]  # a face both inputs have, told by corners alone
    else:
        bad = whole[improper_flags(result, whole)] if len(whole) else whole
    if len(bad) == 0:
        return None, bad
    return f"{len(bad)} face pairs kept whole from A and B touch improperly ({bad[0, 0]}-{bad[0, 1]}, ...)", bad


def _new_face_problem(result: Mesh, fresh: np.ndarray):
    """Zero-area faces or self-intersections among the faces `fresh` of `result` (the faces the
    operation made; the others are input faces, valid among themselves): (what is wrong or None,
    the (p, 2) improper pairs)."""
    from millsim.geometry.check import new_face_problems

    if len(result.faces) == 0:
        return None, np.zeros((0, 2), dtype=np.int64)
    zero, bad = new_face_problems(result.vertices, result.faces, fresh)
    if zero == 0 and len(bad) == 0:
        return None, bad
    return f"{zero} zero-area faces, {len(bad)} self-intersecting face pairs among {len(fresh)} new faces", bad


def _corner_hashes(tris: np.ndarray) -> np.ndarray:
    """(m,) uint64 per triangle (m, 3, 3), the same for the three rotations of its corners, from
    the bits of its coordinates (a collision would only make a new face go unchecked)."""
    bits = np.ascontiguousarray(tris, dtype=np.float64).view(np.uint64).reshape(len(tris), 3, 3)
    corner = (bits[:, :, 0] * np.uint64(0x9E3779B97F4A7C15) ^ bits[:, :, 1] * np.uint64(0xC2B2AE3D27D4EB4F)
              ^ bits[:, :, 2] * np.uint64(0x165667B19E3779F9))
    # rotation-invariant but order-sensitive: each corner mixed with its successor
    succ = np.roll(corner, -1, axis=1)
    pair = corner * np.uint64(0xFF51AFD7ED558CCD) + (succ ^ (succ >> np.uint64(29)))
    return pair[:, 0] ^ pair[:, 1] ^ pair[:, 2]


def boolean_faces(va, fa, vb, fb, op, b_inside_a=None, growth=None, whole_pairs=False, centre=None):
    """The stages 1-6 on arrays; returns (points (N, 3), faces (k, 3), origin (k,) int8) before
    compaction and cleanup: origin WHOLE_A or WHOLE_B for an input face kept whole, MADE for a
    face the operation made (a piece of an intersected face). Global vertex ids: A's, then B's,
    then one per crossing.

    whole_pairs : also return, fourth, (p, 2) int64 rows of faces (a face of A kept whole, a face
    of B kept whole) whose boxes meet: the only pairs of faces from the two inputs that no
    crossing split and that may touch in the limit (solids in contact; see `boolean`).

    A may be an open patch of a larger closed mesh (the milling fast path) when every face of
    the larger mesh that B can meet is in the patch (every face whose box meets B, at least);
    then `b_inside_a(point)` must
    answer whether a point of B lies inside the larger mesh (used only when B has no crossing).
    growth (+1 / -1) overrides the operation's default perturbation of B (GROWTH).
    centre : perturbation_centre(vb) when the caller has it already.

    One kernel (`_faces_kernel`) runs the stages when none of them needs its Python path (a
    crossing order the floats do not settle, a face with a closed curve inside, a part no
    crossing labels, an error to explain); otherwise the stages run one by one from where the
    kernel stopped (`_faces_after_crossings`), with the same result.
    """
    s = GROWTH[op] if growth is None else growth
    if centre is None:
        centre = perturbation_centre(vb)
    c = np.ascontiguousarray
    va, fa, vb, fb = c(va, dtype=np.float64), c(fa, dtype=np.int64), c(vb, dtype=np.float64), c(fb, dtype=np.int64)
    keep_a = 1 if op == "intersection" else 0
    keep_b = 0 if op == "union" else 1
    if warmup.fused_ready(_faces_kernel):
        (stage, pairs, kind, edge, face, point, t, seg_fa, seg_fb, seg, d_eps, d_tau, t_err, points, faces, origin,
         face_in_a, face_in_b) = _faces_kernel(va, fa, vb, fb, centre, np.int64(s), LEAF_SIZE, MAX_DEPTH, DELTA,
                                               np.int8(keep_a), np.int8(keep_b), op == "difference")
    else:  # a cold start: the stages one by one while the warm-up process compiles the kernel
        stage, pairs = _FROM_CROSSINGS, candidates.mesh_pairs(va, fa, vb, fb, LEAF_SIZE, MAX_DEPTH)
    if stage != _DONE:
        ea = EdgeKeys(fa, len(va))
        eb = EdgeKeys(fb, len(vb))
        if stage == _FROM_CROSSINGS:
            cr = find_crossings(va, fa, ea, vb, fb, eb, pairs, centre, s)
        else:
            cr = Crossings(kind, edge, face, point, t, seg_fa, seg_fb, seg, d_eps, d_tau, t_err)
        points, faces, origin, face_in_a, face_in_b = _faces_after_crossings(va, fa, ea, vb, fb, eb, cr, centre, s,
                                                                             keep_a, keep_b, op, b_inside_a)
    if not whole_pairs:
        return points, faces, origin
    # the output row of each input face kept whole (-1: split or dropped): the output's whole
    # faces of each side, in input order
    row_a = np.full(len(fa), -1, dtype=np.int64)
    row_a[face_in_a == keep_a] = np.flatnonzero(origin == WHOLE_A)
    row_b = np.full(len(fb), -1, dtype=np.int64)
    row_b[face_in_b == keep_b] = np.flatnonzero(origin == WHOLE_B)
    rows = np.stack([row_a[pairs[:, 0]], row_b[pairs[:, 1]]], axis=1) if len(pairs) else np.zeros((0, 2), np.int64)
    return points, faces, origin, rows[(rows[:, 0] >= 0) & (rows[:, 1] >= 0)]


def _faces_after_crossings(va, fa, ea, vb, fb, eb, cr, centre, s, keep_a, keep_b, op, b_inside_a):
    """The stages 4-6 one by one (`boolean_faces`' Python path), from the crossings `cr`:
    (points, faces, origin, A's face labels, B's face labels)."""
    na, nbv = len(va), len(vb)
    cross_base = na + nbv
    points = np.concatenate([va, vb, cr.point])
    seq_a = edge_sequences(0, ea, va, fb, vb, cr, cross_base, centre, s)
    seq_b = edge_sequences(1, eb, vb, fa, va, cr, cross_base, centre, s)
    motion = perturbation_motion(va, vb, cr, centre, s)
    pieces_a = subdivide(0, va, fa, ea, 0, cr, cross_base, seq_a, points, motion)
    pieces_b = subdivide(1, vb, fb, eb, na, cr, cross_base, seq_b, points, motion)
    (new_a, owner_a), (new_b, owner_b), steiner = triangulate_pieces([pieces_a, pieces_b], points, motion[0])
    hit_a, hit_b = pieces_a.hit, pieces_b.hit
    if len(steiner):
        points = np.concatenate([points, steiner])
    lab_a = _vertex_labels(0, ea, va, fb, vb, cr, pieces_a.sequences, 0, centre, s)
    lab_b = _vertex_labels(1, eb, vb, fa, va, cr, pieces_b.sequences, na, centre, s)
    if b_inside_a is None:
        b_query = lambda vid: classify_stage.point_in_solid(points[vid], True, va, fa, centre, s)
    else:
        b_query = lambda vid: b_inside_a(points[vid])
    face_in_a, piece_in_a = classify_stage.label_parts(
        fa, 0, na, hit_a, _uncrossed_edges(fa, hit_a, ea, pieces_a.sequences[0], 0), lab_a, pieces_a,
        lambda vid: classify_stage.point_in_solid(points[vid], False, vb, fb, centre, s))
    face_in_b, piece_in_b = classify_stage.label_parts(
        fb + na, na, nbv, hit_b, _uncrossed_edges(fb, hit_b, eb, pieces_b.sequences[0], na), lab_b, pieces_b,
        b_query)
    c = np.ascontiguousarray
    faces, origin = _assemble(c(fa, dtype=np.int64), face_in_a, c(new_a, dtype=np.int64), c(piece_in_a, dtype=np.int8),
                              c(owner_a, dtype=np.int64), c(fb, dtype=np.int64), face_in_b, c(new_b, dtype=np.int64),
                              c(piece_in_b, dtype=np.int8), c(owner_b, dtype=np.int64),
                              np.int64(na), np.int8(keep_a), np.int8(keep_b), op == "difference")
    return points, faces, origin, face_in_a, face_in_b


#: `_faces_kernel`'s stages: all done; the crossings done, the rest for Python; nothing after
#: the candidate pairs done.
_DONE, _AFTER_CROSSINGS, _FROM_CROSSINGS = 0, 1, 2


@njit
def _faces_kernel(va, fa, vb, fb, centre, s, leaf_size, max_depth, delta, keep_a, keep_b, reverse_b):
    """`boolean_faces`' stages as one kernel, each the kernel its Python path calls, with the
    same arguments: (stage, the candidate pairs, the crossings (Crossings' fields in order),
    points, faces, origin, A's and B's face labels). stage _DONE: all are whole;
    _AFTER_CROSSINGS: a later stage needs its Python path, and only the pairs and crossings
    are; _FROM_CROSSINGS: so does the crossings' stage, and only the pairs are."""
    na, nbv = va.shape[0], vb.shape[0]
    n_a, n_b = np.int64(max(na, 1)), np.int64(max(nbv, 1))  # EdgeKeys(fa, na).n, EdgeKeys(fb, nbv).n
    no_rows = np.zeros((0, 3))
    no_faces = np.zeros((0, 3), dtype=np.int64)
    no_labels = np.zeros(0, dtype=np.int8)
    pairs = candidates.mesh_pairs(va, fa, vb, fb, leaf_size, max_depth)
    # stage 3 (find_crossings)
    out, _, _ = _pair_crossings(va, fa, vb, fb, pairs, centre, s)
    bad, hit, kind, edge, face, seg = _crossing_keys(out, pairs, fa, fb, n_a, n_b)
    seg_fa = np.empty(len(hit), dtype=np.int64)
    seg_fb = np.empty(len(hit), dtype=np.int64)
    if bad >= 0 or (len(kind) == 0 and len(hit) > 0):
        return (_FROM_CROSSINGS, pairs, kind, edge, face, no_rows, np.zeros(0), seg_fa, seg_fb, seg, no_rows, no_rows,
                np.zeros(0), no_rows, no_faces, no_labels, no_labels, no_labels)
    for i in range(len(hit)):
        seg_fa[i] = pairs[hit[i], 0]
        seg_fb[i] = pairs[hit[i], 1]
    point, t, t_err, d_eps, d_tau = _crossing_geometry(kind, edge, face, va, fa, vb, fb, n_a, n_b, centre,
                                                       np.float64(s))
    later = (_AFTER_CROSSINGS, pairs, kind, edge, face, point, t, seg_fa, seg_fb, seg, d_eps, d_tau, t_err, no_rows,
             no_faces, no_labels, no_labels, no_labels)
    # stages 4-6 (_faces_after_crossings)
    cross_base = np.int64(na + nbv)
    points = np.empty((na + nbv + len(point), 3))
    for i in range(na):
        for k in range(3):
            points[i, k] = va[i, k]
    for i in range(nbv):
        for k in range(3):
            points[na + i, k] = vb[i, k]
    for i in range(len(point)):
        for k in range(3):
            points[cross_base + i, k] = point[i, k]
    order_a, start_a, unsettled_a, keys_a = _side_groups(kind, np.int8(0), edge, t, t_err)
    order_b, start_b, unsettled_b, keys_b = _side_groups(kind, np.int8(1), edge, t, t_err)
    if len(unsettled_a) > 0 or len(unsettled_b) > 0:
        return later
    motion_eps, motion_tau = _motion_rows(np.int64(na), vb, d_eps, d_tau, centre, np.float64(s), delta)
    n_cross = np.int64(len(point))
    (hit_a, list_a, _, _, _, _, gid_a, _, rows_a, pieces_a, face_of_a, _, _, scales_a, P_a, DE_a, DT_a, curves_a,
     bad_a, loops_a) = _subdivide_kernel(seg_fa, fa, np.int64(0), n_a, seg, keys_a, start_a, order_a, cross_base,
                                         n_cross, points, motion_eps, motion_tau)
    if bad_a >= 0 or len(loops_a) > 0:
        return later
    (hit_b, list_b, _, _, _, _, gid_b, _, rows_b, pieces_b, face_of_b, _, _, scales_b, P_b, DE_b, DT_b, curves_b,
     bad_b, loops_b) = _subdivide_kernel(seg_fb, fb, np.int64(na), n_b, seg, keys_b, start_b, order_b, cross_base,
                                         n_cross, points, motion_eps, motion_tau)
    if bad_b >= 0 or len(loops_b) > 0:
        return later
    ids_a, seeds_a = np.zeros(0, dtype=np.int64), no_labels
    if len(keys_a) > 0:
        ids_a, seeds_a, clash = _edge_end_labels(keys_a, start_a, order_a, n_a, face, fb, vb, va, np.int64(3), centre,
                                                 s)
        if clash >= 0:
            return later
    ids_b, seeds_b = np.zeros(0, dtype=np.int64), no_labels
    if len(keys_b) > 0:
        ids_b, seeds_b, clash = _edge_end_labels(keys_b, start_b, order_b, n_b, face, fa, va, vb, np.int64(1), centre,
                                                 s)
        if clash >= 0:
            return later
        for i in range(len(ids_b)):
            ids_b[i] += na
    k_a, k_b = len(face_of_a), len(face_of_b)
    if k_a + k_b == 0:
        tris, owners, cut, steiner = no_faces, np.zeros(0, dtype=np.int64), 0, no_rows
    else:
        tris, owners, cut, steiner = _triangulate_kernel(
            P_a, DE_a, DT_a, gid_a, rows_a, pieces_a, piece_scales(scales_a), face_of_a,
            P_b, DE_b, DT_b, gid_b, rows_b, pieces_b, piece_scales(scales_b), face_of_b, points)
    owner_b = owners[cut:].copy()
    for i in range(len(owner_b)):
        owner_b[i] -= k_a
    fb_global = fb.copy()
    for i in range(fb.shape[0]):
        for k in range(3):
            fb_global[i, k] += na
    (clash, _, pending, face_in_a, root_a, lut_a, row_ids_a, span_a, status, _, _, _, piece_in_a) = _label_kernel(
        fa, np.int64(0), np.int64(na), hit_a, _uncrossed_kernel(fa, hit_a, n_a, keys_a, np.int64(0)), ids_a, seeds_a,
        gid_a, rows_a, pieces_a, face_of_a, np.int64(len(list_a)), curves_a)
    if clash != 0:
        return later
    if len(pending) > 0:
        # parts of A no crossing labels: their ray queries go against B, which is at hand
        status, piece_in_a = _ray_labels(pending, face_in_a, root_a, lut_a, fa, np.int64(0), np.int64(na), va, vb, fb,
                                         centre, s, row_ids_a, pieces_a, face_of_a, np.int64(len(list_a)), curves_a,
                                         span_a)
    if status > 0:
        return later
    (clash, _, pending, face_in_b, _, _, _, _, status, _, _, _, piece_in_b) = _label_kernel(
        fb_global, np.int64(na), np.int64(nbv), hit_b, _uncrossed_kernel(fb, hit_b, n_b, keys_b, np.int64(na)), ids_b,
        seeds_b, gid_b, rows_b, pieces_b, face_of_b, np.int64(len(list_b)), curves_b)
    if clash != 0 or len(pending) > 0 or status > 0:
        return later
    faces, origin = _assemble(fa, face_in_a, tris[:cut], piece_in_a, owners[:cut], fb, face_in_b, tris[cut:],
                              piece_in_b, owner_b, np.int64(na), keep_a, keep_b, reverse_b)
    if len(steiner) > 0:
        joined = np.empty((len(points) + len(steiner), 3))
        for i in range(len(points)):
            for k in range(3):
                joined[i, k] = points[i, k]
        for i in range(len(steiner)):
            for k in range(3):
                joined[len(points) + i, k] = steiner[i, k]
        points = joined
    return (_DONE, pairs, kind, edge, face, point, t, seg_fa, seg_fb, seg, d_eps, d_tau, t_err, points, faces, origin,
            face_in_a, face_in_b)


def _assemble_reference(fa, face_in_a, new_a, piece_in_a, owner_a, fb, face_in_b, new_b, piece_in_b, owner_b,
                        na, keep_a, keep_b, reverse_b):
    """_assemble in numpy (its reference)."""
    whole_a = face_in_a >= 0
    whole_b = face_in_b >= 0
    tris_a = np.concatenate([fa[whole_a], new_a])
    in_a = np.concatenate([face_in_a[whole_a], piece_in_a[owner_a]])
    origin_a = np.where(np.arange(len(tris_a)) >= np.count_nonzero(whole_a), MADE, WHOLE_A).astype(np.int8)
    tris_b = np.concatenate([fb[whole_b] + na, new_b])
    in_b = np.concatenate([face_in_b[whole_b], piece_in_b[owner_b]])
    origin_b = np.where(np.arange(len(tris_b)) >= np.count_nonzero(whole_b), MADE, WHOLE_B).astype(np.int8)
    b_part = tris_b[in_b == keep_b] if not reverse_b else tris_b[in_b == keep_b][:, ::-1]
    faces = np.concatenate([tris_a[in_a == keep_a], b_part]).astype(np.int64)
    return faces, np.concatenate([origin_a[in_a == keep_a], origin_b[in_b == keep_b]])


@njit(shared=True)
def _assemble(fa, face_in_a, new_a, piece_in_a, owner_a, fb, face_in_b, new_b, piece_in_b, owner_b,
              na, keep_a, keep_b, reverse_b):
    """Stage 6: the faces of the result in global ids, with their origin: A's faces labelled
    keep_a kept whole (in order), then A's new triangles whose piece is labelled keep_a, then
    the same for B with keep_b (B's ids offset by na; reversed for a difference)."""
    n = 0
    for f in range(len(face_in_a)):
        n += face_in_a[f] == keep_a
    for t in range(len(owner_a)):
        n += piece_in_a[owner_a[t]] == keep_a
    for f in range(len(face_in_b)):
        n += face_in_b[f] == keep_b
    for t in range(len(owner_b)):
        n += piece_in_b[owner_b[t]] == keep_b
    faces = np.empty((n, 3), dtype=np.int64)
    origin = np.empty(n, dtype=np.int8)
    r = 0
    for f in range(len(face_in_a)):
        if face_in_a[f] == keep_a:
            faces[r, 0], faces[r, 1], faces[r, 2] = fa[f, 0], fa[f, 1], fa[f, 2]
            origin[r] = WHOLE_A
            r += 1
    for t in range(len(owner_a)):
        if piece_in_a[owner_a[t]] == keep_a:
            faces[r, 0], faces[r, 1], faces[r, 2] = new_a[t, 0], new_a[t, 1], new_a[t, 2]
            origin[r] = MADE
            r += 1
    for f in range(len(face_in_b)):
        if face_in_b[f] == keep_b:
            a, b, c = fb[f, 0] + na, fb[f, 1] + na, fb[f, 2] + na
            if reverse_b:
                a, c = c, a
            faces[r, 0], faces[r, 1], faces[r, 2] = a, b, c
            origin[r] = WHOLE_B
            r += 1
    for t in range(len(owner_b)):
        if piece_in_b[owner_b[t]] == keep_b:
            a, b, c = new_b[t, 0], new_b[t, 1], new_b[t, 2]
            if reverse_b:
                a, c = c, a
            faces[r, 0], faces[r, 1], faces[r, 2] = a, b, c
            origin[r] = MADE
            r += 1
    return faces, origin


def _with_empty(a, b, op):
    if op == "union":
        return concatenate([m for m in (a, b) if len(m.faces)])
    if op == "intersection":
        return Mesh.empty()
    return a.copy()


def concatenate(meshes) -> Mesh:
    if not meshes:
        return Mesh.empty()
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])
    return Mesh(np.concatenate([m.vertices for m in meshes]),
                np.concatenate([m.faces + o for m, o in zip(meshes, offsets)])).compact()
