"""Random degenerate Booleans against manifold3d: how many come out valid with the right volume.

    python benchmarks/robustness.py [--seeds 1000] [--kinds grid,coarse,boxes,tessellated]

Each seed makes one pair per generator and runs union, intersection and difference. A result
counts as ok when `millsim.check` finds it valid (closed, oriented, no zero-area triangles, no
self-intersections) and its volume is manifold3d's within 1e-6 relative (1e-9 absolute when
empty); otherwise it is listed with the seed, as a BooleanError or what went wrong.

  grid         hulls of 12 points on a 4 x 4 x 4 grid (tests/test_boolean.py's generator)
  coarse       hulls of 8 points on a 3 x 3 x 3 grid: more coincidences, more touching solids
  boxes        boxes with integer corners against boxes (even seeds) or grid hulls (odd)
  tessellated  a box with each face split into 32 triangles against a box or a grid hull
"""
import argparse
import os
import sys
import time

import numpy as np
import trimesh

import millsim.boolean as mb
from millsim.errors import BooleanError
from millsim.geometry.check import check
from millsim.geometry.mesh import Mesh

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
from booleans_oracle import grid_hull, integer_box, oracle_volume  # noqa: E402  (the tests' generators)

OPS = ("union", "intersection", "difference")


def tessellated(mesh, times=2):
    v, f = mesh.vertices, mesh.faces
    for _ in range(times):
        v, f = trimesh.remesh.subdivide(v, f)
    return Mesh(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64))


def pair(kind, seed):
    rng = np.random.default_rng(seed)
    if kind == "grid":
        return grid_hull(rng, 4, 12), grid_hull(rng, 4, 12)
    if kind == "coarse":
        return grid_hull(rng, 3, 8), grid_hull(rng, 3, 8)
    if kind == "boxes":
        a = integer_box(rng)
        return a, (grid_hull(rng, 4, 10) if seed % 2 else integer_box(rng))
    if kind == "tessellated":
        a = tessellated(integer_box(rng))
        return a, (grid_hull(rng, 4, 10) if seed % 2 else integer_box(rng, 0, 3, 4))
    raise SystemExit(f"unknown kind {kind!r}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1000)
    ap.add_argument("--kinds", default="grid,coarse,boxes,tessellated")
    args = ap.parse_args()
    print(f"{'generator':>12} {'operations':>10} {'ok':>7} {'BooleanError':>12} {'invalid':>7} {'volume':>6} {'s':>6}")
    failures = []
    for kind in args.kinds.split(","):
        counts = dict(ok=0, error=0, invalid=0, volume=0)
        t0 = time.perf_counter()
        for seed in range(args.seeds):
            a, b = pair(kind, seed)
            if abs(a.volume) < 1e-9 or abs(b.volume) < 1e-9:
                continue  # a flat hull is not a solid
            for op in OPS:
                try:
                    r = getattr(mb, op)(a, b)
                except BooleanError as exc:
                    counts["error"] += 1
                    failures.append((kind, seed, op, str(exc)[:120]))
                    continue
                report = check(r)
                want = oracle_volume(a, b, op)
                if not report.is_valid:
                    counts["invalid"] += 1
                    failures.append((kind, seed, op, report.summary()))
                elif abs(r.volume - want) > (1e-9 if abs(want) < 1e-12 else 1e-6 * abs(want)):
                    counts["volume"] += 1
                    failures.append((kind, seed, op, f"volume {r.volume!r}, manifold3d {want!r}"))
                else:
                    counts["ok"] += 1
        total = sum(counts.values())
        print(f"{kind:>12} {total:>10,} {counts['ok']:>7,} {counts['error']:>12,} {counts['invalid']:>7,} "
              f"{counts['volume']:>6,} {time.perf_counter() - t0:>6.1f}")
    for kind, seed, op, what in failures:
        print(f"  {kind} seed {seed} {op}: {what}")


if __name__ == "__main__":
    main()
