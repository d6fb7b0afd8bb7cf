"""Stress tests of the octree of candidate pairs (millsim.geometry.spatial; issue 33, where a
crowded leaf asked for a pair buffer of the square of its boxes, 225 GB).

Meshes built to crowd a leaf: cut detail concentrated in one octant of a stock (the issue's
case), tens of thousands of coplanar slivers inside one cell of the depth limit, a fan of long
faces through one point, a stock face split into 100,000 strips. Their pairs are checked against
brute force on samples of boxes (the partners the index gives a box are those brute force does),
and the kernel's memory is bounded by the sizes of the buffers it allocated (its own figures,
`spatial.octree_stats`), never by timing. The octree's inner kernels (a crowded leaf's sweep and
its axis, the straddle counts, the growing buffer) are checked against the references in
tests/naive.py through small test-only kernels.
"""
import numpy as np
import pytest

import naive
from millsim.engine import candidates
from millsim.geometry import spatial
from millsim.compile.jit import njit

rng = np.random.default_rng(33)

#: A leaf tested pairwise holds at most this many pairs of boxes (`_octree_pairs`' crowded rule).
CROWDED_PAIRS = spatial.CROWDED * spatial.LEAF_SIZE ** 2 // 4


# ------------------------------------------------------------------ test-only entries


@njit
def _pool_of(a_ids, b_ids):
    pool = np.empty(len(a_ids) + len(b_ids), dtype=np.int64)
    for i in range(len(a_ids)):
        pool[i] = a_ids[i]
    for j in range(len(b_ids)):
        pool[len(a_ids) + j] = b_ids[j]
    return pool


@njit
def sweep_leaf(alo, ahi, a_ids, blo, bhi, b_ids, lo, hi, root_hi, ordered, rows):
    """`_sweep_leaf` on one leaf, its buffer starting with `rows` rows: (pairs, final rows)."""
    pool = _pool_of(a_ids, b_ids)
    out = np.empty((rows, 2), dtype=np.int64)
    stats = np.zeros(spatial.N_STATS, dtype=np.int64)
    out, n = spatial._sweep_leaf(alo, ahi, pool, 0, len(a_ids), blo, bhi, len(a_ids), len(b_ids), lo, hi, root_hi,
                                 out, 0, ordered, stats)
    return out[:n].copy(), out.shape[0]


@njit
def leaf_axis(alo, ahi, a_ids, blo, bhi, b_ids, lo, hi, ordered):
    return spatial._leaf_axis(alo, ahi, _pool_of(a_ids, b_ids), 0, len(a_ids), blo, bhi, len(a_ids), len(b_ids),
                              lo, hi, ordered)


@njit
def straddles(lo, hi, ids, mid, split):
    counts = np.zeros(3, dtype=np.int64)
    spatial._straddles(lo, hi, ids, 0, len(ids), mid, split, counts)
    return counts


@njit
def grown_rows(out, n, more):
    return spatial._grown_rows(out, n, more)


# ------------------------------------------------------------------ helpers


def as_set(pairs):
    found = {tuple(p) for p in np.asarray(pairs).tolist()}
    assert len(found) == len(pairs), "every pair exactly once"
    return found


def random_boxes(n, spread=10.0, size=1.5):
    lo = rng.uniform(0, spread, (n, 3))
    hi = lo + rng.uniform(0, size, (n, 3)) * (rng.random((n, 1)) < 0.9)  # a tenth are points
    long = rng.random(n) < 0.05  # and some are long on one axis
    hi[long, rng.integers(0, 3, long.sum())] += spread
    return lo, hi


def assert_partners(pairs, lo, hi, lo_b=None, hi_b=None, samples=100, must=()):
    """The pairs are distinct (and i < j within one set); for a sample of boxes of each side
    (and the boxes `must`), the partners the pairs give are the brute-force ones."""
    pairs = np.asarray(pairs)
    within = lo_b is None
    width = len(lo) if within else len(lo_b)
    keys = np.sort(pairs[:, 0] * width + pairs[:, 1])
    assert not np.any(keys[1:] == keys[:-1]), "a pair twice"
    if within:
        assert np.all(pairs[:, 0] < pairs[:, 1])
    sides = [(0, lo, hi, lo_b, hi_b)] if within else [(0, lo, hi, lo_b, hi_b), (1, lo_b, hi_b, lo, hi)]
    for column, l, h, other_lo, other_hi in sides:
        sample = np.union1d(rng.choice(len(l), min(samples, len(l)), replace=False), np.asarray(must, dtype=np.int64))
        partners = {int(i): set() for i in sample}
        for i, j in pairs[np.isin(pairs[:, column], sample)][:, [column, 1 - column]].tolist():
            partners[i].add(j)
        if within:
            for j, i in pairs[np.isin(pairs[:, 1], sample)].tolist():
                partners[i].add(j)
        for i in sample:
            assert partners[int(i)] == naive.box_partners(l, h, int(i), other_lo, other_hi), f"box {i}"


def assert_linear_memory(stats, boxes, pairs):
    """The buffers the kernel allocated, against the boxes it took and the pairs it found: the
    pair buffer at most doubles past what it holds (plus the open boxes of a sweep and one
    pairwise leaf's reserve); the pool holds the ids of the nodes on one path from the root
    (at most MAX_DEPTH + 1 of them, each with 1.5 copies of a box when the 90 % rule would have
    kept it whole), doubled as it grows; a sweep's scratch is at most eight entries a box. Against what
    pairwise tests of the crowded leaves asked for: boxes^2 rows."""
    assert stats[spatial.STAT_OUT_ROWS] <= 2 * pairs + 3 * boxes + 2 * CROWDED_PAIRS + 1024
    assert stats[spatial.STAT_POOL] <= 2 * (spatial.MAX_DEPTH + 1) * 2 * boxes + 2048
    assert stats[spatial.STAT_SWEEP_SCRATCH] <= 8 * boxes


def same_pairs(p, q, width):
    return len(p) == len(q) and np.array_equal(np.sort(p[:, 0] * width + p[:, 1]), np.sort(q[:, 0] * width + q[:, 1]))


def run_both(lo, hi, lo_b=None, hi_b=None):
    """The pairs and figures of the octree as its users call it, with the public entries'
    pairs checked to be the same set; and the boxes it took (one set paired with itself is
    held once)."""
    if lo_b is None:
        pairs, stats = spatial.octree_stats(lo, hi)
        assert same_pairs(spatial.box_pairs(lo, hi), pairs, len(lo))
        return pairs, stats, len(lo)
    pairs, stats = spatial.octree_stats(lo, hi, lo_b, hi_b)
    assert np.array_equal(candidates.candidate_pairs(lo, hi, lo_b, hi_b), pairs)
    return pairs, stats, len(lo) + len(lo_b)


def box_mesh(lo, hi):
    """The 12 triangles of the box [lo, hi]."""
    from millsim.geometry.mesh import Mesh

    mesh = Mesh.box(lo, hi)
    return np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64)


def joined(*parts):
    vertices, faces, base = [], [], 0
    for v, f in parts:
        vertices.append(v)
        faces.append(f + base)
        base += len(v)
    return np.concatenate(vertices), np.concatenate(faces)


def grid_surface(x0, x1, y0, y1, n, height):
    """A height field z = height(x, y) over [x0, x1] x [y0, y1], n x n squares of two triangles."""
    x, y = np.meshgrid(np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1), indexing="ij")
    vertices = np.stack([x.ravel(), y.ravel(), height(x, y).ravel()], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return vertices, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


# ------------------------------------------------------------------ the inner kernels


@pytest.mark.parametrize("ordered", [True, False])
def test_sweep_leaf_matches_brute_force(ordered):
    """A crowded leaf's sweep gives the pairs its cell owns, each once, into a buffer grown from
    one row; on cells inside the boxes' space, and at the root's upper faces."""
    for trial in range(8):
        lo, hi = random_boxes(100)
        lo_b, hi_b = (lo, hi) if ordered else random_boxes(80)
        root_lo = np.maximum(lo.min(axis=0), lo_b.min(axis=0))
        root_hi = np.minimum(hi.max(axis=0), hi_b.max(axis=0))
        cell_lo = root_lo + rng.uniform(0, 0.5, 3) * (root_hi - root_lo)
        cell_hi = cell_lo + rng.uniform(0.1, 0.6, 3) * (root_hi - root_lo)
        top = rng.random(3) < 0.3  # some cells reach the root's upper faces
        cell_hi = np.where(top | (cell_hi > root_hi), root_hi, cell_hi)
        if trial % 4 == 0:
            cell_hi[2] = cell_lo[2]  # a flat cell
        a_ids = np.flatnonzero(np.all((lo <= cell_hi) & (hi >= cell_lo), axis=1))
        b_ids = a_ids if ordered else np.flatnonzero(np.all((lo_b <= cell_hi) & (hi_b >= cell_lo), axis=1))
        got, rows = sweep_leaf(lo, hi, a_ids, lo_b, hi_b, b_ids, cell_lo, cell_hi, root_hi, ordered, 1)
        want = naive.leaf_pairs(lo, hi, a_ids, lo_b, hi_b, b_ids, cell_lo, cell_hi, root_hi, ordered)
        assert as_set(got) == want
        assert rows <= 3 * (len(got) + len(a_ids) + len(b_ids)) + 1


@pytest.mark.parametrize("ordered", [True, False])
def test_leaf_axis_has_the_fewest_overlaps(ordered):
    """The sweep's axis is one where the fewest pairs of the leaf's boxes overlap: not the axis
    across a plane of coplanar boxes (they cover none of it, and all overlap there)."""
    for trial in range(20):
        lo, hi = random_boxes(60)
        if trial % 3 == 0:  # coplanar boxes: all at z = 5
            lo[:, 2] = hi[:, 2] = 5.0
        cell_lo = rng.uniform(0, 4, 3)
        cell_hi = cell_lo + rng.uniform(0.5, 6, 3)
        if trial % 5 == 1:
            flat = rng.integers(0, 3)
            cell_hi[flat] = cell_lo[flat]  # an axis without extent is never chosen
        if trial % 3 == 0:
            cell_lo[2], cell_hi[2] = 4.0, 6.0
        a_ids = np.flatnonzero(np.all((lo <= cell_hi) & (hi >= cell_lo), axis=1))
        b_ids = a_ids if ordered else a_ids[::2]
        counts = naive.leaf_axis_overlaps(lo, hi, a_ids, lo, hi, b_ids, cell_lo, cell_hi)
        axis = leaf_axis(lo, hi, a_ids, lo, hi, b_ids, cell_lo, cell_hi, ordered)
        assert counts[axis] == min(c for c in counts if c is not None)
        if trial % 3 == 0 and len(a_ids) > 3:
            assert axis != 2


def test_straddles_match_brute_force():
    lo, hi = random_boxes(300)
    for _ in range(10):
        mid = rng.uniform(0, 10, 3)
        split = rng.random(3) < 0.7
        ids = rng.choice(300, 200, replace=False)
        assert straddles(lo, hi, ids, mid, split).tolist() == naive.straddles(lo, hi, ids, mid, split)


def test_grown_rows_keeps_the_rows():
    out = rng.integers(0, 100, (10, 2))
    grown = grown_rows(out, 7, 5)
    assert grown.shape == (25, 2) and np.array_equal(grown[:7], out[:7])


@pytest.mark.parametrize("adaptive", [True, False])
@pytest.mark.parametrize("leaf_size, max_depth", [(1, 10), (2, 3), (8, 0), (48, 10)])
def test_octree_sweeps_match_brute_force(adaptive, leaf_size, max_depth):
    """With tiny leaves, shallow trees or none (the root a leaf), crowded leaves are swept and
    crowded nodes split past the 90 % rule: the pairs are still brute force's, each once."""
    lo, hi = random_boxes(400)
    lo[:120] = rng.uniform(4, 4.3, (120, 3))  # a cluster in one cell
    hi[:120] = lo[:120] + rng.uniform(0, 0.02, (120, 3))
    lo_b, hi_b = random_boxes(250)
    pairs, stats = spatial.octree_stats(lo, hi, leaf_size=leaf_size, max_depth=max_depth, adaptive=adaptive)
    assert as_set(pairs) == naive.box_pairs(lo, hi)
    between, stats_b = spatial.octree_stats(lo, hi, lo_b, hi_b, leaf_size=leaf_size, max_depth=max_depth,
                                            adaptive=adaptive)
    assert as_set(between) == naive.box_pairs(lo, hi, lo_b, hi_b)
    if leaf_size <= 8:
        assert stats[spatial.STAT_SWEPT] > 0 and stats_b[spatial.STAT_SWEPT] > 0


# ------------------------------------------------------------------ meshes that crowd a leaf


def test_cut_detail_in_one_octant():
    """Issue 33's case: a stock whose cut detail (39,200 small faces) lies in one octant. Every
    split keeps 90 % of the boxes in one child, which made the root a leaf of 39,212 boxes and
    asked for 39,212^2 rows (24.6 GB); now such crowded nodes are split."""
    detail = grid_surface(5, 45, 5, 45, 140, lambda x, y: -7.5 + np.sin(x) * np.cos(y))
    vertices, faces = joined(box_mesh([0, 0, -10], [100, 100, 0]), detail)
    lo, hi = spatial.triangle_boxes(vertices, faces)
    pairs, stats, boxes = run_both(lo, hi)
    assert stats[spatial.STAT_SPLIT_CROWDED] > 0
    assert_linear_memory(stats, boxes, len(pairs))
    assert_partners(pairs, lo, hi, must=range(12))
    # the Boolean's octree, against the same mesh moved by a fraction of a face
    lo_b, hi_b = lo + 0.1, hi + 0.1
    pairs, stats, boxes = run_both(lo, hi, lo_b, hi_b)
    assert stats[spatial.STAT_SPLIT_CROWDED] > 0
    assert_linear_memory(stats, boxes, len(pairs))
    assert_partners(pairs, lo, hi, lo_b, hi_b, must=range(12))


def test_coplanar_slivers_crowded_below_the_depth_limit():
    """30,000 slivers in the stock's top plane, all inside one cell of the depth limit (0.03 mm
    of a 100 mm stock): the leaf cannot split and is swept."""
    n = 30_000
    x = 50 + np.linspace(0, 0.03, n + 1)
    bottom = np.stack([x, np.full(n + 1, 50.0), np.zeros(n + 1)], axis=1)
    top = np.stack([x, np.full(n + 1, 50.03), np.zeros(n + 1)], axis=1)
    i = np.arange(n)
    slivers = np.concatenate([bottom, top]), np.stack([i, i + 1, n + 1 + i], axis=1)
    vertices, faces = joined(box_mesh([0, 0, -10], [100, 100, 0]), slivers)
    lo, hi = spatial.triangle_boxes(vertices, faces)
    pairs, stats, boxes = run_both(lo, hi)
    assert stats[spatial.STAT_SWEPT] > 0
    assert_linear_memory(stats, boxes, len(pairs))
    assert_partners(pairs, lo, hi, must=range(12))
    lo_b, hi_b = lo.copy(), hi.copy()
    lo_b[:, 0] += 1e-7
    hi_b[:, 0] += 1e-7
    pairs, stats, boxes = run_both(lo, hi, lo_b, hi_b)
    assert stats[spatial.STAT_SWEPT] > 0
    assert_linear_memory(stats, boxes, len(pairs))
    assert_partners(pairs, lo, hi, lo_b, hi_b, must=range(12))


def test_fan_of_long_faces_through_one_point():
    """1,500 long faces around one point (a disc of radius 50 as a fan) in a stock of small
    faces: every two fan faces' boxes overlap, so those pairs are all there, and the buffers
    stay within twice the pairs."""
    k = 1500
    angle = np.linspace(0, 2 * np.pi, k, endpoint=False)
    rim = np.stack([50 + 50 * np.cos(angle), 50 + 50 * np.sin(angle), np.full(k, -5.0)], axis=1)
    fan = np.concatenate([[[50.0, 50.0, -5.0]], rim]), np.stack([np.zeros(k, int), 1 + np.arange(k),
                                                                 1 + (np.arange(k) + 1) % k], axis=1)
    floor = grid_surface(0, 100, 0, 100, 60, lambda x, y: -6 + 0.5 * np.sin(x / 7) * np.sin(y / 5))
    vertices, faces = joined(fan, floor)
    lo, hi = spatial.triangle_boxes(vertices, faces)
    pairs, stats, boxes = run_both(lo, hi)
    fan_pairs = pairs[pairs[:, 1] < k]
    assert len(fan_pairs) == k * (k - 1) // 2
    assert_linear_memory(stats, boxes, len(pairs))
    assert_partners(pairs, lo, hi, samples=40, must=[0, k // 2, k - 1])
    lo_b, hi_b = lo[:k] + [0.01, 0.01, 0], hi[:k] + [0.01, 0.01, 0]  # the fan against itself moved
    pairs, stats, boxes = run_both(lo, hi, lo_b, hi_b)
    want = np.argwhere(np.all((lo[:k, None] <= hi_b[None]) & (lo_b[None] <= hi[:k, None]), axis=2))
    assert same_pairs(pairs[pairs[:, 0] < k], want, k)
    assert_linear_memory(stats, boxes, len(pairs))
    assert_partners(pairs, lo, hi, lo_b, hi_b, samples=40)


def test_stock_face_split_into_100000_strips():
    """The top face of a stock split into 100,000 strips along x (200,000 triangles, each as
    long as the stock): a split along x copies every strip, so the octrees do not split there
    (both: the check's as it adapts, the Boolean's in crowded nodes) and leaves stay linear."""
    n = 100_000
    y = np.linspace(0, 100, n + 1)
    corners = [np.stack([np.full(n + 1, x), y, np.zeros(n + 1)], axis=1) for x in (0.0, 100.0)]
    i = np.arange(n)
    a, b, c, d = i, n + 1 + i, n + 2 + i, i + 1
    strips = np.concatenate(corners), np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    vertices, faces = joined(box_mesh([0, 0, -10], [100, 100, 0]), strips)
    lo, hi = spatial.triangle_boxes(vertices, faces)
    pairs, stats, boxes = run_both(lo, hi)
    assert_linear_memory(stats, boxes, len(pairs))
    assert stats[spatial.STAT_LEAF_TESTS] <= 40 * len(lo)
    assert_partners(pairs, lo, hi, samples=40, must=[0, 12, 12 + n, 12 + 2 * n - 1])
    lo_b, hi_b = lo.copy(), hi.copy()  # against the strips moved by half a strip
    lo_b[:, 1] += 5e-4
    hi_b[:, 1] += 5e-4
    pairs, stats, boxes = run_both(lo, hi, lo_b, hi_b)
    assert_linear_memory(stats, boxes, len(pairs))
    assert stats[spatial.STAT_LEAF_TESTS] <= 40 * boxes
    assert_partners(pairs, lo, hi, lo_b, hi_b, samples=40)
