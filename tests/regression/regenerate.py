"""Rerun the regression jobs and rewrite their golden data, checked against manifold3d.

    python tests/regression/regenerate.py [NAME ...]     # default: all of golden.JOBS

For each job it runs millsim (checking validity every 100 cuts and that the volume never
increases), then manifold3d applying the very same cuts one by one, and writes
tests/data/regression/<NAME>.json with both programs' volumes and triangle counts. If a volume
differs from manifold3d's by more than 1e-6 of the stock volume, nothing is written for that job
and the script exits with status 1. A job the engine cannot finish (a CutError, or a workpiece
that fails `millsim.check` at a checkpoint) is written with its failure recorded and the cuts
before it compared as usual; on a CutError the workpiece and the tool of the failing cut are
pickled to /tmp/fail_<NAME>.pkl; on an invalid workpiece the job is rerun with a check after every
cut to find the first cut that breaks it, and the workpiece before that cut and its tool are
pickled there. The test then expects that failure (KNOWN_FAILURES there).

Run it only when a change is meant to alter what the jobs produce, and say so in the commit.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import golden  # noqa: E402


def regenerate(name: str) -> bool:
    """Rerun one job and write its data file; False when it disagrees with manifold3d."""
    from importlib.metadata import version

    pickle_path = f"/tmp/fail_{name}.pkl"
    t0 = time.perf_counter()
    with golden.saving_failures(pickle_path):
        run = golden.run_job(name, expect_failure=True)
    seconds = time.perf_counter() - t0
    mf_triangles, mf_volumes = golden.manifold_cuts(run)
    stock = run.sim.volume_initial
    worst = 0.0
    rows = []
    for cut, volume, triangles in run.checkpoints:
        difference = abs(volume - mf_volumes[cut]) / stock
        worst = max(worst, difference)
        rows.append({"cut": cut, "volume": volume, "triangles": triangles,
                     "manifold3d_volume": mf_volumes[cut], "manifold3d_triangles": mf_triangles[cut - 1]})
    failure = None
    if run.failure is not None:
        failure = {"kind": type(run.failure).__name__, "cut": run.failure.cut, "line": run.failure.line,
                   "message": str(run.failure)}
    data = {
        "job": os.path.relpath(golden.job_path(name), golden.ROOT),
        "cuts": len(run.records),
        "stock_volume": stock,
        "failure": failure,
        "triangles_peak": max(run.triangles, default=0),
        "triangles_final": run.triangles[-1] if run.triangles else 0,
        "manifold3d": {"version": version("manifold3d"),
                       "triangles_peak": max(mf_triangles, default=0),
                       "triangles_final": mf_triangles[-1] if mf_triangles else 0,
                       "max_volume_difference_of_stock": worst},
        "checkpoints": rows,
        "triangles_per_cut": run.triangles,
    }
    status = f"{name}: {len(run.records)} cuts in {seconds:.1f} s, " \
             f"{data['triangles_final']:,} triangles (peak {data['triangles_peak']:,}; manifold3d " \
             f"{data['manifold3d']['triangles_final']:,}, peak {data['manifold3d']['triangles_peak']:,}), " \
             f"volume differs from manifold3d by at most {worst:.2e} of the stock"
    if failure is not None:
        status += f"; FAILED: {failure['message']}"
        if failure["kind"] == "CutError":
            status += f" (state pickled to {pickle_path})"
        else:
            first = golden.first_invalid_cut(name, failure["cut"], pickle_path)
            if first is not None:
                failure["first_invalid_cut"], failure["first_invalid_line"], failure["first_invalid"] = first
                status += (f"; first invalid after cut {first[0]} (line {first[1]}): {first[2]} "
                           f"(the workpiece before it and the tool pickled to {pickle_path})")
    if worst > golden.ORACLE_STOCK_RTOL:
        print(f"{status}\n{name}: DISAGREES WITH MANIFOLD3D by {worst:.3e} of the stock volume "
              f"(limit {golden.ORACLE_STOCK_RTOL:g}); {golden.data_path(name)} not written", file=sys.stderr)
        return False
    os.makedirs(golden.DATA_DIR, exist_ok=True)
    path = golden.data_path(name)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w", encoding="utf-8", newline="\n") as handle:
        handle.write(golden.dump(data))
    os.replace(tmp, path)
    print(f"{status}\nwrote {os.path.relpath(path)}")
    return True


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", metavar="NAME", help=f"jobs (default: {' '.join(golden.JOBS)})")
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in golden.JOBS]
    if unknown:
        parser.error(f"unknown job(s) {', '.join(unknown)}; the jobs are {', '.join(golden.JOBS)}")
    ok = [regenerate(name) for name in (args.names or golden.JOBS)]
    return 0 if all(ok) else 1


if __name__ == "__main__":
    sys.exit(main())
