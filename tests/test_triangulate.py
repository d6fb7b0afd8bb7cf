"""Ear clipping in the perturbed plane: the compiled kernel against the Python reference."""
import numpy as np
import pytest

from millsim.boolean.triangulate import PerturbedPlane, ear_clip, ear_clip_fast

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


def test_batched_triangulation_is_the_per_piece_reference(monkeypatch):
    """triangulate_pieces (one compiled pass over all pieces, slow path for pieces left without
    an ear) gives the per-piece reference's triangles, owners and Steiner vertices exactly, on
    the pieces of real cuts: the demo job's, which include Steiner fallbacks and the
    coincidences of collinear raster pieces."""
    import copy
    import dataclasses
    import os

    from millsim.boolean import engine, retriangulate
    from millsim.config import load_job
    from millsim.sim import Simulation

    seen = {"calls": 0, "steiner": 0}
    batched = retriangulate.triangulate_pieces

    def both(piece_lists, points, motion):
        want = retriangulate.triangulate_pieces_reference(copy.deepcopy(piece_lists), points, motion)
        got = batched(piece_lists, points, motion)
        for (wt, wo), (gt, go) in zip(want[:-1], got[:-1]):
            assert np.array_equal(wt, gt) and np.array_equal(wo, go)
        assert np.array_equal(want[-1], got[-1])
        seen["calls"] += 1
        seen["steiner"] += len(got[-1])
        return got

    monkeypatch.setattr(engine, "triangulate_pieces", both)
    job = load_job(os.path.join(os.path.dirname(__file__), "..", "configs", "demo.yaml"))
    Simulation(dataclasses.replace(job, simulation=dataclasses.replace(job.simulation, max_cuts=39))).run()
    assert seen["calls"] >= 30 and seen["steiner"] > 0, seen
