"""Rerun the regression jobs and rewrite their golden data, checked against manifold3d.

    python tests/regression/regenerate.py [NAME ...] [--manifold]    # default: all of golden.JOBS

For each job it runs millsim (checking validity every 100 cuts and that the volume never
increases), then manifold3d applying the very same cuts one by one, and writes
tests/data/regression/<NAME>.json with both programs' volumes and triangle counts. If a volume
differs from manifold3d's by more than 1e-6 of the stock volume, nothing is written for that job
and the script exits with status 1. manifold3d's side depends only on the cuts: when the data
file holds it for the same cuts (the fingerprint of the cutter meshes and every cut's points,
the same manifold3d version and number of cuts), it is reused; --manifold recomputes it. A job the engine cannot finish (a CutError, or a workpiece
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


def _manifold_side(name, fingerprint, manifold_version, tolerance, run):
    """manifold3d's checkpoint volumes and triangle counts, peak and final, from the existing
    data file when it was made from the very same cuts (fingerprint), the same manifold3d and
    tolerance and as many cuts; else None."""
    try:
        old = golden.load(name)
    except (OSError, ValueError):
        return None
    side = old.get("manifold3d", {})
    if (side.get("cuts_fingerprint") != fingerprint or side.get("version") != manifold_version
            or side.get("tolerance") != tolerance or old.get("cuts") != len(run.records)):
        return None
    rows = {row["cut"]: row for row in old["checkpoints"]}
    if any(cut not in rows for cut, _, _ in run.checkpoints):
        return None
    return ({cut: rows[cut]["manifold3d_triangles"] for cut in rows},
            {cut: rows[cut]["manifold3d_volume"] for cut in rows}, side["triangles_peak"], side["triangles_final"])


def regenerate(name: str, rerun_manifold: bool = False) -> bool:
    """Rerun one job and write its data file; False when it disagrees with manifold3d. The
    manifold3d side is reused from the existing file when the cuts are the same (see
    golden.cuts_fingerprint), unless rerun_manifold."""
    from importlib.metadata import version

    pickle_path = f"/tmp/fail_{name}.pkl"
    t0 = time.perf_counter()
    with golden.saving_failures(pickle_path):
        run = golden.run_job(name, expect_failure=True)
    seconds = time.perf_counter() - t0
    fingerprint = golden.cuts_fingerprint(run)
    tolerance, every = golden.MANIFOLD_SETTINGS.get(name, (None, 1))
    reused = None if rerun_manifold else _manifold_side(name, fingerprint, version("manifold3d"), tolerance, run)
    if reused is None:
        mf_triangles, mf_volumes = golden.manifold_cuts(run, tolerance, every)
        mf_at = {cut: mf_triangles[cut - 1] for cut in mf_volumes}
        mf_peak, mf_final = max(mf_triangles, default=0), (mf_triangles[-1] if mf_triangles else 0)
    else:
        mf_at, mf_volumes, mf_peak, mf_final = reused
        print(f"{name}: manifold3d's side reused from {os.path.relpath(golden.data_path(name))} (same cuts)")
    stock = run.sim.volume_initial
    worst = 0.0
    rows = []
    for cut, volume, triangles in run.checkpoints:
        difference = abs(volume - mf_volumes[cut]) / stock
        worst = max(worst, difference)
        rows.append({"cut": cut, "volume": volume, "triangles": triangles,
                     "manifold3d_volume": mf_volumes[cut], "manifold3d_triangles": mf_at[cut]})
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
                       "triangles_peak": mf_peak,
                       "triangles_final": mf_final,
                       "max_volume_difference_of_stock": worst,
                       "cuts_fingerprint": fingerprint,
                       "tolerance": tolerance,
                       "evaluated_every": every},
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
    parser.add_argument("--manifold", action="store_true",
                        help="apply the cuts with manifold3d again even where the data file has them for the same cuts")
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in golden.JOBS]
    if unknown:
        parser.error(f"unknown job(s) {', '.join(unknown)}; the jobs are {', '.join(golden.JOBS)}")
    ok = [regenerate(name, args.manifold) for name in (args.names or golden.JOBS)]
    return 0 if all(ok) else 1


if __name__ == "__main__":
    sys.exit(main())
