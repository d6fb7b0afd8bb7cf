"""The simulation loop: G-code moves -> linear cuts -> swept cutters -> local differences.

    sim = Simulation(load_job("configs/demo.yaml"))
    summary = sim.run(on_cut=print)

Every linear cut (arcs are cut into chords within `machine.arc_tolerance`) yields one
`CutRecord`, moves in air included. Toolpath points are snapped to the cutter's binary grid
(2**-20 mm, see millsim/milling/cutter.py), so a swept solid's vertices are exact sums and truly
coplanar configurations stay exactly coplanar across cuts; the snapping moves a point by at
most 2**-21 mm.
"""
from __future__ import annotations

import itertools
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from millsim.compile import warmup
from millsim.errors import BooleanError, ConfigError, FinalCheckError, InputError, LimitError, MillsimError
from millsim.geometry.mesh import Mesh
from millsim.milling.cutter import shank, snap_to_grid
from millsim.milling.limits import Limits
from millsim.milling.program import check_program
from millsim.milling.sweep import prepare
from millsim.milling.workpiece import MAX_NUDGE, PENDING, Workpiece
from millsim.tolerance import is_strict
from millsim.toolpath import linearize, parse_program

#: The environment variable that turns pipelined cutting off when "0" (`Simulation.run`).
PIPELINE_ENV = "MILLSIM_PIPELINE"
#: The cuts of a run cut one after the other before the rest are pipelined: a short job (the
#: demo) gains little from pipelining, and on a cold numba cache it would first compile the
#: check thread's kernel (the cut check again, a few seconds).
PIPELINE_AFTER = 100
#: Removals up to this volume (mm^3, a cube of 1 um side) are rounding, not material (see
#: `_noise_volume`); they still change the mesh but raise no warning.
MATERIAL_VOLUME = 1e-9


def _noise_volume(solid: Mesh, workpiece) -> float:
    """The most a sweep can remove from surfaces an earlier sweep of the same tool cut, without
    touching new material: growth control may leave the surface up to simplify_tolerance inside
    the solid, and a nudged cut moves by up to MAX_NUDGE, over at most the solid's area."""
    return MATERIAL_VOLUME + solid.area * (workpiece.simplify_tolerance + MAX_NUDGE)


@dataclass(frozen=True)
class CutRecord:
    """One linear cut. start / end: (3,) float tuples (mm, work coordinates, as cut)."""

    index: int
    line: int
    kind: str
    start: tuple
    end: tuple
    tool: int
    triangles: int
    vertices: int
    volume: float
    removed: float
    ms: float


@dataclass
class Summary:
    cuts: int = 0
    air_moves: int = 0
    triangles_final: int = 0
    triangles_peak: int = 0
    volume_initial: float = 0.0
    volume_final: float = 0.0
    removed: float = 0.0
    seconds: float = 0.0
    warnings: list = field(default_factory=list)
    final_check: str = ""
    nudged_cuts: int = 0  # cuts made with the sweep moved by a few grid steps (workpiece.NUDGES)


@dataclass
class _Cut:
    """A cut between its start and its record (`Simulation.run`); seconds: the main thread's time
    on it so far."""

    index: int
    line: int
    kind: str
    start: tuple
    end: tuple
    tool: int
    solid: object
    seconds: float


class CutError(BooleanError):
    """An internal failure during one cut; says which cut and which line."""

    def __init__(self, message, cut, line):
        super().__init__(f"cut {cut} (line {line}): {message}")
        self.cut = cut
        self.line = line


def _cut_error(exc: Exception, cut: int, line: int) -> CutError:
    """The CutError for an exception the engine raised in a cut: an internal bug's names its type."""
    if isinstance(exc, MillsimError):
        return CutError(str(exc), cut, line)
    return CutError(f"{type(exc).__name__}: {exc}", cut, line)


class Simulation:
    """A milling job: the stock, the program's linear cuts and the workpiece they cut."""

    def __init__(self, job, pipelined: bool | None = None):
        self.job = job
        # `run` checks each cut on a second thread (see there); MILLSIM_PIPELINE=0 turns it off
        self.pipelined = os.environ.get(PIPELINE_ENV, "1") != "0" if pipelined is None else bool(pipelined)
        self.program = parse_program(job.toolpath, **job.program_options())
        check_program(job, self.program)
        warmup.start("simulate")  # on a cold numba cache, a second process compiles the later kernels
        stock = job.stock.build()
        radius = max(t.diameter for t in job.tools.values()) / 2
        cell = max(radius, 0.5)
        # every move's chords, once: for the tools' reach, the cut count and the cuts themselves
        self._chords = chords = [linearize(m, job.machine.arc_tolerance) for m in self.program.moves]
        self.workpiece = Workpiece(stock, cell_size=cell, simplify_tolerance=job.simulation.simplify_tolerance,
                                   reach=self._reach(chords, radius, cell))
        self.volume_initial = self.workpiece.volume
        self.stock_bounds = stock.bounds
        self.tool_meshes: dict[int, Mesh] = {}
        self._plans = {}
        self._shank_plans = {}  # per tool, the sweep plan of what is above its cutting length
        for tool in dict.fromkeys(self._tool(m) for m in self.program.moves):
            try:  # every cutter the program uses, before any cut: a bad one is the job's error
                self.tool_plan(tool)
            except InputError as exc:
                raise ConfigError(str(exc), job.file, f"tools.{tool}") from exc
        self.total_cuts = sum(len(c) - 1 for c in chords)
        if job.simulation.max_cuts is not None:
            self.total_cuts = min(self.total_cuts, job.simulation.max_cuts)

    def _reach(self, chords, radius, margin):
        """The box the program's tools can reach (their tips' box, grown by the largest radius
        sideways and the longest tool upwards, and by `margin`), or None for no move."""
        if not chords:
            return None
        points = np.concatenate(chords)
        length = max(t.length for t in self.job.tools.values())
        lo = points.min(axis=0) - [radius + margin, radius + margin, margin]
        hi = points.max(axis=0) + [radius + margin, radius + margin, length + margin]
        return lo, hi

    def _material_above(self, cut) -> float:
        """The material left, once `cut` is made, in what its tool sweeps above its cutting
        length (the cutter mesh's top; its shank and holder above do not cut), or 0.0 when it is
        no more than rounding (`_noise_volume`): at once when the tool's top stays above the
        stock on the whole move."""
        length = self.job.tools[cut.tool].length
        if min(cut.start[2], cut.end[2]) + length >= self.stock_bounds[1][2]:
            return 0.0
        plan = self._shank_plans.get(cut.tool)
        if plan is None:
            # high enough to clear the stock's top from the program's lowest point
            lowest = min(float(c[:, 2].min()) for c in self._chords)
            height = math.ceil(self.stock_bounds[1][2] - lowest - length) + 1
            plan = self._shank_plans[cut.tool] = prepare(shank(self.tool_meshes[cut.tool], height))
        solid = plan.sweep(np.array(cut.start), np.array(cut.end))
        if solid is None:
            return 0.0
        volume = self.workpiece.removable(solid)
        return volume if volume > _noise_volume(solid, self.workpiece) else 0.0

    def workpiece_mesh(self) -> Mesh:
        return self.workpiece.mesh()

    def _tool(self, move) -> int:
        tool = move.effective_tool
        return tool if tool else next(iter(self.job.tools))

    def tool_plan(self, tool: int):
        """The sweep plan of a tool number; builds its cutter mesh (`tool_meshes`) on first use."""
        plan = self._plans.get(tool)
        if plan is None:
            mesh = self.job.tools[tool].mesh()
            self.tool_meshes[tool] = mesh
            plan = self._plans[tool] = prepare(mesh)
        return plan

    def linear_cuts(self):
        """(line, kind, p0, p1, tool) for every linear cut, points snapped to the grid."""
        for line, kind, p0, p1, tool, _, _ in self._cuts():
            yield line, kind, p0, p1, tool

    def _cuts(self):
        """`linear_cuts` with each cut's points also as tuples of floats: (line, kind, p0, p1, tool,
        start, end); every chord of the program snapped to the grid in one call."""
        if not self._chords:
            return
        snapped = snap_to_grid(np.concatenate(self._chords))
        rows = [tuple(p) for p in snapped.tolist()]
        at = 0
        for move, chords in zip(self.program.moves, self._chords):
            line, kind, tool = move.line, move.kind, self._tool(move)
            for i in range(at, at + len(chords) - 1):
                yield line, kind, snapped[i], snapped[i + 1], tool, rows[i], rows[i + 1]
            at += len(chords)

    def run(self, on_cut=None, resume=None) -> Summary:
        """Cut every linear move; `on_cut(record)` after each, with `self.summary` up to date.

        resume : the Summary of a checkpoint already restored into this simulation
                 (millsim.job.checkpoint.restore): the run skips the cuts it holds and carries it on.

        Raises CutError (the engine failed) and LimitError (too many triangles, or too little
        memory for the workpiece to grow); a LimitError comes after `on_cut` of its cut, so the
        workpiece and the summary are those of a complete cut, fit for a checkpoint.

        The cuts after the first PIPELINE_AFTER are pipelined (`Workpiece.prepare`, `settle`,
        `finish`; not in strict mode, not on one core): a
        cut's check runs on a second thread while the next cut is prepared, and its record comes
        once the check has passed, before the next cut changes the workpiece. The results are
        those of one cut after the other; a record's `ms` is the time the main thread spent on
        its cut.
        """
        job = self.job
        wp = self.workpiece
        if resume is None:
            summary = Summary(volume_initial=self.volume_initial, triangles_peak=wp.n_faces,
                              warnings=list(self.program.warnings))  # a resumed summary has them
        else:
            summary = resume
        self.summary = summary
        start = time.perf_counter() - summary.seconds
        max_cuts = job.simulation.max_cuts
        strict = job.simulation.strict or is_strict()
        limits = Limits(job.simulation.max_triangles)
        pipelined = self.pipelined and not strict and warmup.cores() > 1  # the check thread spins
        pending = None  # the _Cut committed with its check running

        def complete(cut, removed):
            """The record of a finished cut: the summary's counts, the warnings, `on_cut`."""
            index, line, kind, solid = cut.index, cut.line, cut.kind, cut.solid
            if removed == 0.0:
                summary.air_moves += 1
            elif kind == "rapid" and removed > MATERIAL_VOLUME and removed > _noise_volume(solid, wp):
                summary.warnings.append((line, f"rapid move removes {removed:.6g} mm^3 of material"))
            if solid is not None:
                above = self._material_above(cut)
                if above > 0.0:
                    length = self.job.tools[cut.tool].length
                    summary.warnings.append((line, f"the tool above its cutting length ({length:g} mm) meets "
                                                   f"{above:.6g} mm^3 of material"))
            if strict:
                from millsim.geometry.check import check_or_raise

                try:
                    check_or_raise(wp.mesh(), f"workpiece after cut {index}")
                except MillsimError as exc:
                    raise CutError(str(exc), index, line) from exc
            summary.cuts = index
            summary.seconds = time.perf_counter() - start  # so that a checkpoint carries the time
            summary.removed += removed
            summary.triangles_peak = max(summary.triangles_peak, wp.n_faces)
            record = CutRecord(index, line, kind, cut.start, cut.end,
                               cut.tool, wp.n_faces, wp.n_vertices, wp.volume, removed, 1000.0 * cut.seconds)
            if on_cut is not None:
                on_cut(record)
            problem = limits.problem(wp)
            if problem is not None:
                raise LimitError(problem, index, line)

        def complete_pending():
            """Settle the pending cut (its check, or its redo) and complete it."""
            t = time.perf_counter()
            try:
                removed = wp.settle()
            except Exception as exc:
                raise _cut_error(exc, pending.index, pending.line) from exc
            pending.seconds += time.perf_counter() - t
            complete(pending, removed)

        try:
            for line, kind, p0, p1, tool, start_point, end_point in itertools.islice(self._cuts(), summary.cuts, None):
                index = summary.cuts + 1 + (pending is not None)
                if max_cuts is not None and index > max_cuts:
                    break
                t0 = time.perf_counter()
                solid = prepared = None
                piped = pipelined and index > PIPELINE_AFTER
                if start_point != end_point:
                    solid = self.tool_plan(tool).sweep_between(p0, p1)
                    if piped:
                        try:
                            prepared = wp.prepare(solid)
                        except Exception as exc:
                            raise _cut_error(exc, index, line) from exc
                seconds = time.perf_counter() - t0
                if pending is not None:  # its record before this cut changes the workpiece
                    complete_pending()
                    pending = None
                t1 = time.perf_counter()
                result = 0.0
                if solid is not None:
                    try:
                        result = wp.finish(prepared, solid) if piped else wp.subtract(solid)
                    except Exception as exc:
                        raise _cut_error(exc, index, line) from exc
                cut = _Cut(index, line, kind, start_point, end_point, tool, solid, seconds + time.perf_counter() - t1)
                if result is PENDING:
                    pending = cut
                else:
                    complete(cut, result)
            if pending is not None:
                complete_pending()
                pending = None
        finally:
            wp.cancel()  # stopped by an error: the workpiece as the last record has it
            wp.rest()
        if summary.cuts and summary.removed <= MATERIAL_VOLUME:
            summary.warnings.append((0, "the program never touches the stock"))
        summary.triangles_final = wp.n_faces
        summary.nudged_cuts = wp.nudged
        summary.volume_final = wp.volume
        summary.seconds = time.perf_counter() - start
        # The engine promises a valid workpiece; a broken one is an internal failure, never a result.
        from millsim.geometry.check import check

        try:
            report = check(wp.mesh())
        except Exception as exc:  # the check itself failed (memory, a bug): not a result either
            raise FinalCheckError(f"{type(exc).__name__}: {exc}", summary.cuts) from exc
        summary.final_check = report.summary()
        if not report.is_valid:
            raise FinalCheckError(f"the workpiece is invalid ({report.summary()}); run with "
                                  "simulation.strict: true to find the first cut that breaks it", summary.cuts)
        return summary
