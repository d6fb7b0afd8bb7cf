"""Stage 1-2: the common space of two meshes and an octree over it giving candidate face pairs.

Seed paper section 2.1.1: only triangles that overlap AABB(A) n AABB(B) take part, and an octree
of that box (leaves of about `LEAF_SIZE` triangles, depth at most `MAX_DEPTH`) yields each pair of
triangles whose boxes overlap exactly once. Boxes are closed and the tests exact: a perturbed
contact between touching boxes is still found, so the box need not be grown by a tolerance.
The octree itself lives in `millsim.geometry.spatial` (the checker uses it too).
"""
import numpy as np

from millsim.compile.jit import njit
from millsim.geometry.spatial import (
    LEAF_SIZE,
    MAX_DEPTH,
    _face_boxes,
    common_space_pairs,
    octree_pairs,
)


def face_boxes(vertices: np.ndarray, faces: np.ndarray):
    """(m, 3) lower and (m, 3) upper corners of each face's axis-aligned box."""
    lo = np.empty((len(faces), 3))
    hi = np.empty((len(faces), 3))
    _face_boxes(np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int64), lo, hi)
    return lo, hi


def candidate_pairs(lo_a, hi_a, lo_b, hi_b, leaf_size=LEAF_SIZE, max_depth=MAX_DEPTH) -> np.ndarray:
    """(k, 2) int64 pairs (face of A, face of B) whose closed boxes overlap, each pair once.

    lo_a, hi_a : (ma, 3) float64 face boxes of A;  lo_b, hi_b : (mb, 3) of B
    """
    return octree_pairs(lo_a, hi_a, lo_b, hi_b, leaf_size, max_depth)


@njit(shared=True)
def mesh_pairs(va, fa, vb, fb, leaf_size, max_depth):
    """`candidate_pairs` of two meshes' faces, their boxes computed here: the stages 1-2 in one
    call. va, vb : (n, 3) float64;  fa, fb : (m, 3) int64. Returns (k, 2) int64 pairs."""
    lo_a = np.empty((fa.shape[0], 3))
    hi_a = np.empty((fa.shape[0], 3))
    lo_b = np.empty((fb.shape[0], 3))
    hi_b = np.empty((fb.shape[0], 3))
    _face_boxes(va, fa, lo_a, hi_a)
    _face_boxes(vb, fb, lo_b, hi_b)
    return common_space_pairs(lo_a, hi_a, lo_b, hi_b, leaf_size, max_depth)
