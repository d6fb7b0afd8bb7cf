"""The grid of candidate pairs against brute force over all pairs (tests/naive.py)."""
import threading

import numpy as np
import pytest
import trimesh

import naive
from millsim.errors import InputError
from millsim.geometry import spatial

rng = np.random.default_rng(5)


def random_boxes(kind, n):
    if kind == "uniform":
        lo = rng.uniform(0, 10, (n, 3))
        return lo, lo + rng.uniform(0, 1.5, (n, 3))
    if kind == "integer":  # many boxes that only touch at a face, an edge or a corner
        lo = rng.integers(0, 6, (n, 3)).astype(float)
        return lo, lo + rng.integers(0, 3, (n, 3))
    if kind == "mixed_sizes":  # tiny boxes and a few huge ones: the cell size must adapt
        lo = rng.uniform(0, 100, (n, 3))
        size = 10.0 ** rng.uniform(-3, 0.5, (n, 3))
        size[: n // 20] = rng.uniform(30, 100, (n // 20, 3))
        return lo, lo + size
    if kind == "flat":  # boxes of an axis-aligned face: zero thickness in z
        lo = rng.uniform(0, 10, (n, 3))
        lo[:, 2] = 1.0
        hi = lo + rng.uniform(0, 2, (n, 3))
        hi[:, 2] = 1.0
        return lo, hi
    if kind == "points":  # zero-size boxes, some repeated: also takes the unpacked sort path
        lo = rng.uniform(0, 1, (n, 3))
        lo[n // 2:] = lo[: n - n // 2]
        return lo, lo.copy()
    if kind == "cluster":  # small boxes crowded into one cell of a grid made for larger ones
        lo = rng.uniform(0, 30, (n, 3))
        hi = lo + rng.uniform(0.5, 1.5, (n, 3))
        tiny = n // 3
        lo[:tiny] = rng.uniform(10, 10.5, (tiny, 3))
        hi[:tiny] = lo[:tiny] + rng.uniform(0, 0.05, (tiny, 3))
        return lo, hi
    if kind == "identical":
        lo = np.zeros((n, 3))
        return lo, np.ones((n, 3))
    raise ValueError(kind)


KINDS = ["uniform", "integer", "mixed_sizes", "flat", "points", "cluster", "identical"]


def as_set(pairs):
    pairs = np.asarray(pairs)
    assert pairs.dtype == np.int64 and pairs.ndim == 2 and pairs.shape[1] == 2
    found = {tuple(p) for p in pairs.tolist()}
    assert len(found) == len(pairs), "every pair exactly once"
    return found


@pytest.mark.parametrize("kind", KINDS)
def test_box_pairs_match_brute_force(kind):
    lo, hi = random_boxes(kind, 300)
    pairs = spatial.box_pairs(lo, hi)
    assert np.all(pairs[:, 0] < pairs[:, 1])
    assert as_set(pairs) == naive.box_pairs(lo, hi)


@pytest.mark.parametrize("kind", KINDS)
def test_box_pairs_between_match_brute_force(kind):
    lo_a, hi_a = random_boxes(kind, 200)
    lo_b, hi_b = random_boxes(kind, 150)
    pairs = spatial.box_pairs_between(lo_a, hi_a, lo_b, hi_b)
    assert as_set(pairs) == naive.box_pairs(lo_a, hi_a, lo_b, hi_b)


@pytest.mark.parametrize("kind", KINDS)
def test_sweep_pairs_match_brute_force(kind):
    """The checker's sweep along x: every overlapping pair once, touching boxes and equal lower
    x included; also a set against a subset of itself (the checker's fresh faces)."""
    lo_a, hi_a = random_boxes(kind, 200)
    lo_b, hi_b = random_boxes(kind, 150)
    assert as_set(spatial.sweep_pairs(lo_a, hi_a, lo_b, hi_b)) == naive.box_pairs(lo_a, hi_a, lo_b, hi_b)
    sub = np.arange(0, 200, 3)
    want = {(int(i), int(j)) for i, j in naive.box_pairs(lo_a[sub], hi_a[sub], lo_a, hi_a)}
    assert as_set(spatial.sweep_pairs(lo_a[sub], hi_a[sub], lo_a, hi_a)) == want
    assert len(spatial.sweep_pairs(lo_a[:0], hi_a[:0], lo_b, hi_b)) == 0
    # the kernels' version sorts for itself and sweeps along the axis it chooses: the same
    # pairs, each once, whichever axis that is (the sets stretched along each in turn)
    for axis in range(3):
        stretch = np.ones(3)
        stretch[axis] = 8.0
        pairs = spatial.sweep_pairs_sorting(lo_a * stretch, hi_a * stretch, lo_b * stretch, hi_b * stretch)
        assert len(pairs) == len(as_set(pairs))
        assert as_set(pairs) == naive.box_pairs(lo_a, hi_a, lo_b, hi_b)
    assert len(spatial.sweep_pairs_sorting(lo_a[:0], hi_a[:0], lo_b, hi_b)) == 0


def test_stable_order_is_numpys_stable_argsort():
    rng = np.random.default_rng(5)
    for n in (0, 1, 2, 7, 64, 1000):
        for keys in (rng.uniform(size=n), rng.integers(0, 4, n).astype(np.float64), np.zeros(n)):
            assert np.array_equal(spatial.stable_order(keys), np.argsort(keys, kind="stable"))


@pytest.mark.parametrize("kind", KINDS)
def test_near_boxes_keep_every_box_that_meets_a_query(kind):
    """The grid filter of the checker keeps every box that meets a query box (touching ones
    included), and leaves out boxes far from all of them."""
    lo, hi = random_boxes(kind, 300)
    q_lo, q_hi = lo[::7], hi[::7]
    near = spatial.near_boxes(lo, hi, q_lo, q_hi)
    meets = {i for i, _ in naive.box_pairs(lo, hi, q_lo, q_hi)}
    assert meets <= set(np.flatnonzero(near).tolist())
    far_lo = lo + 1000.0
    assert not spatial.near_boxes(far_lo, far_lo + (hi - lo), q_lo, q_hi).any()
    assert not spatial.near_boxes(lo, hi, q_lo[:0], q_hi[:0]).any()


def test_near_boxes_with_the_grid_capped(monkeypatch):
    """Tiny query boxes spread far apart: the cells grow to keep the grid small, nothing missed."""
    monkeypatch.setattr(spatial, "NEAR_CELLS", 64)
    lo, hi = random_boxes("mixed_sizes", 300)
    near = spatial.near_boxes(lo, hi, lo[::5], hi[::5])
    assert {i for i, _ in naive.box_pairs(lo, hi, lo[::5], hi[::5])} <= set(np.flatnonzero(near).tolist())


@pytest.mark.parametrize("kind", KINDS)
def test_box_pairs_in_two_halves_match_brute_force(kind, monkeypatch):
    """A large set's pairs come from two octrees, one each side of a plane, run on two threads:
    the same pairs, each once (boxes that touch the plane, boxes at it, identical ones)."""
    monkeypatch.setattr(spatial, "PARALLEL_BOXES", 2)
    monkeypatch.setattr("millsim.compile.warmup.cores", lambda: 2)
    lo, hi = random_boxes(kind, 400)
    assert as_set(spatial.box_pairs(lo, hi)) == naive.box_pairs(lo, hi)
    assert as_set(spatial.triangle_pairs(*_grid_mesh())) == naive.box_pairs(*spatial.triangle_boxes(*_grid_mesh()))


def test_box_pairs_in_two_halves_raise_a_side_error(monkeypatch):
    monkeypatch.setattr(spatial, "PARALLEL_BOXES", 2)
    monkeypatch.setattr("millsim.compile.warmup.cores", lambda: 2)
    calls = []

    def failing(*args):
        calls.append(threading.current_thread().name)
        if threading.current_thread().name == "millsim-box-pairs":
            raise MemoryError("the helper's side")
        return np.zeros((0, 2), dtype=np.int64)

    monkeypatch.setattr(spatial, "self_space_pairs", failing)
    lo, hi = random_boxes("uniform", 50)
    with pytest.raises(MemoryError, match="the helper's side"):
        spatial.box_pairs(lo, hi)
    assert len(calls) == 2


def _grid_mesh():
    """A 20 x 20 grid of unit squares in z = 0, two triangles each: faces meet on the plane."""
    n = 21
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="ij")
    vertices = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
            faces += [[a, b, c], [a, c, d]]
    return vertices, np.array(faces, dtype=np.int64)


@pytest.mark.parametrize("kind", ["uniform", "integer", "cluster"])
def test_deep_octrees_with_tiny_leaves(kind, monkeypatch):
    """With tiny leaves the octree splits down to MAX_DEPTH; each pair still comes out once."""
    monkeypatch.setattr(spatial, "LEAF_SIZE", 2)
    lo, hi = random_boxes(kind, 150)
    assert as_set(spatial.box_pairs(lo, hi)) == naive.box_pairs(lo, hi)
    lo_b, hi_b = random_boxes(kind, 100)
    assert as_set(spatial.box_pairs_between(lo, hi, lo_b, hi_b)) == naive.box_pairs(lo, hi, lo_b, hi_b)


def test_between_a_set_and_itself_includes_the_diagonal():
    lo, hi = random_boxes("uniform", 100)
    pairs = as_set(spatial.box_pairs_between(lo, hi, lo, hi))
    within = naive.box_pairs(lo, hi)
    assert pairs == within | {(j, i) for i, j in within} | {(i, i) for i in range(100)}


def test_identical_boxes_that_no_split_separates():
    # 1,024 pairs of identical point boxes spread over the unit cube, plus two at its corners:
    # the octree cannot separate a duplicate and must report each pair once
    lo = rng.uniform(0, 1, (2048, 3))
    lo[0] = 0.0
    lo[1] = 1.0
    lo[1024:] = lo[:1024]
    pairs = spatial.box_pairs(lo, lo)
    assert as_set(pairs) == {(i, i + 1024) for i in range(1024)}


def test_triangle_pairs_on_a_mesh():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    lo, hi = spatial.triangle_boxes(vertices, faces)
    tri = vertices[faces]
    assert np.array_equal(lo, tri.min(axis=1)) and np.array_equal(hi, tri.max(axis=1))
    pairs = as_set(spatial.triangle_pairs(vertices, faces))
    assert pairs == naive.box_pairs(lo, hi)
    # every pair of faces sharing a vertex has overlapping boxes
    adjacent = {(i, j) for i in range(len(faces)) for j in range(i + 1, len(faces))
                if set(faces[i]) & set(faces[j])}
    assert adjacent <= pairs


def test_triangle_pairs_between_two_meshes():
    a = trimesh.creation.icosphere(subdivisions=1)
    b = trimesh.creation.box(extents=(1.2, 1.2, 1.2))
    pairs = as_set(spatial.triangle_pairs_between(a.vertices, a.faces, b.vertices, b.faces))
    lo_a, hi_a = spatial.triangle_boxes(a.vertices, a.faces)
    lo_b, hi_b = spatial.triangle_boxes(b.vertices, b.faces)
    assert pairs == naive.box_pairs(lo_a, hi_a, lo_b, hi_b)


def test_small_and_empty_inputs():
    empty = np.zeros((0, 3))
    one = np.zeros((1, 3))
    assert spatial.box_pairs(empty, empty).shape == (0, 2)
    assert spatial.box_pairs(one, one).shape == (0, 2)
    assert spatial.box_pairs_between(empty, empty, one, one).shape == (0, 2)
    assert as_set(spatial.box_pairs_between(one, one, one, one)) == {(0, 0)}
    assert as_set(spatial.box_pairs(np.zeros((2, 3)), np.ones((2, 3)))) == {(0, 1)}


@pytest.mark.parametrize("lo, hi", [
    (np.zeros((2, 3)), np.ones((3, 3))),
    (np.ones((2, 3)), np.zeros((2, 3))),
    (np.full((2, 3), np.nan), np.ones((2, 3))),
    (np.zeros((2, 3)), np.full((2, 3), np.inf)),
])
def test_bad_boxes_raise(lo, hi):
    with pytest.raises(InputError):
        spatial.box_pairs(lo, hi)
