"""manifold3d as the test oracle, and the random degenerate inputs the tests and
benchmarks/robustness.py give it (tests and benchmarks only; millsim never imports manifold3d)."""
import numpy as np
import manifold3d as m3d
import trimesh

from millsim.geometry.mesh import Mesh


def to_manifold(mesh):
    return m3d.Manifold(m3d.Mesh64(np.ascontiguousarray(mesh.vertices, dtype=np.float64),
                                   np.ascontiguousarray(mesh.faces, dtype=np.uint64)))


def oracle_volume(a, b, op):
    ma, mb = to_manifold(a), to_manifold(b)
    r = {"union": ma + mb, "intersection": ma ^ mb, "difference": ma - mb}[op]
    return r.volume()


def hull(points) -> Mesh:
    return Mesh.from_trimesh(trimesh.convex.convex_hull(points))


def grid_hull(rng, side: int, k: int) -> Mesh:
    """The hull of k random points of the side x side x side integer grid: coplanar faces and
    coincident vertices between two of them (may be flat: check its volume)."""
    return hull(rng.integers(0, side, size=(k, 3)).astype(float))


def integer_box(rng, low=0, high=3, size=3) -> Mesh:
    """A box with integer corners: the low corner in [low, high), sides in [1, size)."""
    lo = rng.integers(low, high, 3)
    return Mesh.box(lo.astype(float), (lo + rng.integers(1, size, 3)).astype(float))
