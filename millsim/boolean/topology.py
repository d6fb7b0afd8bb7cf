"""Edge tables of a triangle mesh: undirected edges, the edges of each face, the faces of each edge."""
from dataclasses import dataclass

import numpy as np


@dataclass
class EdgeTable:
    """edges      : (E, 2) int64, vertex ids, edges[e, 0] < edges[e, 1]
    face_edges : (m, 3) int64, face_edges[f, i] is the edge from corner i to corner i + 1
    edge_faces : (E, 2) int64, the face on which the edge runs edges[e,0] -> edges[e,1], then the other
    """

    edges: np.ndarray
    face_edges: np.ndarray
    edge_faces: np.ndarray


def edge_table(faces: np.ndarray, n_vertices: int) -> EdgeTable:
    """Build the edge table of a closed, oriented mesh (each undirected edge on exactly two faces).

    faces : (m, 3) int64
    """
    m = len(faces)
    start = faces.reshape(-1)
    end = np.roll(faces, -1, axis=1).reshape(-1)
    lo = np.minimum(start, end)
    hi = np.maximum(start, end)
    key = lo * np.int64(n_vertices) + hi
    unique, inverse = np.unique(key, return_inverse=True)
    edges = np.stack([unique // n_vertices, unique % n_vertices], axis=1).astype(np.int64)
    face_edges = inverse.reshape(m, 3).astype(np.int64)
    edge_faces = np.full((len(unique), 2), -1, dtype=np.int64)
    forward = start < end
    face_of = np.repeat(np.arange(m, dtype=np.int64), 3)
    edge_faces[inverse[forward], 0] = face_of[forward]
    edge_faces[inverse[~forward], 1] = face_of[~forward]
    return EdgeTable(edges, face_edges, edge_faces)
