"""`Mesh`: a closed, outward-oriented triangle mesh with float64 vertices and int64 faces."""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from millsim.errors import InputError


@dataclass(eq=False)
class Mesh:
    """A triangle mesh.

    vertices : (n, 3) float64
    faces    : (m, 3) int64, counter-clockwise seen from outside (outward normals)
    """

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64).reshape(-1, 3)

    # ------------------------------------------------------------------ measures
    @property
    def triangles(self) -> np.ndarray:
        """(m, 3, 3) float64 corner coordinates of every face."""
        return self.vertices[self.faces]

    @property
    def volume(self) -> float:
        """Signed enclosed volume (positive for an outward-oriented closed mesh)."""
        if len(self.faces) == 0:
            return 0.0
        t = self.triangles
        # Shift to a local origin: the divergence sum is then far less sensitive to rounding.
        origin = self.vertices.min(axis=0)
        a, b, c = t[:, 0] - origin, t[:, 1] - origin, t[:, 2] - origin
        return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)

    @property
    def area(self) -> float:
        if len(self.faces) == 0:
            return 0.0
        t = self.triangles
        return float(0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64: min corner, max corner of the vertices in use."""
        if len(self.faces) == 0:
            return np.zeros((2, 3))
        used = self.vertices[np.unique(self.faces)]
        return np.array([used.min(axis=0), used.max(axis=0)])

    @property
    def is_empty(self) -> bool:
        return len(self.faces) == 0

    def __repr__(self) -> str:
        return f"Mesh(vertices={len(self.vertices)}, faces={len(self.faces)})"

    # ------------------------------------------------------------------ constructors
    @classmethod
    def empty(cls) -> "Mesh":
        return cls(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))

    @classmethod
    def box(cls, lo, hi) -> "Mesh":
        """Axis-aligned box from corner `lo` to corner `hi`, 12 triangles."""
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
            raise InputError(f"box needs min < max on every axis, got min={lo.tolist()} max={hi.tolist()}")
        corners = np.array([[(hi if (i >> k) & 1 else lo)[k] for k in range(3)] for i in range(8)])
        faces = np.array([
            [0, 2, 1], [1, 2, 3],  # z = lo
            [4, 5, 6], [5, 7, 6],  # z = hi
            [0, 1, 4], [1, 5, 4],  # y = lo
            [2, 6, 3], [3, 6, 7],  # y = hi
            [0, 4, 2], [2, 4, 6],  # x = lo
            [1, 3, 5], [3, 7, 5],  # x = hi
        ])
        return cls(corners, faces)

    def copy(self) -> "Mesh":
        return Mesh(self.vertices.copy(), self.faces.copy())

    def transformed(self, matrix=None, translation=None) -> "Mesh":
        """A copy with vertices mapped by `v @ matrix.T + translation`; faces flipped if det < 0."""
        v = self.vertices
        f = self.faces
        if matrix is not None:
            matrix = np.asarray(matrix, dtype=np.float64)
            v = v @ matrix.T
            if np.linalg.det(matrix) < 0:
                f = f[:, ::-1]
        if translation is not None:
            v = v + np.asarray(translation, dtype=np.float64)
        return Mesh(v.copy(), f.copy())

    def reversed(self) -> "Mesh":
        return Mesh(self.vertices.copy(), self.faces[:, ::-1].copy())

    def compact(self) -> "Mesh":
        """Drop vertices no face uses, keeping the order of the rest."""
        used = np.zeros(len(self.vertices), dtype=bool)
        used[self.faces.ravel()] = True
        remap = np.cumsum(used) - 1
        return Mesh(self.vertices[used], remap[self.faces])

    # ------------------------------------------------------------------ conversions
    @classmethod
    def from_trimesh(cls, tm) -> "Mesh":
        return cls(np.asarray(tm.vertices, dtype=np.float64), np.asarray(tm.faces, dtype=np.int64))

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices.copy(), self.faces.copy(), process=False)

    @classmethod
    def from_pyvista(cls, poly) -> "Mesh":
        poly = poly.triangulate()
        faces = np.asarray(poly.faces).reshape(-1, 4)
        if len(faces) and not np.all(faces[:, 0] == 3):
            raise InputError("pyvista mesh has non-triangular cells after triangulate()")
        return cls(np.asarray(poly.points, dtype=np.float64), faces[:, 1:].astype(np.int64))

    def to_pyvista(self):
        import pyvista as pv

        cells = np.hstack([np.full((len(self.faces), 1), 3, dtype=np.int64), self.faces]).ravel()
        return pv.PolyData(self.vertices.copy(), cells)

    # ------------------------------------------------------------------ files
    @classmethod
    def load(cls, path) -> "Mesh":
        """Read STL / OBJ / PLY through trimesh. STL is welded (exactly equal points merged)."""
        import trimesh

        path = os.fspath(path)
        if not os.path.exists(path):
            raise InputError(f"{path}: no such file")
        try:
            tm = trimesh.load_mesh(path, process=False, force="mesh")
        except Exception as exc:  # trimesh raises many kinds; say which file
            raise InputError(f"{path}: cannot read mesh ({exc})") from exc
        vertices = np.asarray(tm.vertices, dtype=np.float64)
        faces = np.asarray(tm.faces, dtype=np.int64)
        if path.lower().endswith(".stl"):
            vertices, faces = weld_exact(vertices, faces)
        return cls(vertices, faces)

    def save(self, path) -> None:
        """Write STL / OBJ / PLY by extension; PLY is binary with float64 vertices (lossless).

        The file is written to a temporary name and renamed into place.
        """
        path = os.fspath(path)
        ext = os.path.splitext(path)[1].lower()
        tmp = f"{path}.tmp{os.getpid()}"
        try:
            if ext == ".ply":
                write_ply_double(tmp, self.vertices, self.faces)
            elif ext == ".stl":
                write_stl_binary(tmp, self.vertices, self.faces)
            elif ext == ".obj":
                data = self.to_trimesh().export(file_type=ext[1:])
                with open(tmp, "wb") as fh:
                    fh.write(data if isinstance(data, bytes) else data.encode())
            else:
                raise InputError(f"{path}: unknown mesh format {ext!r} (use .stl, .obj or .ply)")
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)


def weld_exact(vertices: np.ndarray, faces: np.ndarray):
    """Merge vertices with bit-identical coordinates.

    vertices : (n, 3) float64;  faces : (m, 3) int64  ->  (k, 3) float64, (m, 3) int64
    """
    unique, inverse = np.unique(vertices + 0.0, axis=0, return_inverse=True)  # +0.0 folds -0.0
    return unique, inverse.reshape(-1)[faces]


def write_stl_binary(path: str, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Binary STL: an 80-byte header, the facet count, then per facet its unit normal and three
    corners as float32 and a zero attribute word (what trimesh writes, without building one)."""
    t = vertices[faces]
    normal = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    length = np.linalg.norm(normal, axis=1)
    normal /= np.where(length > 0, length, 1.0)[:, None]
    record = np.zeros(len(faces), dtype=[("normal", "<f4", (3,)), ("corners", "<f4", (3, 3)), ("attr", "<u2")])
    record["normal"] = normal
    record["corners"] = t
    with open(path, "wb") as fh:
        fh.write(b"millsim binary STL".ljust(80, b" "))
        fh.write(np.uint32(len(faces)).tobytes())
        fh.write(record.tobytes())


def write_ply_double(path: str, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY with double vertices and shared int32 vertex indices."""
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment millsim\n"
        f"element vertex {len(vertices)}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    face_rec = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face_rec["n"] = 3
    face_rec["i"] = faces
    with open(path, "wb") as fh:
        fh.write(header)
        fh.write(np.ascontiguousarray(vertices, dtype="<f8").tobytes())
        fh.write(face_rec.tobytes())
