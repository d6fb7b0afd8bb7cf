"""manifold3d as the test oracle (tests and benchmarks only; millsim never imports it)."""
import numpy as np
import manifold3d as m3d


def to_manifold(mesh):
    return m3d.Manifold(m3d.Mesh64(np.ascontiguousarray(mesh.vertices, dtype=np.float64),
                                   np.ascontiguousarray(mesh.faces, dtype=np.uint64)))


def oracle_volume(a, b, op):
    ma, mb = to_manifold(a), to_manifold(b)
    r = {"union": ma + mb, "intersection": ma ^ mb, "difference": ma - mb}[op]
    return r.volume()
