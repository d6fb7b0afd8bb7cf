"""The workpiece's face grid (millsim/milling/facegrid.py) against a brute-force box search, through
inserts, lazy deletions and the recycling of their entries."""
import numpy as np
import pytest

from millsim.milling.facegrid import FaceGrid, MAX_CELLS


def brute(lo, hi, alive, qlo, qhi):
    hit = alive[:len(lo)] & np.all(lo <= qhi, axis=1) & np.all(hi >= qlo, axis=1)
    return np.flatnonzero(hit)


@pytest.mark.parametrize("seed, cell", [(0, 3.0), (1, 3.0), (2, 3.0), (3, 0.5)])
def test_queries_match_brute_force_through_inserts_and_kills(seed, cell):
    """Both levels and the large set (with cell 0.5 the longest boxes span more than
    LARGE_FACE_CELLS coarse cells), exact queries too."""
    rng = np.random.default_rng(seed)
    origin, top = np.array([0.0, 0.0, -20.0]), np.array([60.0, 40.0, 0.0])
    grid = FaceGrid(origin, top, cell)
    lo = np.zeros((0, 3))
    hi = np.zeros((0, 3))
    alive = np.zeros(0, dtype=bool)
    for step in range(60):
        # new faces: mostly small boxes, some spanning many cells (kept as large faces)
        k = int(rng.integers(1, 80))
        a = rng.uniform(origin, top, (k, 3))
        size = np.where(rng.random((k, 1)) < 0.1, rng.uniform(0, 40, (k, 3)), rng.uniform(0, 4, (k, 3)))
        b = np.minimum(a + size, top)
        ids = np.arange(len(lo), len(lo) + k)
        lo, hi = np.concatenate([lo, a]), np.concatenate([hi, b])
        alive = np.concatenate([alive, np.ones(k, dtype=bool)])
        grid.insert(ids, a, b)
        # kill some live faces (the caller clears the flags, then tells the grid)
        live = np.flatnonzero(alive)
        dead = rng.choice(live, size=min(len(live), int(rng.integers(0, 40))), replace=False)
        alive[dead] = False
        grid.remove(dead)
        for _ in range(5):
            c = rng.uniform(origin - 5, top + 5)
            r = rng.uniform(0, 10, 3)
            got = grid.query(c - r, c + r, alive)
            assert len(np.unique(got)) == len(got)              # each face once
            assert alive[got].all()                              # only live faces
            got = got[np.all(lo[got] <= c + r, axis=1) & np.all(hi[got] >= c - r, axis=1)]
            assert np.array_equal(np.sort(got), brute(lo, hi, alive, c - r, c + r))
            exact = grid.query(c - r, c + r, alive, lo, hi)
            assert np.array_equal(np.sort(exact), brute(lo, hi, alive, c - r, c + r))
        # several boxes at once, some faces left out
        centres = rng.uniform(origin - 5, top + 5, (4, 3))
        radii = rng.uniform(0, 6, (4, 3))
        exclude = rng.choice(len(lo), size=min(len(lo), 30), replace=False)
        want = np.unique(np.concatenate([brute(lo, hi, alive, c - r, c + r) for c, r in zip(centres, radii)]))
        want = np.setdiff1d(want, exclude)
        got = grid.query_many(centres - radii, centres + radii, alive, lo, hi, exclude)
        assert np.array_equal(got, want)
    assert grid.levels[1].used > 0 and (cell > 1 or grid.large)
    # the recycled entries keep the lists near the live faces' size
    assert grid.used < 3 * sum(int(np.prod(np.floor((hi[f] - origin) / grid.cell) - np.floor((lo[f] - origin) / grid.cell) + 1))
                               for f in range(len(lo))) + 1024


def test_a_tiny_cell_over_a_large_stock_is_coarsened():
    grid = FaceGrid(np.zeros(3), np.array([5000.0, 5000.0, 1000.0]), 0.05)
    assert len(grid.head) <= MAX_CELLS and grid.cell > 0.05


def test_compiled_levels_and_cell_ranges_are_the_numpy_ones():
    """facegrid._levels_and_cells (each box's level and cells there, and the entries each level
    needs) against _Level.cells, boxes inside, across and outside the grid, on cell boundaries
    too, short ones, long ones and longer still."""
    from millsim.milling.facegrid import LARGE_FACE_CELLS, _levels_and_cells

    rng = np.random.default_rng(5)
    grid = FaceGrid(np.array([-1.0, 0.0, 2.0]), np.array([40.0, 30.5, 13.0]), 0.5)
    fine, coarse = grid.levels
    lo = np.concatenate([rng.uniform(-3, 42, (300, 3)), np.round(rng.uniform(-1, 30, (100, 3)) * 2) / 2])
    hi = lo + np.where(rng.random((len(lo), 1)) < 0.3, rng.uniform(0, 40, lo.shape), rng.uniform(0, 3, lo.shape))
    level, a, b, need = _levels_and_cells(lo, hi, fine.origin, np.float64(fine.cell), fine.dims,
                                          np.float64(coarse.cell), coarse.dims, LARGE_FACE_CELLS)
    want_level = np.full(len(lo), 2)
    want_need = np.zeros(3, dtype=np.int64)
    for k, grid_level in reversed(list(enumerate(grid.levels))):
        ca, cb = grid_level.cells(lo, hi)
        short = (cb - ca).max(axis=1) < LARGE_FACE_CELLS
        want_level[short] = k
    for k, grid_level in enumerate(grid.levels):
        ca, cb = grid_level.cells(lo, hi)
        mine = want_level == k
        assert np.array_equal(a[mine], ca[mine]) and np.array_equal(b[mine], cb[mine])
        want_need[k] = (cb[mine] - ca[mine] + 1).prod(axis=1).sum()
    want_need[2] = np.count_nonzero(want_level == 2)
    assert np.array_equal(level, want_level) and np.array_equal(need, want_need)
    assert set(level.tolist()) == {0, 1, 2}
