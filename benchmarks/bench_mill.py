"""Milling benchmark: millsim's simulation loop against manifold3d applying the same cuts.

For a job (default: configs/finish_1200.yaml) it runs millsim's Simulation (no rendering; run once
before to warm the numba cache), then manifold3d on the very same swept solids one by one, and
prints a side-by-side table: wall time, median cut, final and peak triangle counts, volumes, and
the wall time of the whole `millsim run JOB --no-render` in a new process (what a user waits for).
With --growth-off millsim runs a second time with growth control off
(simulation.simplify_tolerance 0), in a column next to the first; the ratio of their median
cuts is the cost of growth control (issue 4 asks for at most 1.2). With --tessellated N (box
stocks only) millsim runs again on the same box tessellated into about N triangles (a uniform
grid on each side, written to a temporary PLY and used as `stock.mesh`); the ratio of the median
cuts shows how a cut's cost depends on the stock's triangles (issue 3 asks for less than 1.5
at 500,000).

With --rounds R (default 3) millsim's runs are repeated R times, interleaved (box, tessellated,
box, ...), and a column's median cut is the median over the cuts of each cut's fastest time in
the R rounds, its wall time the median round's: this machine's speed drifts by tens of percent
within minutes, and runs one after the other compared the drift more than the stocks (the ratio
came out anywhere from 0.95 to 1.67 in single runs of the same code). The results of every
round are the same; manifold3d runs once.

    python benchmarks/bench_mill.py [JOB.yaml | NAME] [--max-cuts N] [--growth-off] [--tessellated N] [--rounds R]
                                    [--manifold cuts|batch] [--from-run DIR]

JOB may be a job's name (`JOBS`: configs/NAME.yaml); bear and cameo (CAMotics' bear.nc and
cameo.nc, whole) run one round, and manifold3d subtracts their cuts in one batch (--manifold
batch): each cut's sweep as the hull of the cutter's vertices placed at its two ends (the sweep
of a convex cutter along a segment), all subtracted from the stock at once, which gives the same
solid as cut by cut (24 minutes on bear's 15,159 cuts; hours for cameo's 35,283). Its median
cut and peak triangles are then not measured (the peak shown is its final count). With
--from-run DIR millsim does not run here: the cuts are the rows of DIR/stats.csv and the cutter
DIR/tool_T<n>.ply of a finished `millsim run JOB` (one tool), millsim's figures its
summary.json; manifold3d then subtracts the hulls in one batch, for the volume. Exits 1 when
millsim stops or its volume differs from manifold3d's by more than VOLUME_RTOL.

A run that millsim cannot finish is reported with the cut and the reason, not hidden.
"""
import argparse
import dataclasses
import os
import sys
import time

import numpy as np
import manifold3d as m3d

from millsim.job.config import load_job
from millsim.milling.simulation import Simulation
from millsim.milling.sweep import prepare

HERE = os.path.dirname(os.path.abspath(__file__))
#: Jobs by name (configs/<name>.yaml) and the options that suit them (command-line options
#: given override them).
JOBS = {
    "finish_1200": {}, "3d_chips": {}, "arcs": {},
    "bear": {"rounds": 1, "manifold": "batch"},
    "cameo": {"rounds": 1, "manifold": "batch"},
}
#: The most millsim's final volume may differ from manifold3d's, relative.
VOLUME_RTOL = 1e-6


def job_file(job: str) -> str:
    """A job file's path: JOB itself, or configs/JOB.yaml for a name."""
    if os.path.exists(job):
        return job
    named = os.path.join(HERE, "..", "configs", f"{job}.yaml")
    if os.path.exists(named):
        return named
    raise SystemExit(f"bench_mill: no job file {job} (nor configs/{job}.yaml; names: {', '.join(JOBS)})")


def job_name(path: str) -> str:
    return os.path.splitext(os.path.basename(path))[0]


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


def run_cli(job_path, max_cuts):
    """Wall time of the whole `millsim run JOB --no-render` in a new process (interpreter start,
    imports, numba's cache, the G-code, the cuts, the final check and the files)."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as out:
        command = [sys.executable, "-m", "millsim", "run", job_path, "--no-render", "--out", out]
        if max_cuts is not None:
            command += ["--max-cuts", str(max_cuts)]
        start = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True)
        seconds = time.perf_counter() - start
    if done.returncode != 0:
        print(f"  millsim run failed ({done.returncode}): {done.stderr.strip()[-300:]}")
        return float("nan")
    return seconds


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


def hull_solid(tool_vertices, start, end):
    """The solid a convex cutter sweeps from start to end, in manifold3d: the hull of its
    vertices placed at both ends (millsim's sweep has those vertices, millsim.milling.sweep)."""
    return m3d.Manifold.hull_points(np.concatenate([tool_vertices + np.asarray(start), tool_vertices + np.asarray(end)]))


def run_manifold_batch(stock_mesh, cuts, tool_vertices):
    """manifold3d's stock after every cut at once: the hulls of the cuts (tool, start, end),
    tool_vertices[tool] the cutter's (n, 3) vertices, subtracted from stock_mesh in one batch.
    Returns (the Manifold, seconds)."""
    start = time.perf_counter()
    solids = [hull_solid(tool_vertices[tool], a, b) for tool, a, b in cuts if tuple(a) != tuple(b)]
    stock = m3d.Manifold.batch_boolean([to_manifold(stock_mesh)] + solids, m3d.OpType.Subtract)
    stock.num_tri()  # forces evaluation
    return stock, time.perf_counter() - start


def cuts_of_run(folder):
    """The cuts of a finished `millsim run` (its stats.csv rows, whose points read back bit for
    bit), its cutter's vertices (tool_T<n>.ply: one tool) and its summary.json:
    ([(tool, start, end)], {tool: (n, 3) vertices}, summary)."""
    import csv
    import glob
    import json

    from millsim.geometry.mesh import Mesh

    tools = sorted(glob.glob(os.path.join(folder, "tool_T*.ply")))
    if len(tools) != 1:
        raise SystemExit(f"bench_mill --from-run: {folder} has {len(tools)} tool_T<n>.ply files; stats.csv "
                         "does not say which tool made each cut, so one tool only")
    number = int(os.path.basename(tools[0])[len("tool_T"):-len(".ply")])
    with open(os.path.join(folder, "summary.json")) as f:
        summary = json.load(f)
    with open(os.path.join(folder, "stats.csv"), newline="") as f:
        cuts = [(number, tuple(float(row[k]) for k in ("x0", "y0", "z0")), tuple(float(row[k]) for k in ("x1", "y1", "z1")))
                for row in csv.DictReader(f)]
    return cuts, {number: Mesh.load(tools[0]).vertices}, summary


def compare_run(job_path, folder):
    """--from-run: millsim's finished run in `folder` against manifold3d's batch of its cuts."""
    job = load_job(job_path)
    cuts, tool_vertices, summary = cuts_of_run(folder)
    if summary.get("cuts") != len(cuts):
        raise SystemExit(f"bench_mill --from-run: {folder}: stats.csv has {len(cuts)} rows, summary.json "
                         f"{summary.get('cuts')} cuts (an unfinished run?)")
    stock, seconds = run_manifold_batch(job.stock.build(), cuts, tool_vertices)
    ours, theirs = summary["volume_final"], stock.volume()
    rel = abs(ours - theirs) / abs(theirs)
    print(f"job: {job_path}  run: {folder}  cuts: {len(cuts)}")
    print(f"{'':24} {'millsim':>16} {'manifold3d':>16}")
    print(f"{'final triangles':24} {summary['triangles_final']:>16,d} {stock.num_tri():>16,d}")
    print(f"{'final volume, mm^3':24} {ours:>16.6f} {theirs:>16.6f}")
    print(f"{'time, s':24} {summary['seconds']:>16.2f} {seconds:>16.2f}   (millsim: its run's simulation; "
          "manifold3d: the hulls and one batch subtraction)")
    print(f"volume relative difference: {rel:.2e} (at most {VOLUME_RTOL:g})")
    print(f"millsim's final check: {summary.get('final_check', '?')}")
    return 0 if rel <= VOLUME_RTOL else 1


def tessellated_box(lo, hi, triangles):
    """A closed box [lo, hi] whose sides are uniform grids of about `triangles` triangles in
    all, with the vertices of neighbouring sides shared (welded on an integer lattice)."""
    from millsim.geometry.mesh import Mesh

    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    size = hi - lo
    area = 2 * (size[0] * size[1] + size[1] * size[2] + size[0] * size[2])
    step = np.sqrt(2 * area / triangles)
    n = np.maximum(np.round(size / step), 1).astype(int)
    points, quads = [], []
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3
        for side in (0, n[axis]):
            i, j = np.meshgrid(np.arange(n[u] + 1), np.arange(n[v] + 1), indexing="ij")
            lattice = np.zeros(i.shape + (3,), dtype=int)
            lattice[..., axis] = side
            lattice[..., u] = i
            lattice[..., v] = j
            base = sum(len(p) for p in points)
            points.append(lattice.reshape(-1, 3))
            idx = base + np.arange((n[u] + 1) * (n[v] + 1)).reshape(n[u] + 1, n[v] + 1)
            a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
            q = np.stack([a, b, c, d], axis=-1).reshape(-1, 4)
            quads.append(q if side else q[:, ::-1])   # outward: +axis side counter-clockwise in (u, v)
    lattice = np.concatenate(points)
    unique, inverse = np.unique(lattice, axis=0, return_inverse=True)
    q = inverse.reshape(-1)[np.concatenate(quads)]
    faces = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    vertices = lo + unique * (size / n)
    vertices[unique == n] = np.broadcast_to(hi, vertices.shape)[unique == n]  # exact far sides
    return Mesh(vertices, faces)


def fastest(results):
    """One column from its rounds (`run_millsim`'s results, the same cuts in each): the first
    round's simulation and summary, each record with its fastest round's time, the median
    round's wall time, the first error."""
    sim, records, summary, _, _ = results[0]
    if all(len(r[1]) == len(records) for r in results):
        records = [dataclasses.replace(rec, ms=min(r[1][i].ms for r in results)) for i, rec in enumerate(records)]
    walls = sorted(r[3] for r in results)
    error = next((r[4] for r in results if r[4]), None)
    return sim, records, summary, walls[len(walls) // 2], error


def with_simulation(job, **changes):
    return dataclasses.replace(job, simulation=dataclasses.replace(job.simulation, **changes))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("job", nargs="?", default=os.path.join(HERE, "..", "configs", "finish_1200.yaml"),
                    help="a job file, or a job's name (configs/NAME.yaml)")
    ap.add_argument("--max-cuts", type=int, default=None)
    ap.add_argument("--growth-off", action="store_true",
                    help="also run millsim with simulation.simplify_tolerance 0")
    ap.add_argument("--tessellated", type=int, default=None, metavar="N",
                    help="also run millsim on the stock box tessellated into about N triangles")
    ap.add_argument("--rounds", type=int, default=None, metavar="R",
                    help="run millsim's columns R times, interleaved; each cut's fastest round counts "
                         "(default 3; bear and cameo 1)")
    ap.add_argument("--manifold", choices=("cuts", "batch"), default=None,
                    help="manifold3d cut by cut (default) or all cuts in one batch (default for bear, cameo)")
    ap.add_argument("--from-run", metavar="DIR", default=None,
                    help="compare the finished `millsim run JOB` in DIR with manifold3d (no millsim run here)")
    args = ap.parse_args(argv)
    args.job = job_file(args.job)
    defaults = JOBS.get(job_name(args.job), {})
    args.rounds = args.rounds if args.rounds is not None else defaults.get("rounds", 3)
    args.manifold = args.manifold or defaults.get("manifold", "cuts")
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    if args.from_run:
        return compare_run(args.job, args.from_run)
    job = load_job(args.job)
    if args.max_cuts is not None:
        job = with_simulation(job, max_cuts=args.max_cuts)
    jobs = [(f"millsim tol {job.simulation.simplify_tolerance:g}", job)]
    if args.growth_off:
        jobs.append(("millsim tol 0", with_simulation(job, simplify_tolerance=0.0)))
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        if args.tessellated:
            if not job.stock.is_box:
                ap.error("--tessellated needs a job with a box stock")
            mesh = tessellated_box(job.stock.box_min, job.stock.box_max, args.tessellated)
            path = os.path.join(folder, "stock.ply")
            mesh.save(path)
            stock = dataclasses.replace(job.stock, box_min=None, box_max=None, mesh=path)
            jobs.append((f"millsim {len(mesh.faces):,} tris", dataclasses.replace(job, stock=stock)))
        rounds = [[run_millsim(j) for _, j in jobs] for _ in range(args.rounds)]
    runs = [(label, fastest([r[i] for r in rounds])) for i, (label, _) in enumerate(jobs)]
    sim, records = runs[0][1][0], runs[0][1][1]
    t_cli = run_cli(args.job, args.max_cuts)
    if args.manifold == "batch":
        tool_vertices = {tool: mesh.vertices for tool, mesh in sim.tool_meshes.items()}
        stock, t_mf = run_manifold_batch(sim.job.stock.build(), [(r.tool, r.start, r.end) for r in records],
                                         tool_vertices)
        mf_cuts, mf_tris = [], [stock.num_tri()]
    else:
        stock, t_mf, mf_cuts, mf_tris = run_manifold(sim, records)

    print(f"job: {args.job}  cuts: {len(records)}")
    for label, (_, _, _, _, error) in runs:
        if error:
            print(f"  {label} stopped: {error}")
    names = [label for label, _ in runs] + ["manifold3d"]
    width = max(14, *(len(n) for n in names))
    columns = []
    for _, (_, recs, _, seconds, _) in runs:
        cuts = [r.ms / 1000 for r in recs if r.start != r.end]
        columns.append({
            "wall": seconds, "median": np.median(cuts) if cuts else float("nan"),
            "final": recs[-1].triangles if recs else 0,
            "peak": max((r.triangles for r in recs), default=0),
            "volume": recs[-1].volume if recs else float("nan"), "cuts": len(recs)})
    columns.append({"wall": t_mf, "median": np.median(mf_cuts) if mf_cuts else float("nan"),
                    "final": mf_tris[-1] if mf_tris else 0, "peak": max(mf_tris, default=0),
                    "volume": stock.volume(), "cuts": len(records)})
    rows = [("cuts", "cuts", "{:d}"), ("wall time, s", "wall", "{:.2f}"),
            ("median cut, ms", "median", "{:.2f}"), ("final triangles", "final", "{:,d}"),
            ("peak triangles", "peak", "{:,d}"), ("final volume, mm^3", "volume", "{:.6f}")]
    print(f"{'':24}" + "".join(f" {n:>{width}}" for n in names))
    for title, key, fmt in rows:
        value = [c[key] * 1000 if key == "median" else c[key] for c in columns]
        print(f"{title:24}" + "".join(f" {fmt.format(v):>{width}}" for v in value))
    print(f"{'whole millsim run, s':24} {t_cli:>{width}.2f}   (a new process: `millsim run --no-render`; "
          f"manifold3d / it: {t_mf / t_cli:.2f})")
    if args.growth_off and columns[1]["median"] > 0:
        print(f"median cut, growth control on / off: {columns[0]['median'] / columns[1]['median']:.2f}")
    if args.tessellated:
        print(f"median cut, tessellated stock / box stock: {columns[len(runs) - 1]['median'] / columns[0]['median']:.2f}")
    rel = abs(columns[0]["volume"] - columns[-1]["volume"]) / abs(columns[-1]["volume"])
    print(f"final volume, millsim against manifold3d ({args.manifold}): relative difference {rel:.2e} "
          f"(at most {VOLUME_RTOL:g})")
    return 0 if all(error is None for _, (_, _, _, _, error) in runs) and rel <= VOLUME_RTOL else 1


if __name__ == "__main__":
    sys.exit(main())
