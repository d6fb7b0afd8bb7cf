"""The Boolean engine's numba kernels against slow, obviously correct references."""
import numpy as np
import pytest
import trimesh

import naive
from millsim.engine import candidates
from millsim.engine.classify import point_in_solid
from millsim.engine.cleanup import zero_area_mask
from millsim.engine.crossings import _pair_crossings
from millsim.engine.topology import half_edge_status, vertex_components, vertex_faces
from millsim.geometry.mesh import Mesh

rng = np.random.default_rng(11)


def sphere(n=2, shift=(0, 0, 0)):
    return Mesh.from_trimesh(trimesh.creation.icosphere(n, 1.0)).transformed(translation=shift)


def test_face_boxes_match_numpy():
    m = sphere(3)
    lo, hi = candidates.face_boxes(m.vertices, m.faces)
    t = m.vertices[m.faces]
    assert np.array_equal(lo, t.min(axis=1)) and np.array_equal(hi, t.max(axis=1))


@pytest.mark.parametrize("shift", [(0.3, 0.2, 0.1), (2.5, 0, 0)])
def test_mesh_pairs_are_the_candidate_pairs_of_the_face_boxes(shift):
    """candidates.mesh_pairs (boxes, common space and octree in one kernel) = candidate_pairs."""
    a, b = sphere(2), sphere(2, shift)
    lo_a, hi_a = candidates.face_boxes(a.vertices, a.faces)
    lo_b, hi_b = candidates.face_boxes(b.vertices, b.faces)
    want = candidates.candidate_pairs(lo_a, hi_a, lo_b, hi_b)
    got = candidates.mesh_pairs(a.vertices, a.faces, b.vertices, b.faces, candidates.LEAF_SIZE, candidates.MAX_DEPTH)
    assert np.array_equal(got, want) and (len(got) > 0) == (shift[0] < 2)


@pytest.mark.parametrize("shift", [(0.3, 0.2, 0.1), (1.9, 0, 0), (0, 0, 0)])
def test_octree_pairs_match_brute_force(shift):
    a, b = sphere(2), sphere(2, shift)
    lo_a, hi_a = candidates.face_boxes(a.vertices, a.faces)
    lo_b, hi_b = candidates.face_boxes(b.vertices, b.faces)
    got = candidates.candidate_pairs(lo_a, hi_a, lo_b, hi_b, leaf_size=8)
    overlap = (np.all(lo_a[:, None, :] <= hi_b[None, :, :], axis=2)
               & np.all(hi_a[:, None, :] >= lo_b[None, :, :], axis=2))
    want = np.argwhere(overlap)
    assert len(got) == len(np.unique(got, axis=0)), "a pair is reported twice"
    assert np.array_equal(np.unique(got, axis=0), want)


def test_flat_common_box_gives_each_pair_once():
    a, b = Mesh.box([0, 0, -1], [2, 2, 0]), Mesh.box([0.5, 0.5, 0], [1, 1, 1])
    lo_a, hi_a = candidates.face_boxes(a.vertices, a.faces)
    lo_b, hi_b = candidates.face_boxes(b.vertices, b.faces)
    got = candidates.candidate_pairs(lo_a, hi_a, lo_b, hi_b, leaf_size=1)
    assert len(got) == len(np.unique(got, axis=0))


def _half_edge_reference(faces):
    count = {}
    for f in faces:
        for k in range(3):
            e = (int(f[k]), int(f[(k + 1) % 3]))
            count[e] = count.get(e, 0) + 1
    if any(c > 1 for c in count.values()):
        return 1
    if any((b, a) not in count for a, b in count):
        return 2
    return 0


def test_half_edge_status_matches_reference():
    m = sphere(2)
    cases = [m.faces, m.faces[1:], np.concatenate([m.faces, m.faces[:1]]),
             np.concatenate([m.faces[:5], m.faces[5:6, ::-1], m.faces[6:]])]
    for faces in cases:
        assert half_edge_status(np.ascontiguousarray(faces), len(m.vertices))[0] == _half_edge_reference(faces)


def test_vertex_faces_and_components_match_reference():
    a, b = sphere(1), sphere(1, (5, 0, 0))
    faces = np.concatenate([a.faces, b.faces + len(a.vertices)])
    n = len(a.vertices) + len(b.vertices)
    start, items = vertex_faces(faces, n)
    for v in range(n):
        assert sorted(items[start[v]:start[v + 1]]) == [f for f in range(len(faces)) if v in faces[f]]
    root = vertex_components(faces, n, np.ones(len(faces), dtype=np.bool_))
    assert len(np.unique(root)) == 2
    assert len(np.unique(root[:len(a.vertices)])) == 1


def test_zero_area_mask_matches_fractions():
    pts = rng.integers(-2, 3, size=(40, 3)).astype(float)
    faces = rng.integers(0, 40, size=(300, 3))
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    got = zero_area_mask(pts, faces)
    for f, flag in zip(faces, got):
        a, b, c = pts[f]
        collinear = all(naive.orient2d(a[list(ax)], b[list(ax)], c[list(ax)]) == 0
                        for ax in ((0, 1), (1, 2), (2, 0)))
        assert flag == collinear


def test_pair_crossings_match_fraction_segment_tests():
    """Generic random triangle pairs: 0 or 2 crossings, exactly where the Fraction test says."""
    for _ in range(300):
        va = rng.normal(size=(3, 3))
        vb = rng.normal(size=(3, 3))
        fa = np.array([[0, 1, 2]])
        fb = np.array([[0, 1, 2]])
        out, _, _ = _pair_crossings(va, fa, vb, fb, np.array([[0, 0]]), vb.mean(axis=0), 1)
        want = 0
        for (p, q, tri) in [(va[i], va[(i + 1) % 3], vb) for i in range(3)] + \
                           [(vb[i], vb[(i + 1) % 3], va) for i in range(3)]:
            s1, s2 = naive.orient3d(*tri, p), naive.orient3d(*tri, q)
            if s1 * s2 < 0:
                e = [naive.orient3d(p, q, tri[k], tri[(k + 1) % 3]) for k in range(3)]
                want += e[0] == e[1] == e[2]
        assert out[0, 0] == want


def test_pair_crossings_sides_are_the_perturbed_orientations():
    """_pair_crossings' vertex sides (its shared-minor filter, `_plane_sides`) are
    orient3d_sos's signs: generic triangles, corners within rounding of the other's plane (the
    filter cannot certify them) and corners exactly on it (the perturbation decides)."""
    from millsim.geometry.predicates import orient3d_sos

    for trial in range(300):
        va = rng.normal(size=(3, 3))
        vb = rng.normal(size=(3, 3))
        if trial % 3:  # A's corners near or on B's plane
            u, w = vb[1] - vb[0], vb[2] - vb[0]
            n = np.cross(u, w)
            st = rng.uniform(-1, 2, size=(3, 2))
            va = vb[0] + st[:, :1] * u + st[:, 1:] * w
            if trial % 3 == 1:
                va = va + rng.choice([-1.0, 0.0, 1.0], size=(3, 1)) * 1e-15 * n
        fa = np.array([[0, 1, 2]])
        centre = vb.mean(axis=0) + rng.normal(size=3) * 0.1
        for s in (1, -1):
            out, side_a, side_b = _pair_crossings(va, fa, vb, fa, np.array([[0, 0]]), centre, s)
            want_a = [orient3d_sos(vb[0], vb[1], vb[2], va[k], 3, centre, s) for k in range(3)]
            assert side_a[0].tolist() == want_a
            if len(set(want_a)) > 1:  # B's corners are tested only when A's straddle
                want_b = [orient3d_sos(va[0], va[1], va[2], vb[k], 1, centre, s) for k in range(3)]
                assert side_b[0].tolist() == want_b
            for k in range(3):
                exact = naive.orient3d(vb[0], vb[1], vb[2], va[k])
                if exact != 0:
                    assert side_a[0, k] == exact


def test_face_plane_sides_are_exact_orientations():
    """The checker's point-against-face test (`_side`, from the minors `_face_planes` keeps per
    face) is the exact orientation: generic points, points within rounding of the plane (the
    filter cannot certify them), points exactly on it and on axis-aligned planes."""
    from numba import njit

    from millsim.geometry.check import _face_planes, _side

    @njit
    def sides(V, F, f, points):
        planes = _face_planes(V, F)
        out = np.empty(len(points), dtype=np.int64)
        for i in range(len(points)):
            out[i] = _side(V, F, planes, f, points[i])
        return out

    for trial in range(200):
        tri = rng.normal(size=(3, 3))
        if trial % 4 == 3:
            tri[:, 2] = 0.5  # an axis-aligned plane
        u, w = tri[1] - tri[0], tri[2] - tri[0]
        st = rng.uniform(-1, 2, size=(12, 2))
        pts = tri[0] + st[:, :1] * u + st[:, 1:] * w  # on the plane, up to rounding
        pts[4:8] += rng.choice([-1.0, 1.0], size=(4, 1)) * 1e-15 * np.cross(u, w)
        pts[8:] = rng.normal(size=(4, 3))
        V = np.concatenate([tri, pts])
        F = np.array([[0, 1, 2]])
        got = sides(V, F, 0, np.arange(3, len(V)))
        assert got.tolist() == [naive.orient3d(tri[0], tri[1], tri[2], p) for p in pts]


def test_point_in_solid_matches_plane_test_on_convex_mesh():
    """Ray parity against 'behind every face plane' (exact) on a convex polytope."""
    mesh = sphere(1)
    pts = rng.uniform(-1.2, 1.2, size=(150, 3))
    for p in pts:
        want = all(naive.orient3d(*mesh.vertices[f], p) < 0 for f in mesh.faces)
        assert point_in_solid(p, False, mesh.vertices, mesh.faces, np.zeros(3), 1) == want


def test_fold_kernel_matches_the_numpy_reference():
    from millsim.engine import cleanup
    from millsim.engine.topology import vertex_faces

    rng = np.random.default_rng(3)
    m = sphere(2)
    V = m.vertices.copy()
    F = m.faces.copy()
    # fold flaps: pairs of faces on one edge whose third corners are put at one point, plus a
    # few needles (degenerate faces, which neither side may report)
    for f in rng.choice(len(F), 12, replace=False):
        a, b, c = F[f]
        g = np.flatnonzero(np.any(F == b, axis=1) & np.any(F == a, axis=1) & (np.arange(len(F)) != f))[0]
        d = [x for x in F[g] if x not in (a, b)][0]
        V[d] = V[c]
    for f in rng.choice(len(F), 5, replace=False):
        V[F[f, 1]] = V[F[f, 0]]
    slack = cleanup.slack_of(V)
    flat = cleanup.degenerate_mask(V, F, slack)
    assert np.array_equal([cleanup._is_degenerate(V, F, f, slack) for f in range(len(F))], flat)
    want = {tuple(sorted(p)) for p in cleanup.fold_pairs(V, F, slack).tolist() if not flat[p[0]] and not flat[p[1]]}
    start, items = vertex_faces(F, len(V))
    got = cleanup._fold_kernel(V, F, np.arange(len(F)), np.ones(len(F), dtype=np.bool_), start, items, slack)
    assert {tuple(sorted(p)) for p in got.tolist()} == want and want


# ------------------------------------------------------------------ the workpiece's kernels

def _fin_count_reference(V, F, fresh, fin_cosine):
    """Twins by sorted directed-edge keys, normals by numpy."""
    n = len(V)
    t = V[F]
    normal = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    length = np.linalg.norm(normal, axis=1)
    normal /= np.where(length > 0, length, 1.0)[:, None]
    start = F.reshape(-1)
    end = np.roll(F, -1, axis=1).reshape(-1)
    key = start * n + end
    count = 0
    for f in fresh:
        for k in range(3):
            twin = np.flatnonzero(key == end[3 * f + k] * n + start[3 * f + k])
            if len(twin) and normal[f] @ normal[twin[0] // 3] < -fin_cosine:
                count += 1
    return count


def test_fins_and_signed_volume_match_references():
    """A box with a zero-thickness fin glued on (two faces back to back) and a sphere."""
    from millsim.geometry.check import _signed_volumes
    from millsim.milling.verdict import FIN_COSINE, _fins

    box = Mesh.box((0, 0, 0), (1, 1, 1))
    # a slit: a flap of two triangles back to back on the box's top edge
    V = np.concatenate([box.vertices, [[0.5, 0.5, 2.0]]])
    top = [i for i, f in enumerate(box.faces) if np.all(box.vertices[f][:, 2] == 1)]
    a, b = box.faces[top[0]][:2]
    F = np.concatenate([box.faces, [[a, b, 8], [b, a, 8]]])
    for V_, F_ in ((V, F), (sphere(2).vertices, sphere(2).faces)):
        F_ = np.ascontiguousarray(F_, dtype=np.int64)
        fresh = np.arange(len(F_) - 6, len(F_), dtype=np.int64)
        assert _fins(V_, F_, fresh, FIN_COSINE) == _fin_count_reference(V_, F_, fresh, FIN_COSINE)
        origin = np.array([0.25, -0.5, 0.125])
        t = V_[F_] - origin
        want = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0
        assert abs(_signed_volumes(V_, F_, origin).sum() / 6.0 - want) <= 1e-12 * max(1.0, abs(want))
    assert _fins(V, F, np.array([len(F) - 2, len(F) - 1]), FIN_COSINE) > 0  # the flap is found


def test_count_references_matches_numpy():
    from millsim.milling.workpiece import _count_references

    refs = rng.integers(0, 3, 50).astype(np.int64)
    corners = rng.integers(0, 50, 200).astype(np.int64)
    want = refs.copy()
    np.add.at(want, corners, 1)
    got = refs.copy()
    assert _count_references(got, corners, 1) == np.count_nonzero((refs == 0) & (want > 0))
    assert np.array_equal(got, want)
    back = got.copy()
    assert _count_references(back, corners, -1) == np.count_nonzero((got > 0) & (refs == 0))
    assert np.array_equal(back, refs)


@pytest.mark.parametrize("case", ["spheres", "boxes"])
def test_crossing_geometry_matches_the_reference(case):
    """The fused crossing kernel gives the points and parameters of _crossing_points bit for bit
    and the motions of crossing_motion to rounding (numpy sums the dot products in its own order;
    the motions only break ties). Spheres; boxes with coplanar faces and axis-normal planes."""
    from millsim.engine import crossings
    from millsim.engine.pipeline import perturbation_centre
    from millsim.engine.topology import EdgeKeys

    if case == "spheres":
        a, b = sphere(3), sphere(3, (0.3, 0.2, 0.1))
    else:
        a, b = Mesh.box((0, 0, 0), (2, 2, 2)), Mesh.box((1, 0.5, 0), (3, 1.5, 2.5))
    lo_a, hi_a = candidates.face_boxes(a.vertices, a.faces)
    lo_b, hi_b = candidates.face_boxes(b.vertices, b.faces)
    pairs = candidates.candidate_pairs(lo_a, hi_a, lo_b, hi_b)
    ea, eb = EdgeKeys(a.faces, len(a.vertices)), EdgeKeys(b.faces, len(b.vertices))
    centre = perturbation_centre(b.vertices)
    cr = crossings.find_crossings(a.vertices, a.faces, ea, b.vertices, b.faces, eb, pairs, centre, 1)
    assert len(cr.kind) > 0
    want = crossings.crossing_geometry_reference(cr.kind, cr.edge, cr.face, a.vertices, a.faces, ea,
                                                 b.vertices, b.faces, eb, centre, 1)
    for got, expected in zip((cr.point, cr.t, cr.t_err), want[:3]):
        assert np.array_equal(got, expected)
    for got, expected in zip((cr.d_eps, cr.d_tau), want[3:]):
        assert np.allclose(got, expected, rtol=1e-13, atol=1e-13 * np.abs(expected).max())


def test_copy_into_is_slice_assignment():
    """spatial.copy_into (the kernels' slice copy, a loop) against numpy's slice assignment."""
    from millsim.geometry.spatial import copy_into
    from millsim.compile.jit import njit

    @njit(cache=False)
    def call(dst, start, src, n):  # a helper without a Python wrapper: called from a kernel
        copy_into(dst, start, src, n)

    for src in (rng.integers(0, 99, 17), rng.integers(0, 99, (13, 2)), rng.normal(size=(9, 3))):
        for start, n in ((0, len(src)), (3, 5), (2, 0)):
            got = np.zeros((len(src) + 4,) + src.shape[1:], dtype=src.dtype)
            want = got.copy()
            call(got, start, src, n)
            want[start:start + n] = src[:n]
            assert np.array_equal(got, want)


def test_endpoint_labels_match_the_numpy_reference():
    """classify._endpoint_labels (one label per crossed edge's end, clashes found) against its
    numpy version, on random ends with consistent and with contradicting labels."""
    from millsim.engine.classify import _endpoint_labels, _endpoint_labels_reference

    for t in range(300):
        n = int(rng.integers(1, 30))
        ends = rng.integers(0, n, int(rng.integers(1, 40))).astype(np.int64)
        inside = rng.integers(0, 2, len(ends)).astype(np.int8)
        if t % 2:
            inside[:] = inside[0]  # consistent: every row of a vertex alike
        got = _endpoint_labels(ends, inside, np.int64(n))
        want = _endpoint_labels_reference(ends, inside)
        assert np.array_equal(got[0], want[0]) and got[2] == want[2]
        if want[2] < 0:
            assert np.array_equal(got[1], want[1])


@pytest.mark.parametrize("side", [0, 1])
def test_edge_end_labels_match_the_numpy_steps(side):
    """classify._edge_end_labels (a crossed edge's ends against the faces of its first and last
    crossing, then one label per end) against those steps in numpy, on two spheres' crossings."""
    from millsim.engine.crossings import find_crossings
    from millsim.engine.classify import _behind, _edge_end_labels, _endpoint_labels_reference
    from millsim.engine.pipeline import perturbation_centre
    from millsim.engine.retriangulate import edge_sequences, flat_sequences
    from millsim.engine.topology import EdgeKeys

    a, b = sphere(2), sphere(2, (0.3, 0.2, 0.1))
    centre = perturbation_centre(b.vertices)
    ea, eb = EdgeKeys(a.faces, len(a.vertices)), EdgeKeys(b.faces, len(b.vertices))
    pairs = candidates.candidate_pairs(*candidates.face_boxes(a.vertices, a.faces),
                                       *candidates.face_boxes(b.vertices, b.faces))
    cr = find_crossings(a.vertices, a.faces, ea, b.vertices, b.faces, eb, pairs, centre, 1)
    mine, other = (a, b) if side == 0 else (b, a)
    et = ea if side == 0 else eb
    keys, start, items = flat_sequences(edge_sequences(side, et, mine.vertices, other.faces, other.vertices, cr,
                                                       len(a.vertices) + len(b.vertices), centre, 1))
    assert len(keys) > 20
    ends = np.concatenate([keys // et.n, keys % et.n])
    tri = other.faces[cr.face[np.concatenate([items[start[:-1]], items[start[1:] - 1]])]].astype(np.int64)
    inside = _behind(other.vertices, tri, mine.vertices, ends, 1 if side == 1 else 3, centre, 1)
    want = _endpoint_labels_reference(ends, inside)
    got = _edge_end_labels(keys, start, items, et.n, cr.face, other.faces.astype(np.int64), other.vertices,
                           mine.vertices, 1 if side == 1 else 3, centre, 1)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]) and got[2] == want[2] == -1


def test_uncrossed_edges_match_the_numpy_reference():
    """classify._uncrossed_edges (compiled) gives its numpy reference's edges in the same order."""
    from millsim.engine.classify import _uncrossed_edges, _uncrossed_edges_reference
    from millsim.engine.topology import EdgeKeys

    m = sphere(2)
    keys = EdgeKeys(m.faces, len(m.vertices))
    for base in (0, 17):
        hit = np.sort(rng.choice(len(m.faces), 60, replace=False))
        every = np.unique(np.concatenate([keys.face_edge(hit, i) for i in range(3)]))
        crossed = np.sort(rng.choice(every, len(every) // 2, replace=False))
        got = _uncrossed_edges(m.faces, hit, keys, crossed, base)
        assert np.array_equal(got, _uncrossed_edges_reference(m.faces, hit, keys, crossed, base))
    assert len(_uncrossed_edges(m.faces, np.zeros(0, dtype=np.int64), keys, crossed, 0)) == 0


def _dop_reference(vertices):
    """The 26-DOP directions and the support of `vertices` along each, in numpy."""
    from millsim.milling.patch import DOP

    return DOP, (vertices @ DOP.T).max(axis=0)


def test_escaping_faces_match_numpy():
    """patch._escaping (the growth-control fans reaching past the patch's planes) and
    _dop_support against numpy: a box lies inside the planes when its farthest corner along
    every direction does."""
    from millsim.milling.patch import _dop_support, _escaping

    m = sphere(2)
    fresh = np.sort(rng.choice(len(m.faces), 150, replace=False))
    hull = m.vertices[np.abs(m.vertices[:, 0]) < 0.5]
    dop, support = _dop_reference(hull)
    assert np.allclose(_dop_support(hull, dop), support, rtol=0, atol=1e-15)
    ids, t_lo, t_hi = _escaping(m.vertices, m.faces, fresh, dop, support)
    t = m.vertices[m.faces[fresh]]
    lo, hi = t.min(axis=1), t.max(axis=1)
    farthest = np.maximum(lo[:, None, :] * dop[None], hi[:, None, :] * dop[None]).sum(axis=2)
    out = np.any(farthest > support[None], axis=1)
    assert np.array_equal(ids, fresh[out]) and 0 < len(ids) < len(fresh)
    assert np.array_equal(t_lo, lo[out]) and np.array_equal(t_hi, hi[out])


@pytest.mark.parametrize("op", ["union", "intersection", "difference"])
def test_assemble_matches_the_numpy_reference(op):
    """engine._assemble (stage 6: labelled faces and pieces into the result) against numpy."""
    from millsim.engine.pipeline import _assemble, _assemble_reference

    r = np.random.default_rng(len(op))
    na = 40
    fa, fb = r.integers(0, na, (30, 3)), r.integers(0, 25, (20, 3))
    face_in_a, face_in_b = r.integers(-1, 2, 30).astype(np.int8), r.integers(-1, 2, 20).astype(np.int8)
    piece_in_a, piece_in_b = r.integers(0, 2, 7).astype(np.int8), r.integers(0, 2, 5).astype(np.int8)
    new_a, new_b = r.integers(0, 90, (12, 3)), r.integers(0, 90, (9, 3))
    owner_a, owner_b = r.integers(0, 7, 12), r.integers(0, 5, 9)
    keep_a, keep_b = (1 if op == "intersection" else 0), (0 if op == "union" else 1)
    args = (fa, face_in_a, new_a, piece_in_a, owner_a, fb, face_in_b, new_b, piece_in_b, owner_b, np.int64(na),
            np.int8(keep_a), np.int8(keep_b), op == "difference")
    got, want = _assemble(*args), _assemble_reference(*args)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]) and len(got[0]) > 10


@pytest.mark.parametrize("shift", [(0.3, 0.2, 0.1), (1.0, 0.5, 0.0)])
def test_segment_keys_match_the_numpy_reference(shift):
    """crossings' segment-end keys and their distinct rows (_end_keys, one sort, _distinct_keys)
    against segment_keys_reference (numpy's lexsort); the lexsort path of the kernels too."""
    from millsim.engine.crossings import _crossing_keys, _distinct_keys, _end_keys, segment_keys_reference
    from millsim.engine.pipeline import perturbation_centre
    from millsim.engine.topology import EdgeKeys

    a, b = sphere(2), sphere(2, shift)
    lo_a, hi_a = candidates.face_boxes(a.vertices, a.faces)
    lo_b, hi_b = candidates.face_boxes(b.vertices, b.faces)
    pairs = candidates.candidate_pairs(lo_a, hi_a, lo_b, hi_b)
    out, _, _ = _pair_crossings(a.vertices, a.faces, b.vertices, b.faces, pairs, perturbation_centre(b.vertices), 1)
    ea, eb = EdgeKeys(a.faces, len(a.vertices)), EdgeKeys(b.faces, len(b.vertices))
    hit, flat, fits, face_bits = _end_keys(out, pairs, a.faces, b.faces, ea.n, eb.n)
    assert fits
    combined = (flat[:, 0] << np.int64(62)) | (flat[:, 1] << np.int64(face_bits)) | flat[:, 2]
    got = (hit,) + _distinct_keys(flat, np.argsort(combined, kind="stable"))
    lex = (hit,) + _distinct_keys(flat, np.lexsort((flat[:, 2], flat[:, 1], flat[:, 0])))
    want = segment_keys_reference(out, pairs, ea, eb)
    assert len(want[0]) > 50
    for g, l, w in zip(got, lex, want):
        assert np.array_equal(g, w) and np.array_equal(l, w)
    # find_crossings' one kernel for the same steps, and its report of an inconsistent pair
    bad, *fused = _crossing_keys(out, pairs, a.faces, b.faces, ea.n, eb.n)
    assert bad == -1
    for g, w in zip(fused, want):
        assert np.array_equal(g, w)
    broken = out.copy()
    broken[7, 0] = -1
    assert _crossing_keys(broken, pairs, a.faces, b.faces, ea.n, eb.n)[0] == 7


def test_edge_groups_match_the_numpy_reference():
    """retriangulate._edge_groups (crossings ordered along their edges, unsettled groups found)
    against edge_groups_reference (numpy's lexsort), with ties, close and unbounded parameters."""
    from millsim.engine.retriangulate import _edge_groups, _side_groups, edge_groups_reference

    r = np.random.default_rng(9)
    for _ in range(100):
        n = int(r.integers(1, 60))
        edge = r.integers(0, 8, n).astype(np.int64)
        t = np.round(r.uniform(0, 1, n), 1)  # ties
        t_err = np.where(r.uniform(size=n) < 0.1, np.inf, r.uniform(0, 0.04, n))
        mine = np.sort(r.choice(n, int(r.integers(1, n + 1)), replace=False))
        got = _edge_groups(mine[np.argsort(edge[mine], kind="stable")], edge, t, t_err)
        want = edge_groups_reference(mine, edge, t, t_err)
        for g, w in zip(got, want):
            assert np.array_equal(g, w)
        # the same picked by kind (_side_groups: one side's crossings, sorted by edge in the kernel)
        kind = np.ones(n, dtype=np.int8)
        kind[mine] = 0
        side = _side_groups(kind, np.int8(0), edge, t, t_err)
        for g, w in zip(side, want):
            assert np.array_equal(g, w)
        assert np.array_equal(side[3], edge[want[0][want[1][:-1]]])


def test_face_segments_match_the_numpy_reference():
    """retriangulate._face_segments (segments grouped by face, faces by first segment) against
    face_segments_reference (numpy sorts)."""
    from millsim.engine.retriangulate import _face_segments, face_segments_reference

    r = np.random.default_rng(10)
    for n in (0, 1, 7, 200):
        seg_face = r.integers(0, 30, n).astype(np.int64)
        got = _face_segments(seg_face, np.int64(40))
        want = face_segments_reference(seg_face)
        for g, w in zip(got, want):
            assert np.array_equal(g, w)


def test_patch_boundary_matches_numpy():
    """patch._patch_boundary (open directed edges of a patch and their vertices) against
    _open_half_edges and numpy, on patches cut from a sphere."""
    from millsim.milling.verdict import _open_half_edges
    from millsim.milling.patch import _patch_boundary

    m = sphere(2)
    for x in (-0.5, 0.0, 0.6, 2.0):
        ids = np.flatnonzero(m.vertices[m.faces].mean(axis=1)[:, 0] < x)
        used, local = np.unique(m.faces[ids], return_inverse=True)
        fa = local.reshape(-1, 3).astype(np.int64)
        keys, frozen = _patch_boundary(fa, np.int64(len(used)))
        want = _open_half_edges(fa, len(used))
        assert np.array_equal(keys, want)
        assert np.array_equal(frozen, np.unique(np.concatenate([want // len(used), want % len(used)])))


def test_patch_edges_match_numpy():
    """verdict._patch_edges (a cut patch keeps its boundary, repeats no directed edge) against
    its numpy reference, on patches kept, with a repeated edge, with a changed boundary."""
    from millsim.milling.patch import _patch_boundary
    from millsim.milling.verdict import _patch_edges, _patch_edges_reference

    m = sphere(2)
    ids = np.flatnonzero(m.vertices[m.faces].mean(axis=1)[:, 0] < 0.2)
    used, local = np.unique(m.faces[ids], return_inverse=True)
    fa = local.reshape(-1, 3).astype(np.int64)
    n = np.int64(len(used))
    boundary, _ = _patch_boundary(fa, n)
    repeated = np.concatenate([fa, fa[:1]])
    dropped = fa[1:]
    grown = np.concatenate([fa, [[0, int(n), int(n) + 1]]])  # new vertices: a bigger id range
    for faces, want in ((fa, 0), (repeated, 1), (dropped, 2), (grown, 2)):
        top = np.int64(max(int(faces.max()) + 1, int(n)))
        assert _patch_edges(faces, top, boundary, n) == _patch_edges_reference(faces, top, boundary, n) == want


def test_verdict_kernel_matches_its_reference():
    """verdict._verdict_counts (one kernel) against _verdict_reference (the Python steps): on cut
    patches of a real cut, on the same with a face repeated, with a boundary face dropped,
    with a fresh face flipped into its neighbours, and with a flap folded back (a fin)."""
    import dataclasses

    from millsim.milling.cutter import ball_end
    from millsim.milling.sweep import sweep
    from millsim.milling.workpiece import MILLING_GROWTH, Workpiece
    from millsim.milling.verdict import _verdict_counts, _verdict_reference

    wp = Workpiece(Mesh.box([0, 0, -5], [10, 10, 0]), cell_size=1.5, simplify_tolerance=1e-6)
    tool = ball_end(3.0, 10.0, segments=12)
    wp.subtract(sweep(tool, np.array([1.0, 5.0, -1.0]), np.array([6.0, 5.0, -1.0])))
    patch = wp._gather(sweep(tool, np.array([4.0, 4.0, -1.5]), np.array([8.0, 6.0, -1.0])))
    for option in wp._options(patch, None, MILLING_GROWTH):
        mesh = option.mesh
        variants = [option,
                    dataclasses.replace(option, mesh=Mesh(mesh.vertices, np.concatenate([mesh.faces, mesh.faces[:1]]))),
                    dataclasses.replace(option, mesh=Mesh(mesh.vertices, mesh.faces[1:]),
                                        fresh=option.fresh[option.fresh > 0] - 1, alike=None,
                                        fans=None if option.fans is None else option.fans[option.fans > 0] - 1)]
        flipped = mesh.faces.copy()
        f = int(option.fresh[0])
        moved = mesh.vertices.copy()
        moved[flipped[f, 0]] += (moved[flipped[f, 1]] - moved[flipped[f, 0]]) * 3.0  # folds over its neighbours
        variants.append(dataclasses.replace(option, mesh=Mesh(moved, flipped)))
        for broken, variant in enumerate(variants):
            outside = wp._outside_faces(patch, variant)
            passed, fins = _verdict_counts(patch, variant, outside)
            problem, want_fins = _verdict_reference(patch, variant, outside)
            assert passed == (problem is None)
            if passed:
                assert fins == want_fins
            assert passed == (not broken)


def test_commit_rows_match_the_numpy_steps():
    """workpiece._commit_rows (a cut patch written into the workpiece's spare rows) against the
    numpy steps it fuses: fresh vertices appended ascending, the killed faces' references
    dropped, the new faces in workpiece ids with their boxes and references."""
    from millsim.milling.workpiece import _commit_rows

    m = sphere(2)
    nv, nf = len(m.vertices), len(m.faces)
    for seed in range(5):
        r = np.random.default_rng(seed)
        killed = np.sort(r.choice(nf, size=20, replace=False)).astype(np.int64)
        used = np.unique(m.faces[killed]).astype(np.int64)
        # a cut patch: the patch's vertices (local ids first), then new points, one unused
        points = np.concatenate([m.vertices[used], r.random((6, 3))])
        local = np.searchsorted(used, m.faces[killed])
        # faces on the new points but the fourth, which stays unused (and is not appended)
        extra = len(used) + np.array([[0, 1, 2], [2, 1, 5], [4, 0, 2], [5, 4, 2]])
        cleaned = np.concatenate([local[3:], extra]).astype(np.int64)
        refs = np.bincount(m.faces.reshape(-1), minlength=nv).astype(np.int64)
        V = np.concatenate([m.vertices, np.zeros((10, 3))])
        R = np.concatenate([refs, np.full(10, 99)])
        F = np.concatenate([m.faces, np.zeros((len(cleaned), 3), np.int64)])
        alive = np.concatenate([np.ones(nf, bool), np.zeros(len(cleaned), bool)])
        lo, hi = np.zeros((nf + len(cleaned), 3)), np.zeros((nf + len(cleaned), 3))
        origin = m.vertices.min(axis=0)
        faces_before = F[killed].copy()
        V_before = V.copy()
        n_fresh, died, born, gone, made = _commit_rows(points, cleaned, used, killed, V, np.int64(nv), R, F,
                                                       np.int64(nf), alive, lo, hi, origin)
        fresh = np.unique(cleaned[cleaned >= len(used)])
        gid = np.full(len(points), -1)
        gid[:len(used)] = used
        gid[fresh] = nv + np.arange(len(fresh))
        want_faces = gid[cleaned]
        want_refs = np.concatenate([refs, np.zeros(len(fresh), np.int64)])
        np.subtract.at(want_refs, m.faces[killed].reshape(-1), 1)
        dead_after_kill = want_refs == 0
        np.add.at(want_refs, want_faces.reshape(-1), 1)
        assert n_fresh == len(fresh)
        assert np.array_equal(V[nv:nv + n_fresh], points[fresh])
        assert np.array_equal(F[nf:], want_faces)
        assert np.array_equal(R[:nv + n_fresh], want_refs)
        assert died == np.count_nonzero(dead_after_kill[:nv] & (refs > 0))
        assert born == np.count_nonzero(dead_after_kill & (want_refs > 0))
        assert not alive[killed].any() and alive[nf:].all() and alive[np.setdiff1d(np.arange(nf), killed)].all()
        t = V[want_faces]
        assert np.array_equal(lo[nf:], t.min(axis=1)) and np.array_equal(hi[nf:], t.max(axis=1))
        # six times the signed volume about `origin` under each killed face and each new one
        for got, vertices, faces in ((gone, V_before, faces_before), (made, V, want_faces)):
            a, b, c = (vertices[faces[:, k]] - origin for k in range(3))
            assert np.allclose(got, np.einsum("ij,ij->i", a, np.cross(b, c)), rtol=1e-12, atol=1e-12)


def test_patch_rows_are_the_three_steps_it_fuses():
    """patch._patch_rows gives what _split_by_dop, _local_rows and _patch_boundary give."""
    from millsim.milling.patch import DOP, _dop_support, _local_rows, _patch_boundary, _patch_rows, _split_by_dop

    m = sphere(3)
    lo, hi = candidates.face_boxes(m.vertices, m.faces)
    near = np.arange(len(m.faces), dtype=np.int64)
    support = _dop_support(m.vertices[:40], DOP)
    marks = np.full(len(m.vertices), -1, dtype=np.int64)
    got = _patch_rows(near, lo, hi, DOP, support, m.faces, marks)
    ids, context = _split_by_dop(near, lo, hi, DOP, support)
    faces, used, fa = _local_rows(m.faces, ids, marks)
    boundary, frozen = _patch_boundary(fa, np.int64(len(used)))
    assert 0 < len(ids) < len(near)
    for a, b in zip(got, (ids, context, faces, used, fa, boundary, frozen)):
        assert np.array_equal(a, b)
    assert np.all(marks == -1)


def test_outside_rows_and_box_test_match_numpy():
    """patch._with_outside (the fans, then the outside faces on vertices of their own) and
    _boxes_within against the numpy steps they replace."""
    from millsim.milling.patch import _boxes_within, _with_outside

    a, w = sphere(2), sphere(3, (0.5, 0, 0))
    fans = np.array([3, 1, 7], dtype=np.int64)
    outside = np.array([40, 2, 41, 99], dtype=np.int64)
    marks = np.full(len(w.vertices), -1, dtype=np.int64)
    V, F = _with_outside(a.vertices, a.faces, fans, w.vertices, w.faces, outside, marks)
    used, local = np.unique(w.faces[outside], return_inverse=True)
    assert np.array_equal(V, np.concatenate([a.vertices, w.vertices[used]]))
    assert np.array_equal(F, np.concatenate([a.faces[fans], local.reshape(-1, 3) + len(a.vertices)]))
    assert np.all(marks == -1)
    lo, hi = candidates.face_boxes(a.vertices, a.faces)
    for box_lo, box_hi in ((lo.min(axis=0), hi.max(axis=0)), (lo.min(axis=0) + 0.1, hi.max(axis=0))):
        want = bool(np.all(lo >= box_lo) and np.all(hi <= box_hi))
        assert _boxes_within(lo, hi, box_lo, box_hi) == want


def test_sweep_bounds_and_box_meets_match_numpy():
    """patch._sweep_bounds (DOP support, the gathering box, the perturbation centre) gives
    the numpy steps' values to the bit, and _box_meets numpy's closed-box test."""
    from millsim.engine.pipeline import perturbation_centre
    from millsim.milling.patch import (_DOP_HIGH, _DOP_LOW, DOP, DOP_ROUNDING, PATCH_REACH, _box_meets, _dop_support,
                                       _sweep_bounds)

    r = np.random.default_rng(4)
    for n in (4, 17, 254, 1000):
        V = r.normal(size=(n, 3)) * 7.0
        support, gather_lo, gather_hi, centre = _sweep_bounds(V, DOP, _DOP_LOW, _DOP_HIGH)
        want = _dop_support(V, DOP) + PATCH_REACH
        assert np.array_equal(support, want)
        assert np.array_equal(gather_lo, -want[_DOP_LOW] - DOP_ROUNDING)
        assert np.array_equal(gather_hi, want[_DOP_HIGH] + DOP_ROUNDING)
        assert np.array_equal(centre, perturbation_centre(V))
    for _ in range(200):
        lo, a = r.uniform(-1, 1, 3), r.uniform(-1, 1, 3)
        hi, b = lo + r.uniform(0, 1, 3), a + r.uniform(0, 1, 3)
        assert _box_meets(lo, hi, a, b) == bool(np.all(lo <= b) and np.all(hi >= a))


def test_perturbation_motion_matches_the_numpy_steps():
    """engine.perturbation_motion (compiled: _motion_rows) against its rows written in numpy."""
    from types import SimpleNamespace

    from millsim.engine.crossings import DELTA
    from millsim.engine.pipeline import perturbation_motion

    r = np.random.default_rng(3)
    va, vb = r.normal(size=(7, 3)), r.normal(size=(5, 3))
    cr = SimpleNamespace(d_eps=r.normal(size=(4, 3)), d_tau=r.normal(size=(4, 3)))
    centre = vb.mean(axis=0)
    for s in (1, -1):
        d_eps, d_tau = perturbation_motion(va, vb, cr, centre, s)
        assert np.array_equal(d_eps, np.concatenate([np.zeros((7, 3)), (vb - centre) * s, cr.d_eps]))
        assert np.array_equal(d_tau, np.concatenate([np.zeros((7, 3)), np.tile(DELTA, (5, 1)), cr.d_tau]))


def test_option_rows_match_the_numpy_steps():
    """verdict._made_rows, _simplified_rows and _candidates_and_mask (a cut's option rows)
    against the numpy expressions they replace."""
    from millsim.engine.pipeline import MADE, WHOLE_A, WHOLE_B
    from millsim.milling.verdict import _candidates_and_mask, _corners, _made_rows, _simplified_rows

    r = np.random.default_rng(8)
    for _ in range(20):
        origin = r.choice([WHOLE_A, WHOLE_B, MADE], 30).astype(np.int8)
        source = np.where(r.uniform(size=40) < 0.2, -1, r.integers(0, 30, 40)).astype(np.int64)
        came = np.where(source < 0, MADE, origin[np.maximum(source, 0)])
        made, whole_b = _made_rows(source, origin)
        assert np.array_equal(made, np.flatnonzero(came != WHOLE_A)) and np.array_equal(whole_b, came == WHOLE_B)
        kept = np.where(r.uniform(size=35) < 0.3, -1, r.integers(0, 40, 35)).astype(np.int64)
        is_made = np.zeros(40, dtype=bool)
        is_made[made] = True
        for tool_faces in (whole_b, np.zeros(0, dtype=bool)):
            fresh, alike, fans = _simplified_rows(kept, made, tool_faces, np.int64(40))
            assert np.array_equal(fresh, np.flatnonzero((kept < 0) | is_made[np.maximum(kept, 0)]))
            assert np.array_equal(fans, np.flatnonzero(kept < 0))
            want = (kept >= 0) & tool_faces[np.maximum(kept, 0)] if len(tool_faces) else np.zeros(0, dtype=bool)
            assert np.array_equal(alike, want)
    m = sphere(2)
    rows = np.array([5, 1, 9], dtype=np.int64)
    frozen = np.array([0, 7, 3], dtype=np.int64)
    candidates, mask = _candidates_and_mask(m.faces, rows, frozen, np.int64(len(m.vertices)))
    assert np.array_equal(candidates, _corners(m.faces, rows, np.int64(len(m.vertices))))
    assert np.array_equal(np.flatnonzero(mask), np.sort(frozen))


def test_local_rows_are_numpys_unique_with_inverse():
    """patch._local_rows (a patch's rows, their distinct vertices and local ids, by marks)
    against np.unique(F[ids], return_inverse=True); the marks are left as they were."""
    from millsim.milling.patch import _local_rows

    m = sphere(3)
    marks = np.full(len(m.vertices) + 5, -1, dtype=np.int64)
    for ids in (np.arange(0), np.array([7]), rng.choice(len(m.faces), 200, replace=False),
                np.arange(len(m.faces))[::-3]):
        rows, used, local = _local_rows(m.faces, ids.astype(np.int64), marks)
        want_used, want_local = np.unique(m.faces[ids], return_inverse=True)
        assert np.array_equal(rows, m.faces[ids])
        assert np.array_equal(used, want_used) and np.array_equal(local, want_local.reshape(-1, 3))
        assert np.all(marks == -1)


def test_corner_sets_are_numpys_unique():
    from millsim.milling.verdict import _corners

    m = sphere(2)
    for rows in (np.arange(0), np.array([3]), rng.choice(len(m.faces), 50, replace=False)):
        n = np.int64(len(m.vertices))
        assert np.array_equal(_corners(m.faces, rows.astype(np.int64), n), np.unique(m.faces[rows]))


def test_box_splits_match_numpy():
    """patch._split_by_dop and _meeting_any (the patch and the faces around it, the faces
    near growth control's fans) against numpy box tests, touching boxes included."""
    from millsim.milling.patch import _meeting_any, _split_by_dop

    lo = np.round(rng.uniform(0, 10, (300, 3)) * 4) / 4
    hi = lo + np.round(rng.uniform(0, 2, (300, 3)) * 4) / 4
    ids = np.sort(rng.choice(300, 200, replace=False)).astype(np.int64)
    # an octahedron's planes on the quarter grid: boxes touching them are in
    dop, support = _dop_reference(np.array([[5.0, 5, 1], [5, 5, 9], [1, 5, 5], [9, 5, 5], [5, 1, 5], [5, 9, 5]]))
    nearest = np.minimum(lo[ids][:, None, :] * dop[None], hi[ids][:, None, :] * dop[None]).sum(axis=2)
    meets = np.all(nearest <= support[None], axis=1)
    inner, outer = _split_by_dop(ids, lo, hi, dop, support)
    assert np.array_equal(inner, ids[meets]) and np.array_equal(outer, ids[~meets])
    assert 0 < len(inner) < len(ids) and np.any(np.isclose(nearest, support[None]).any(axis=1) & meets)
    boxes_lo = np.round(rng.uniform(0, 10, (5, 3)) * 4) / 4
    boxes_hi = boxes_lo + 1.0
    want = np.zeros(len(ids), dtype=bool)
    for a, b in zip(boxes_lo, boxes_hi):
        want |= np.all(lo[ids] <= b, axis=1) & np.all(hi[ids] >= a, axis=1)
    assert np.array_equal(_meeting_any(ids, lo, hi, boxes_lo, boxes_hi), ids[want])
    assert want.any() and not want.all()


def _merged_boxes_reference(lo, hi, pad):
    """patch._merged_boxes in Python: the greedy merge, pass after pass."""
    boxes = [[a.copy(), b.copy()] for a, b in zip(lo, hi)]
    alive = [True] * len(boxes)
    measure = lambda a, b: float(np.prod(b - a + pad))
    merged = True
    while merged:
        merged = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                if alive[i] and alive[j]:
                    u_lo, u_hi = np.minimum(boxes[i][0], boxes[j][0]), np.maximum(boxes[i][1], boxes[j][1])
                    if measure(u_lo, u_hi) <= measure(*boxes[i]) + measure(*boxes[j]):
                        boxes[i] = [u_lo, u_hi]
                        alive[j] = False
                        merged = True
    kept = [b for b, keep in zip(boxes, alive) if keep]
    return np.array([b[0] for b in kept]).reshape(-1, 3), np.array([b[1] for b in kept]).reshape(-1, 3)


def test_merged_boxes_cover_the_boxes_and_match_the_reference():
    """patch._merged_boxes (growth control's escaping fans walked as fewer boxes): every box
    lies in a merged one, nearly equal boxes become one, far apart ones stay apart."""
    from millsim.milling.patch import _merged_boxes

    strip = np.array([[0.0, 15.0, 0.0], [64.0, 80.0, 0.0]])
    for trial in range(20):
        n = int(rng.integers(1, 12))
        lo = rng.uniform(0, 20, (n, 3))
        hi = lo + rng.uniform(0, 3, (n, 3))
        if trial % 2:  # a few fans of one big face: nearly one box
            lo[: n // 2 + 1] = strip[0] + rng.uniform(0, 0.5, (n // 2 + 1, 3)) * [1, 1, 0]
            hi[: n // 2 + 1] = strip[1] + rng.uniform(0, 0.5, (n // 2 + 1, 3)) * [1, 0, 0]
        m_lo, m_hi = _merged_boxes(lo, hi, 1.5)
        want_lo, want_hi = _merged_boxes_reference(lo, hi, 1.5)
        assert np.array_equal(m_lo, want_lo) and np.array_equal(m_hi, want_hi)
        assert len(m_lo) <= n
        for a, b in zip(lo, hi):
            assert np.any(np.all(m_lo <= a, axis=1) & np.all(m_hi >= b, axis=1))
        if trial % 2:
            assert len(m_lo) <= n - n // 2
    far_lo = np.array([[0.0, 0, 0], [50.0, 50, 50]])
    m_lo, _ = _merged_boxes(far_lo, far_lo + 1.0, 1.5)
    assert len(m_lo) == 2


def test_split_long_edges_keeps_the_solid_and_bounds_the_edges():
    """workpiece.split_long_edges (the stock's long edges bisected before the first cut): the
    same closed solid exactly, no edge longer than asked, shapes kept (Rivara's bisection), and
    the mesh itself back when nothing is longer."""
    from millsim.geometry.check import check
    from millsim.milling.refine import split_long_edges

    box = Mesh.box([0, 0, -20], [80, 80, 0])
    for length in (30.0, 6.35):
        split = split_long_edges(box, length)
        report = check(split)
        assert report.is_valid and report.volume == 128000.0
        t = split.vertices[split.faces]
        edges = np.sqrt(np.sum((t - np.roll(t, -1, axis=1)) ** 2, axis=2))
        assert edges.max() <= length
        # every vertex lies on the box's surface, and the triangles stay fat
        on_side = np.isclose(split.vertices, [0, 0, -20]) | np.isclose(split.vertices, [80, 80, 0])
        assert np.all(on_side.any(axis=1))
        area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
        assert np.min(area / edges.max(axis=1) ** 2) > 0.1
    assert split_long_edges(box, 200.0) is box
    # given the region the tools reach (the top 6 mm), the faces beyond it stay large
    region = (np.array([-2.0, -2.0, -6.0]), np.array([82.0, 82.0, 30.0]))
    split = split_long_edges(box, 6.35, region)
    assert check(split).is_valid and check(split).volume == 128000.0
    t = split.vertices[split.faces]
    longest = np.sqrt(np.sum((t - np.roll(t, -1, axis=1)) ** 2, axis=2)).max(axis=1)
    reached = np.all(t.max(axis=1) >= region[0], axis=1) & np.all(t.min(axis=1) <= region[1], axis=1)
    assert longest[reached].max() <= 6.35 and longest[~reached].max() > 6.35
    assert np.count_nonzero(np.all(t[:, :, 2] == -20.0, axis=1)) < 100  # the bottom: a few fans
    # coordinates whose sum is not exact in float64: that edge is left whole
    odd = Mesh(box.vertices * [1.0, 1.0, 1.0] + [0.1, 0.0, 0.0], box.faces)
    kept = split_long_edges(odd, 6.35)
    assert check(kept).is_valid and abs(kept.volume - odd.volume) < 1e-9


def _boolean_faces_both_ways(monkeypatch, a, b, op):
    from millsim.compile import warmup
    from millsim.engine.pipeline import boolean_faces

    fused = boolean_faces(a.vertices, a.faces, b.vertices, b.faces, op, whole_pairs=True)
    monkeypatch.setattr(warmup, "_fusing", False)
    staged = boolean_faces(a.vertices, a.faces, b.vertices, b.faces, op, whole_pairs=True)
    monkeypatch.setattr(warmup, "_fusing", True)
    return fused, staged


@pytest.mark.parametrize("op", ["union", "intersection", "difference"])
@pytest.mark.parametrize("case", ["spheres", "coplanar boxes", "box inside", "closed curve", "a part of A apart",
                                  "a part of A inside B"])
def test_faces_kernel_is_the_stages_one_by_one(monkeypatch, op, case):
    """engine._faces_kernel (the Boolean's stages in one kernel) gives what the stages give one
    by one, array for array, also where it hands over to them midway (a face with a closed
    curve inside, a part no crossing labels)."""
    if case == "spheres":
        a, b = sphere(2), sphere(2, (0.3, 0.2, 0.1))
    elif case == "coplanar boxes":
        a, b = Mesh.box([0, 0, 0], [2, 2, 1]), Mesh.box([1, 1, 0], [3, 3, 1])
    elif case == "box inside":
        a, b = Mesh.box([0, 0, 0], [4, 4, 4]), Mesh.box([1, 1, 1], [2, 2, 2])
    elif case == "closed curve":  # a thin box through one face of the other: a closed curve inside it
        a, b = Mesh.box([0, 0, 0], [4, 4, 4]), Mesh.box([0.5, 2, 3], [1, 2.5, 5])
    else:
        # A in two parts, one crossed by B and one that no crossing reaches: outside B, or inside
        # it (the fused kernel labels it by a ray query against B, as the stages do)
        crossed = Mesh.box([0, 0, 0], [2, 2, 2])
        apart = Mesh.box([5, 5, 5], [6, 6, 6]) if case == "a part of A apart" else Mesh.box([3, 0.5, 0.5], [3.5, 1, 1])
        a = Mesh(np.concatenate([crossed.vertices, apart.vertices]),
                 np.concatenate([crossed.faces, apart.faces + len(crossed.vertices)]))
        b = Mesh.box([1, -1, -1], [4, 3, 3])
    fused, staged = _boolean_faces_both_ways(monkeypatch, a, b, op)
    assert len(fused) == len(staged) == 4
    for x, y in zip(fused, staged):
        assert x.dtype == y.dtype and np.array_equal(x, y)
    assert len(fused[1]) > 0


def test_cut_options_is_the_python_path(monkeypatch):
    """verdict._cut_options (the cleanup, the new rows and growth control in one kernel) cuts
    the demo's first cuts as its Python path does, mesh and records bit for bit."""
    import dataclasses
    from pathlib import Path

    from millsim.compile import warmup
    from millsim.job.config import load_job
    from millsim.milling.simulation import Simulation

    job = load_job(str(Path(__file__).resolve().parent.parent / "configs" / "demo.yaml"))
    job = dataclasses.replace(job, simulation=dataclasses.replace(job.simulation, max_cuts=24))

    def run():
        records = []
        sim = Simulation(job, pipelined=False)
        sim.run(on_cut=records.append)
        mesh = sim.workpiece_mesh()
        return mesh.vertices, mesh.faces, [(r.triangles, r.vertices, r.volume, r.removed) for r in records]

    fused = run()
    monkeypatch.setattr(warmup, "_fusing", False)
    staged = run()
    assert np.array_equal(fused[0], staged[0]) and np.array_equal(fused[1], staged[1]) and fused[2] == staged[2]
    assert sum(r[3] for r in fused[2]) > 0


def test_cleanup_helpers_match_numpy():
    from millsim.engine.cleanup import ROUNDING_SLACK, frozen_mask_of, slack_kernel

    V = rng.normal(size=(50, 3)) * 1e3
    assert slack_kernel(V) == ROUNDING_SLACK * max(float(np.abs(V).max()), 1.0)
    assert slack_kernel(np.zeros((0, 3))) == ROUNDING_SLACK
    ids = np.array([3, -1, 7, 60, 3, 0], dtype=np.int64)
    want = np.zeros(50, dtype=np.bool_)
    want[ids[(ids >= 0) & (ids < 50)]] = True
    assert np.array_equal(frozen_mask_of(ids, np.int64(50)), want)
