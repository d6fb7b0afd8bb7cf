"""Mesh connectivity without global tables: edge keys, half-edge checks, vertex -> face lists.

An undirected edge is named by the key lo * n + hi of its two vertex ids (lo < hi, n the vertex
count), so stages that only touch the faces near an intersection never build a table of the
whole mesh. The kernels are O(n) counting passes.
"""
import numpy as np

from millsim.compile.jit import leaf, njit
from millsim.geometry.check import _find  # the one compiled union-find root finder


class EdgeKeys:
    """Edge naming for a mesh with `n_vertices` vertices.

    faces : (m, 3) int64
    """

    def __init__(self, faces: np.ndarray, n_vertices: int):
        self.faces = faces
        self.n = np.int64(max(n_vertices, 1))

    def face_edge(self, f, i):
        """Key of the edge from corner i to corner i + 1 of face(s) f."""
        a = self.faces[f, i]
        b = self.faces[f, (np.asarray(i) + 1) % 3]
        return np.minimum(a, b) * self.n + np.maximum(a, b)

    def ends(self, key):
        """(lo, hi) vertex ids of edge key(s)."""
        return key // self.n, key % self.n


@njit
def vertex_faces(faces, n_vertices):
    """CSR lists of the faces around each vertex: start (n + 1,), items (3m,)."""
    count = np.zeros(n_vertices + 1, dtype=np.int64)
    for f in range(faces.shape[0]):
        for k in range(3):
            count[faces[f, k] + 1] += 1
    for v in range(n_vertices):
        count[v + 1] += count[v]
    fill = count[:-1].copy()
    items = np.empty(3 * faces.shape[0], dtype=np.int64)
    for f in range(faces.shape[0]):
        for k in range(3):
            v = faces[f, k]
            items[fill[v]] = f
            fill[v] += 1
    return count, items


@njit(shared=True)
def outgoing_half_edges(faces, n_vertices):
    """CSR lists of the half-edges leaving each vertex: start (n + 1,), slot (3m,) with half-edge
    3 f + k running from corner k of face f to corner k + 1 (a counting sort, O(n + m))."""
    m = faces.shape[0]
    start = np.zeros(n_vertices + 1, dtype=np.int64)
    for f in range(m):
        for k in range(3):
            start[faces[f, k] + 1] += 1
    for v in range(n_vertices):
        start[v + 1] += start[v]
    fill = start[:-1].copy()
    slot = np.empty(3 * m, dtype=np.int64)
    for f in range(m):
        for k in range(3):
            u = faces[f, k]
            slot[fill[u]] = 3 * f + k
            fill[u] += 1
    return start, slot


@njit
def half_edge_status(faces, n_vertices):
    """0 if every directed edge appears once and its twin once; else 1 (a directed edge
    repeats) or 2 (a half-edge has no twin), with the count of offending half-edges."""
    m = faces.shape[0]
    start, slot = outgoing_half_edges(faces, n_vertices)
    ends = np.empty(3 * m, dtype=np.int64)  # the half-edges leaving each vertex, by end vertex
    for j in range(3 * m):
        ends[j] = faces[slot[j] // 3, (slot[j] % 3 + 1) % 3]
    repeats = 0
    missing = 0
    for f in range(m):
        for k in range(3):
            u = faces[f, k]
            v = faces[f, (k + 1) % 3]
            same = 0
            for j in range(start[u], start[u + 1]):
                if ends[j] == v:
                    same += 1
            twin = 0
            for j in range(start[v], start[v + 1]):
                if ends[j] == u:
                    twin += 1
            if same > 1:
                repeats += 1
            if twin != 1:
                missing += 1
    if repeats:
        return 1, repeats
    if missing:
        return 2, missing
    return 0, 0


@njit
def vertex_components(faces, n_vertices, use_face):
    """Union-find of vertices joined by the faces with use_face[f]; returns root per vertex."""
    parent = np.arange(n_vertices)
    join_faces(parent, faces, 0, use_face)
    for v in range(n_vertices):
        parent[v] = _find(parent, v)
    return parent


@leaf
def join_faces(parent, faces, offset, use_face):
    """Union-find `parent`: join the corners (vertex ids minus `offset`) of each face f with
    use_face[f], the first corner's root becoming the others'."""
    for f in range(faces.shape[0]):
        if not use_face[f]:
            continue
        a = _find(parent, faces[f, 0] - offset)
        for k in (1, 2):
            b = _find(parent, faces[f, k] - offset)
            if a != b:
                parent[b] = a
