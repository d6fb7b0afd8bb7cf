"""The regression jobs, how one is run and checked as it goes, and the golden data files.

Shared by test_regression.py (compares a run with the stored data) and regenerate.py (writes it).
A data file, tests/data/regression/<name>.json, holds for one job (configs/<name>.yaml):

    cuts                 linear cuts the run made (1,200, or as far as it got)
    stock_volume         mm^3
    failure              null, or {kind, cut, line, message}: the CutError that stopped the run
                         (kind "CutError"; the cut is not among `cuts`) or the checkpoint that found
                         the workpiece invalid (kind "InvalidWorkpiece"; the cut is the last one)
    checkpoints          every CHECK_EVERY cuts and the last: cut, millsim's volume and triangle
                         count, and manifold3d's for the same cuts applied one by one
    triangles_per_cut    millsim's triangle count after every cut, (cuts,) ints
    triangles_peak / triangles_final, and manifold3d's under "manifold3d", with the largest
    volume difference from manifold3d relative to the stock volume
"""
from __future__ import annotations

import json
import os
import pickle
from dataclasses import dataclass, field

import millsim
from millsim.job.config import load_job
from millsim.milling.simulation import CutError, Simulation
from millsim.milling.workpiece import Workpiece

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
DATA_DIR = os.path.join(ROOT, "tests", "data", "regression")
JOBS = ("raster_1200", "rough_1200", "surface_1200", "coincide_1200")

CHECK_EVERY = 100            # cuts between validity checks and golden volumes
VOLUME_RTOL = 1e-9           # golden volumes, relative
MONOTONE_RTOL = 1e-9         # the most a cut may increase the stock volume, relative
ORACLE_STOCK_RTOL = 1e-6     # millsim vs manifold3d volumes, relative to the stock volume


def job_path(name: str) -> str:
    return os.path.join(ROOT, "configs", f"{name}.yaml")


def data_path(name: str) -> str:
    return os.path.join(DATA_DIR, f"{name}.json")


class InvalidWorkpiece(AssertionError):
    """`millsim.check` found the workpiece invalid at a checkpoint (the engine let it through)."""

    def __init__(self, message, cut, line):
        super().__init__(message)
        self.cut = cut
        self.line = line


@dataclass
class Run:
    """What a run produced: triangles : (cuts,) per cut; checkpoints : [(cut, volume, triangles)]."""

    sim: Simulation
    records: list = field(default_factory=list)
    checkpoints: list = field(default_factory=list)
    failure: CutError | InvalidWorkpiece | None = None

    @property
    def triangles(self) -> list[int]:
        return [r.triangles for r in self.records]


def run_job(name: str, on_checkpoint=None, on_cut=None, expect_failure: bool = False) -> Run:
    """Run configs/<name>.yaml, checking the invariants as it goes.

    After every cut the stock volume must not increase (beyond MONOTONE_RTOL); every CHECK_EVERY
    cuts and after the last, `millsim.check` of the workpiece must be valid; each such
    checkpoint is passed to `on_checkpoint(cut, volume, triangles)` and `on_cut(record)` sees
    every cut. An invalid workpiece raises InvalidWorkpiece, a volume increase AssertionError.
    A CutError or InvalidWorkpiece propagates unless `expect_failure`, in which case it ends the
    run and is kept in `Run.failure` (the cuts before it are checked all the same).
    """
    sim = Simulation(load_job(job_path(name)))
    run = Run(sim)
    previous = [sim.volume_initial]

    def checkpoint(record):
        report = millsim.check(sim.workpiece_mesh())
        if not report.is_valid:
            raise InvalidWorkpiece(f"{name}: workpiece after cut {record.index} (line {record.line}): "
                                   f"{report.summary()}", record.index, record.line)
        run.checkpoints.append((record.index, record.volume, record.triangles))
        if on_checkpoint is not None:
            on_checkpoint(record.index, record.volume, record.triangles)

    def cut(record):
        growth = record.volume - previous[0]
        assert growth <= MONOTONE_RTOL * previous[0], \
            f"{name}: cut {record.index} (line {record.line}) increases the volume by {growth:.3e} mm^3"
        previous[0] = record.volume
        run.records.append(record)
        if on_cut is not None:
            on_cut(record)
        if record.index % CHECK_EVERY == 0:
            checkpoint(record)

    try:
        sim.run(on_cut=cut)
    except (CutError, InvalidWorkpiece) as exc:
        if not expect_failure:
            raise
        run.failure = exc
    if run.records and run.records[-1].index % CHECK_EVERY and run.failure is None:
        checkpoint(run.records[-1])
    return run


class saving_failures:
    """Context manager: while active, a `Workpiece.subtract` that raises pickles
    `(workpiece.mesh(), tool)` to `path` first (the state the lead needs to reproduce it)."""

    def __init__(self, path: str):
        self.path = path

    def __enter__(self):
        original = self.original = Workpiece.subtract
        path = self.path

        def subtract(workpiece, tool):
            try:
                return original(workpiece, tool)
            except Exception:
                with open(path, "wb") as handle:
                    pickle.dump((workpiece.mesh(), tool), handle)
                raise

        Workpiece.subtract = subtract
        return self

    def __exit__(self, *exc):
        Workpiece.subtract = self.original
        return False


class _Found(Exception):
    pass


def first_invalid_cut(name: str, last: int, pickle_path: str):
    """Rerun the job up to cut `last`, checking the workpiece after every subtraction; return
    (cut, line, check summary) of the first cut that leaves it invalid, or None, and pickle
    `(mesh before that cut, tool)` to `pickle_path`."""
    import dataclasses

    job = load_job(job_path(name))
    job = dataclasses.replace(job, simulation=dataclasses.replace(job.simulation, max_cuts=last))
    sim = Simulation(job)
    original = Workpiece.subtract
    bad = {}

    def subtract(workpiece, tool):
        before = workpiece.mesh()
        removed = original(workpiece, tool)
        report = millsim.check(workpiece.mesh())
        if not report.is_valid:
            with open(pickle_path, "wb") as handle:
                pickle.dump((before, tool), handle)
            bad["summary"] = report.summary()
        return removed

    def on_cut(record):
        if bad:
            bad["cut"], bad["line"] = record.index, record.line
            raise _Found

    Workpiece.subtract = subtract
    try:
        sim.run(on_cut=on_cut)
    except _Found:
        return bad["cut"], bad["line"], bad["summary"]
    finally:
        Workpiece.subtract = original
    return None


def cuts_fingerprint(run: Run) -> str:
    """SHA-256 of what manifold3d is given: each used tool's cutter mesh and every cut's tool,
    start and end point. manifold3d's side of a data file depends on nothing else, so
    regenerate.py reuses it while this is unchanged (coincide_1200's takes hours: manifold3d's
    workpiece grows to millions of triangles there)."""
    import hashlib

    import numpy as np

    digest = hashlib.sha256()
    for tool in sorted({r.tool for r in run.records}):
        plan = run.sim.tool_plan(tool)  # the SweepPlan: the cutter's vertices and faces
        digest.update(np.ascontiguousarray(plan.vertices, dtype=np.float64).tobytes())
        digest.update(np.ascontiguousarray(plan.faces, dtype=np.int64).tobytes())
    for r in run.records:
        digest.update(np.array([r.tool, *r.start, *r.end], dtype=np.float64).tobytes())
    return digest.hexdigest()


#: Jobs whose manifold3d oracle cannot run cut by cut: (Manifold tolerance in mm or None, cuts
#: between evaluations). On coincide_1200's repeated coincident passes manifold3d's workpiece,
#: evaluated after every cut, grows without end (1.24 M triangles at cut 700, 10.7 M at cut 740;
#: over 10 GB and an hour before cut 800; 459 K at cut 700 even with a 1e-6 mm tolerance).
#: Evaluated at the checkpoints only (its CSG tree then subtracts each 100 sweeps at once) it runs
#: the whole job in seconds: the volumes are those of the same cuts, the triangle counts
#: manifold3d's at the checkpoints.
MANIFOLD_SETTINGS = {"coincide_1200": (None, CHECK_EVERY)}


def manifold_cuts(run: Run, tolerance: float | None = None, evaluate_every: int = 1):
    """manifold3d applying the run's cuts one by one: hulls of the tool mesh between each cut's
    start and end points (the swept solids millsim built, unnudged); with `tolerance`, the stock
    is given that Manifold tolerance (which its Boolean results inherit); the result is
    evaluated after every `evaluate_every` cuts and at the checkpoints (the triangle counts of
    the cuts between repeat the last evaluated one).

    Returns (triangles : (cuts,) ints, volumes : {cut: volume} at the run's checkpoints).
    """
    import manifold3d as m3d
    import numpy as np

    def to_manifold(mesh):
        return m3d.Manifold(m3d.Mesh64(np.ascontiguousarray(mesh.vertices, dtype=np.float64),
                                       np.ascontiguousarray(mesh.faces, dtype=np.uint64)))

    wanted = {cut for cut, _, _ in run.checkpoints}
    stock = to_manifold(run.sim.job.stock.build())
    if tolerance is not None:
        stock = stock.set_tolerance(tolerance)
    triangles, volumes = [], {}
    for record in run.records:
        if record.start != record.end:
            solid = run.sim.tool_plan(record.tool).sweep(np.array(record.start), np.array(record.end))
            if solid is not None:
                stock = stock - to_manifold(solid)
        if record.index % evaluate_every == 0 or record.index in wanted or not triangles:
            triangles.append(stock.num_tri())
        else:
            triangles.append(triangles[-1])
        if record.index in wanted:
            volumes[record.index] = stock.volume()
    return triangles, volumes


def load(name: str) -> dict:
    with open(data_path(name), encoding="utf-8") as handle:
        return json.load(handle)


def dump(data: dict) -> str:
    """JSON with one top-level key per line and one checkpoint per line: small, diffable."""
    lines = []
    for key, value in data.items():
        if key == "checkpoints":
            rows = ",\n".join("    " + json.dumps(row) for row in value)
            lines.append(f"  {json.dumps(key)}: [\n{rows}\n  ]")
        else:
            lines.append(f"  {json.dumps(key)}: {json.dumps(value)}")
    return "{\n" + ",\n".join(lines) + "\n}\n"
