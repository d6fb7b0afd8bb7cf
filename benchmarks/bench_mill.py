"""Milling benchmark: millsim's simulation loop against manifold3d applying the same cuts.

For a job (default: configs/finish_1200.yaml) it runs millsim's Simulation (no rendering; run once
before to warm the numba cache), then manifold3d on the very same swept solids one by one, and
prints a side-by-side table: wall time, median cut, final and peak triangle counts, volumes.

    python benchmarks/bench_mill.py [JOB.yaml] [--max-cuts N]

A run that millsim cannot finish is reported with the cut and the reason, not hidden.
"""
import argparse
import dataclasses
import os
import sys
import time

import numpy as np
import manifold3d as m3d

from millsim.config import load_job
from millsim.sim import Simulation
from millsim.sweep import prepare

HERE = os.path.dirname(os.path.abspath(__file__))


def to_manifold(mesh):
    return m3d.Manifold(m3d.Mesh64(np.ascontiguousarray(mesh.vertices),
                                   np.ascontiguousarray(mesh.faces, dtype=np.uint64)))


def run_millsim(job):
    sim = Simulation(job)
    records = []
    start = time.perf_counter()
    error = None
    try:
        summary = sim.run(on_cut=records.append)
    except Exception as exc:  # report, don't hide
        summary = None
        error = f"{type(exc).__name__}: {exc}"
    return sim, records, summary, time.perf_counter() - start, error


def run_manifold(sim, records):
    stock = to_manifold(sim.job.stock.build())
    cut_times = []
    triangles = []
    start = time.perf_counter()
    for r in records:
        if r.start == r.end:
            continue
        t = time.perf_counter()
        solid = prepare(sim.tool_meshes[r.tool]).sweep(np.array(r.start), np.array(r.end))
        stock = stock - to_manifold(solid)
        n = stock.num_tri()  # forces evaluation
        cut_times.append(time.perf_counter() - t)
        triangles.append(n)
    return stock, time.perf_counter() - start, cut_times, triangles


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("job", nargs="?", default=os.path.join(HERE, "..", "configs", "finish_1200.yaml"))
    ap.add_argument("--max-cuts", type=int, default=None)
    args = ap.parse_args(argv)
    job = load_job(args.job)
    if args.max_cuts is not None:
        job = dataclasses.replace(job, simulation=dataclasses.replace(job.simulation, max_cuts=args.max_cuts))
    sim, records, summary, t_ms, error = run_millsim(job)
    stock, t_mf, mf_cuts, mf_tris = run_manifold(sim, records)
    ms_cuts = [r.ms / 1000 for r in records if r.start != r.end]
    print(f"job: {args.job}  cuts: {len(records)}" + (f"  (millsim stopped: {error})" if error else ""))
    print(f"{'':24} {'millsim':>14} {'manifold3d':>14}")
    print(f"{'wall time, s':24} {t_ms:>14.2f} {t_mf:>14.2f}")
    print(f"{'median cut, ms':24} {1000 * np.median(ms_cuts):>14.2f} {1000 * np.median(mf_cuts):>14.2f}")
    final_ms = records[-1].triangles if records else 0
    peak_ms = max((r.triangles for r in records), default=0)
    print(f"{'final triangles':24} {final_ms:>14d} {mf_tris[-1] if mf_tris else 0:>14d}")
    print(f"{'peak triangles':24} {peak_ms:>14d} {max(mf_tris, default=0):>14d}")
    vol = records[-1].volume if records else float('nan')
    print(f"{'final volume, mm^3':24} {vol:>14.6f} {stock.volume():>14.6f}")
    return 0 if error is None else 1


if __name__ == "__main__":
    sys.exit(main())
