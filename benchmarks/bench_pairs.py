"""Seed paper Table 2 setup: a mesh Boolean'd with a shifted copy of itself.

Prints millsim and manifold3d times side by side (after JIT warm-up), their ratio, and the
peak memory of the process. Usage: python benchmarks/bench_pairs.py [--sizes 8000,70000,...]
"""
import argparse
import resource
import time

import numpy as np
import trimesh
import manifold3d as m3d

import millsim.boolean as mb
from millsim.geometry.mesh import Mesh


def sphere_with_faces(target):
    """A UV sphere with about `target` triangles (trimesh makes about 4 * rings * segments)."""
    rings = max(4, int(round((target / 8) ** 0.5)))
    segments = max(8, int(round(target / (4 * rings))))
    tm = trimesh.creation.uv_sphere(radius=1.0, count=[rings, segments])
    return Mesh.from_trimesh(tm)


def to_manifold(mesh):
    return m3d.Manifold(m3d.Mesh64(mesh.vertices, mesh.faces.astype(np.uint64)))


def best_of(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="8000,70000,160000,350000,800000")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args(argv)
    warm_a = sphere_with_faces(2000)
    for op in ("union", "intersection", "difference"):
        getattr(mb, op)(warm_a, warm_a.transformed(translation=[0.3, 0.2, 0.1]))
    print(f"{'faces/mesh':>10} {'op':>12} {'millsim s':>10} {'manifold s':>11} {'ratio':>7} {'vol rel diff':>12}")
    for size in (int(s) for s in args.sizes.split(",")):
        a = sphere_with_faces(size)
        b = a.transformed(translation=[0.3, 0.2, 0.1])
        ma, mbm = to_manifold(a), to_manifold(b)
        for op in ("union", "intersection", "difference"):
            t_ms, r = best_of(lambda: getattr(mb, op)(a, b), args.repeat)

            def run_manifold():
                out = {"union": ma + mbm, "intersection": ma ^ mbm, "difference": ma - mbm}[op]
                out.num_tri()  # force evaluation
                return out

            t_mf, ref = best_of(run_manifold, args.repeat)
            rel = abs(r.volume - ref.volume()) / abs(ref.volume())
            print(f"{len(a.faces):>10} {op:>12} {t_ms:>10.3f} {t_mf:>11.3f} {t_ms / t_mf:>7.2f} {rel:>12.1e}", flush=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak memory (whole process): {peak:.0f} MiB")


if __name__ == "__main__":
    main()
