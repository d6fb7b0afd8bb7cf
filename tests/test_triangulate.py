"""Ear clipping in the perturbed plane: the compiled kernel against the Python reference."""
import numpy as np
import pytest

import trimesh

from millsim.compile import warmup
from millsim.engine.triangulate import (PerturbedPlane, _bridge_crosses, _segments_cross, bridge_holes, ear_clip,
                                         ear_clip_fast)
from millsim.geometry.mesh import Mesh

rng = np.random.default_rng(3)


def star_polygon(n, degenerate=False):
    angles = np.sort(rng.uniform(0, 2 * np.pi, n))
    radii = rng.uniform(0.3, 1.0, n)
    pos = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)
    if degenerate:  # coincident and collinear limit points, separated only by their motion
        pos = np.round(pos * 2) / 2
    d_eps = rng.normal(size=(n, 2))
    d_tau = rng.normal(size=(n, 2))
    ids = list(range(100, 100 + n))
    return ids, PerturbedPlane(ids, pos, d_eps, d_tau, 1.0)


def area(tris, plane):
    total = 0.0
    for a, b, c in tris:
        p, q, r = (plane.pos[plane.index[v]] for v in (a, b, c))
        total += 0.5 * ((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))
    return total


@pytest.mark.parametrize("degenerate", [False, True])
def test_fast_ear_clip_matches_reference(degenerate):
    for _ in range(200):
        n = int(rng.integers(3, 12))
        ids, plane = star_polygon(n, degenerate)
        taken_a = {(min(ids[i], ids[(i + 1) % n]), max(ids[i], ids[(i + 1) % n])) for i in range(n)}
        taken_b = set(taken_a)
        adjacency = {}
        for a, b in taken_b:
            adjacency.setdefault(a, set()).add(b)
            adjacency.setdefault(b, set()).add(a)
        slow = ear_clip(ids, plane, taken_a)
        fast = ear_clip_fast(ids, plane, taken_b, adjacency)
        assert slow == fast
        assert len(fast) == n - 2
        if not degenerate:
            pts = plane.pos
            x, y = pts[:, 0], pts[:, 1]
            want = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
            assert area(fast, plane) == pytest.approx(want)


@pytest.mark.parametrize("degenerate", [False, True])
def test_bridge_crossing_kernel_is_the_segment_test(degenerate):
    """`_bridge_crosses` (bridge_holes' compiled test) against `_segments_cross` edge by edge,
    with coincident and collinear limit points when degenerate; both answers occur."""
    seen = set()
    for _ in range(300):
        n = int(rng.integers(4, 14))
        ids, plane = star_polygon(n, degenerate)
        edges = [(ids[int(i)], ids[int(j)]) for i, j in rng.integers(0, n, size=(int(rng.integers(1, 9)), 2)) if i != j]
        x, y = (ids[int(i)] for i in rng.choice(n, size=2, replace=False))
        want = any(_segments_cross(plane, x, y, e0, e1) for e0, e1 in edges if x not in (e0, e1) and y not in (e0, e1))
        edge_ids = np.array(edges, dtype=np.int64).reshape(-1, 2)
        rows = np.array([plane.index[v] for v in edge_ids.reshape(-1).tolist()], dtype=np.int64).reshape(-1, 2)
        got = _bridge_crosses(plane.pos, plane.d_eps, plane.d_tau, plane.scale, np.int64(plane.index[x]),
                              np.int64(plane.index[y]), rows, edge_ids, np.int64(x), np.int64(y))
        assert got == want
        seen.add(bool(got))
    assert seen == {False, True}


def test_bridged_polygon_visits_every_vertex_once_per_side():
    """A square with a square hole: one polygon, every vertex of both, the bridge's two ends twice."""
    pos = np.array([[0, 0], [4, 0], [4, 4], [0, 4], [1, 1], [1, 3], [3, 3], [3, 1]], dtype=np.float64)
    ids = list(range(10, 18))
    plane = PerturbedPlane(ids, pos, rng.normal(size=(8, 2)), rng.normal(size=(8, 2)), 1.0)
    poly = bridge_holes([10, 11, 12, 13], [[14, 15, 16, 17]], plane)
    assert sorted(set(poly)) == ids and len(poly) == 10
    hole_start = poly.index(16)  # the hole's vertex of largest x, first of its two largest
    assert poly[hole_start - 1] in (11, 12) and poly[hole_start + 4] == 16


def test_registered_diagonal_is_never_repeated():
    ids, plane = star_polygon(6)
    taken = {(min(ids[i], ids[(i + 1) % 6]), max(ids[i], ids[(i + 1) % 6])) for i in range(6)}
    taken.add((ids[0], ids[2]))
    adjacency = {}
    for a, b in taken:
        adjacency.setdefault(a, set()).add(b)
        adjacency.setdefault(b, set()).add(a)
    tris = ear_clip_fast(ids, plane, set(taken), adjacency)
    assert len(tris) >= 4
    # the edge ids[0]-ids[2] exists elsewhere: no triangle may use it
    assert not any(ids[0] in t and ids[2] in t for t in tris)


def compare_triangulations(monkeypatch):
    """Make the engine triangulate every Boolean both ways, the batched kernel and the per-piece
    reference, and assert that they agree triangle for triangle; returns the counts seen."""
    import copy

    from millsim.engine import retriangulate

    from millsim.engine import pipeline as engine

    seen = {"calls": 0, "steiner": 0}
    monkeypatch.setattr(warmup, "_fusing", False)  # the Boolean's stages one by one, each called from Python
    batched = retriangulate.triangulate_pieces

    def both(piece_sets, points, motion):
        want = retriangulate.triangulate_pieces_reference(copy.deepcopy([x.as_list() for x in piece_sets]), points,
                                                          motion)
        got = batched(piece_sets, points, motion)
        for (wt, wo), (gt, go) in zip(want[:-1], got[:-1]):
            assert np.array_equal(wt, gt) and np.array_equal(wo, go)
        assert np.array_equal(want[-1], got[-1])
        seen["calls"] += 1
        seen["steiner"] += len(got[-1])
        return got

    monkeypatch.setattr(engine, "triangulate_pieces", both)
    return seen


def test_batched_triangulation_is_the_per_piece_reference(monkeypatch):
    """triangulate_pieces (one compiled pass over all pieces, slow path for pieces left without
    an ear) gives the per-piece reference's triangles, owners and Steiner vertices exactly, on
    the pieces of real cuts: the demo job's, which include Steiner fallbacks and the
    coincidences of collinear raster pieces."""
    import dataclasses
    import os

    from millsim.job.config import load_job
    from millsim.milling.simulation import Simulation

    seen = compare_triangulations(monkeypatch)
    job = load_job(os.path.join(os.path.dirname(__file__), "..", "configs", "demo.yaml"))
    Simulation(dataclasses.replace(job, simulation=dataclasses.replace(job.simulation, max_cuts=39))).run()
    assert seen["calls"] >= 30 and seen["steiner"] > 0, seen


def test_slow_path_without_a_valid_fan_is_the_reference(monkeypatch):
    """A piece left without an ear whose fans are all invalid (B's face around a smaller box
    touching it, A's corner on B's diagonal: the polygon touches itself there) is finished by
    clipping the ear only that corner blocked; the compiled slow path (`_finish_piece`) gives the
    reference's triangles and Steiner vertices, and the union is valid."""
    import millsim.boolean as mb
    from millsim.geometry.check import check

    seen = compare_triangulations(monkeypatch)
    a, b = Mesh.box([2.0, 1, 1], [3.0, 2, 2]), Mesh.box([0.0, 0, 0], [2.0, 2, 2])
    assert check(mb.union(a, b)).is_valid
    assert seen["calls"] >= 1


def test_compiled_subdivide_is_the_python_reference(monkeypatch):
    """subdivide (all faces traced in one compiled pass) gives subdivide_reference's pieces
    exactly: the same polygons in the same order, the same faces and planes (rows, positions,
    motions), on the pieces of real cuts (the demo job's: raster coincidences, Steiner
    fallbacks, faces with closed curves inside them)."""
    import dataclasses
    import os

    from millsim.engine import retriangulate

    from millsim.engine import pipeline as engine
    from millsim.job.config import load_job
    from millsim.milling.simulation import Simulation

    seen = {"calls": 0, "pieces": 0}
    monkeypatch.setattr(warmup, "_fusing", False)  # the Boolean's stages one by one, each called from Python
    compiled = retriangulate.subdivide

    def both(side, vertices, faces, et, vbase, cr, cross_base, seqs, point_xyz, motion):
        hit, want, curves = retriangulate.subdivide_reference(side, vertices, faces, et, vbase, cr, cross_base, seqs,
                                                              point_xyz, motion)
        got = compiled(side, vertices, faces, et, vbase, cr, cross_base, seqs, point_xyz, motion)
        assert np.array_equal(hit, got.hit) and curves == got.curve_edges
        listed = got.as_list()
        assert len(listed) == len(want)
        for (wp, wplane, wf), (gp, gplane, gf) in zip(want, listed):
            assert wp == gp and wf == gf
            assert wplane.index == gplane.index and wplane.scale == gplane.scale
            for name in ("pos", "d_eps", "d_tau"):
                assert np.array_equal(getattr(wplane, name), getattr(gplane, name))
        seen["calls"] += 1
        seen["pieces"] += len(want)
        return got

    with_loops = retriangulate._with_loop_faces

    def counted(pieces, loops, *rest):
        seen["loop faces"] = seen.get("loop faces", 0) + len(loops)
        return with_loops(pieces, loops, *rest)

    monkeypatch.setattr(engine, "subdivide", both)
    monkeypatch.setattr(retriangulate, "_with_loop_faces", counted)
    job = load_job(os.path.join(os.path.dirname(__file__), "..", "configs", "demo.yaml"))
    Simulation(dataclasses.replace(job, simulation=dataclasses.replace(job.simulation, max_cuts=39))).run()
    assert seen["calls"] >= 60 and seen["pieces"] > 1000 and seen.get("loop faces", 0) > 0, seen


def test_piece_labels_kernel_matches_the_reference(monkeypatch):
    """label_parts (parts and pieces labelled in one kernel call, _label_kernel, or in two when a
    part waits for a ray query) gives label_parts_reference's labels (numpy), face for face and
    piece for piece, on the demo's cuts and on general Booleans (a part no label reaches, classified by a ray query,
    included: the sphere inside the large box)."""
    import dataclasses
    import os

    import millsim.boolean as mb
    from millsim.engine import classify
    from millsim.job.config import load_job
    from millsim.milling.simulation import Simulation

    seen = {"calls": 0, "pieces": 0}
    monkeypatch.setattr(warmup, "_fusing", False)  # the Boolean's stages one by one, each called from Python
    compiled = classify.label_parts

    def both(*args):
        want = classify.label_parts_reference(*args)
        got = compiled(*args)
        assert np.array_equal(want[0], got[0]) and np.array_equal(want[1], got[1])
        seen["calls"] += 1
        seen["pieces"] += len(got[1])
        return got

    monkeypatch.setattr(classify, "label_parts", both)
    job = load_job(os.path.join(os.path.dirname(__file__), "..", "configs", "demo.yaml"))
    Simulation(dataclasses.replace(job, simulation=dataclasses.replace(job.simulation, max_cuts=39))).run()
    a = Mesh.from_trimesh(trimesh.creation.icosphere(3, 1.0))
    for b in (a.transformed(translation=(0.3, 0.2, 0.1)), Mesh.box((0, 0, 0), (2, 2, 2)),
              Mesh.box((-3, -3, -3), (3, 3, 3))):
        for op in (mb.union, mb.intersection, mb.difference):
            op(a, b)
    assert seen["calls"] >= 60 and seen["pieces"] > 1000, seen


def test_label_propagation_kernel_matches_a_breadth_first_search():
    """classify._propagate (labels flip across every curve side) against a plain BFS on random
    piece graphs, consistent (a tree with extra edges of the right parity) and contradictory."""
    from collections import deque

    from millsim.engine.classify import _propagate

    rng = np.random.default_rng(7)
    for trial in range(200):
        n = int(rng.integers(2, 30))
        parity = np.zeros(n, dtype=np.int64)
        p, q = [], []
        for v in range(1, n):
            p.append(int(rng.integers(0, v)))
            q.append(v)
            parity[v] = 1 - parity[p[-1]]
        for _ in range(int(rng.integers(0, n))):
            a, b = (int(x) for x in rng.integers(0, n, 2))
            if a != b and (parity[a] != parity[b] or trial % 3 == 0):
                p.append(a)
                q.append(b)
        # a spanning tree whose edges all flip the label, plus extra edges (of either parity
        # every third trial: then the labels may contradict)
        label = np.full(n, -1, dtype=np.int8)
        seeds = rng.choice(n, size=int(rng.integers(1, 3)), replace=False)
        label[seeds] = parity[seeds]
        want = label.astype(int).tolist()
        consistent = all(parity[a] != parity[b] for a, b in zip(p, q))
        queue = deque(int(s) for s in seeds)
        adj = {}
        for a, b in zip(p, q):
            adj.setdefault(a, []).append(b)
            adj.setdefault(b, []).append(a)
        while queue:
            x = queue.popleft()
            for y in adj.get(x, []):
                if want[y] < 0:
                    want[y] = 1 - want[x]
                    queue.append(y)
        got = label.copy()
        problem = _propagate(got, np.array(p, dtype=np.int64), np.array(q, dtype=np.int64))
        if consistent:
            assert problem == -1 and got.tolist() == want
        else:
            assert problem >= 0


def test_edge_registry_is_a_set():
    """triangulate's registry (an open-addressing hash set in an array) answers as a Python set
    through inserts of new and repeated keys, up to the room it was made with."""
    from millsim.engine.triangulate import _register, _registered, new_edge_registry
    from millsim.compile.jit import njit

    @njit(cache=False)
    def run(table, adds, asks):
        for k in adds:
            _register(table, k)
        out = np.zeros(len(asks), dtype=np.bool_)
        for i in range(len(asks)):
            out[i] = _registered(table, asks[i])
        return out

    rng = np.random.default_rng(2)
    for size in (0, 5, 300):
        start = rng.integers(0, 1 << 40, size)
        adds = np.concatenate([rng.integers(0, 1 << 40, 2 * size + 3), start[: size // 2]])
        table = new_edge_registry(start, np.int64(len(adds)))
        asks = np.concatenate([start, adds, rng.integers(0, 1 << 40, 500)])
        want = set(start.tolist()) | set(adds.tolist())
        assert np.array_equal(run(table, adds, asks), np.array([k in want for k in asks.tolist()]))
