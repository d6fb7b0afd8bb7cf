"""The `millsim` command: `millsim run JOB.yaml` simulates a job, `millsim check JOB.yaml` validates one.

    millsim run JOB.yaml [--out DIR] [--no-render] [--max-cuts N] [--frames-every N] [--resume] [--debug]
    millsim check JOB.yaml [--debug]

`run` writes into the output folder (the job's `output.dir`, or `--out`):

    final.stl, final.ply      the workpiece (PLY: binary, float64 vertices, shared indices: lossless)
    stats.csv                 one row per cut, moves in air included (see STATS_COLUMNS); points and
                              volumes as `repr` floats, which read back bit for bit
    summary.json              totals, times, warnings
    tool_T<n>.ply             the exact cutter mesh each used tool cut with
    frames/cut_NNNNNN.png     every `frames_every` cuts (NNNNNN = CutRecord.index), and frames/final.png;
                              an earlier run's frames there are removed first
    growth.png                triangles and volume against the cut number
    checkpoint.npz            while a run is unfinished (millsim/job/checkpoint.py): every
                              `simulation.checkpoint_every` cuts once
                              `simulation.checkpoint_min_seconds` have passed since the last,
                              on Ctrl-C and at a resource limit; removed once every other output
                              is written

Every file is written to a temporary name and renamed into place; temporaries a killed run left
are removed when the next run starts. Nothing is written before the job and its program have been
read and checked. `--no-render` writes no images at all (no frames, no growth.png), so timing runs
measure the simulation only.

`--resume` carries on from the checkpoint (refused if the job, program, stock or tools changed):
the outputs are those of an uninterrupted run, `final.*` bit for bit and `stats.csv` row for row
except the `ms` column, which is timing.

Exit codes, decided in one place (`main`): 0 success; 2 bad input (any `MillsimError`: job file,
G-code, meshes, checkpoint; or an OS error reading / writing files), reported as one line on stderr,
`FILE:LINE: message` or `FILE: key.path: message`; 3 an internal error, reported with the cut and
program line being processed, or a resource limit (`simulation.max_triangles`, memory), reported
with its cut and line after a checkpoint; 130 interrupted (Ctrl-C: the current cut is finished and
a checkpoint written), 143 terminated by SIGTERM (the same, for schedulers and shutdowns).
`--debug` adds the traceback.
"""
from __future__ import annotations

import argparse
import atexit
import contextlib
import dataclasses
import datetime
import json
import math
import os
import re
import signal
import sys
import threading
import time
import traceback
from typing import Any, TextIO

from millsim.errors import BooleanError, FinalCheckError, InputError, LimitError, MillsimError
from millsim.files import write_atomic
from millsim.milling.program import check_program

__all__ = ["main", "STATS_COLUMNS", "EXIT_OK", "EXIT_INPUT", "EXIT_INTERNAL", "EXIT_INTERRUPTED"]

EXIT_OK = 0
EXIT_INPUT = 2
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130

STATS_COLUMNS = ("cut", "line", "kind", "x0", "y0", "z0", "x1", "y1", "z1",
                 "triangles", "vertices", "volume", "removed", "ms")

_SUMMARY_FIELDS = ("cuts", "air_moves", "triangles_final", "triangles_peak", "volume_initial",
                   "volume_final", "removed", "seconds", "nudged_cuts")
_PROGRESS_INTERVAL = 0.1  # s between progress redraws
#: Warnings written to stderr at the end of a run, the first ones; summary.json holds them all
#: (a tool too short for the program's depth warns on thousands of cuts).
SHOWN_WARNINGS = 20


# ---------------------------------------------------------------------------------------- helpers
def _float(x) -> str:
    """Shortest string that reads back to the same float64 (`repr`; numpy scalars made plain)."""
    return repr(float(x))


def _stats_row(record) -> str:
    """The row of `record` in stats.csv (STATS_COLUMNS), floats as `_float` writes them."""
    (x0, y0, z0), (x1, y1, z1) = record.start, record.end
    return "%d,%d,%s,%r,%r,%r,%r,%r,%r,%d,%d,%r,%r,%.3f\n" % (
        record.index, record.line, record.kind, float(x0), float(y0), float(z0), float(x1), float(y1), float(z1),
        record.triangles, record.vertices, float(record.volume), float(record.removed), float(record.ms))


def _json_default(value):
    try:
        import numpy as np

        if isinstance(value, np.generic):
            return value.item()
        if isinstance(value, np.ndarray):
            return value.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(value, (set, frozenset, tuple)):
        return list(value)
    return str(value)


def _finite_or_none(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class _Status:
    """What the run is doing, for the message of an internal error."""

    def __init__(self):
        self.stage = "starting"
        self.record = None      # the last CutRecord completed
        self.checkpoint = None  # (path, cut) of the last checkpoint written
        self.signal = None      # the signal that asked for a stop (SIGINT, SIGTERM), if any

    def where(self, exc: BaseException) -> str:
        cut = getattr(exc, "cut", None)
        line = getattr(exc, "line", None)
        if cut is not None or line is not None:
            parts = [f"cut {cut}" if cut is not None else None, f"line {line}" if line is not None else None]
            return f"while {self.stage} ({', '.join(p for p in parts if p)})"
        if self.record is None:
            return f"while {self.stage}" + (" (before the first cut)" if self.stage == "simulating" else "")
        r = self.record
        if self.stage == "simulating":
            return (f"while simulating the cut after cut {r.index} "
                    f"(the last completed cut came from program line {r.line})")
        return f"while {self.stage} (cut {r.index}, program line {r.line})"


class _Progress:
    """A one-line progress display on stderr, redrawn with \\r; silent when stderr is no terminal."""

    def __init__(self, stream: TextIO, total: int | None, enabled: bool):
        self.stream = stream
        self.total = total
        self.enabled = enabled
        self.started = time.perf_counter()
        self.last_draw = -math.inf
        self.width = 0
        self.done = 0
        self.triangles = 0

    def update(self, record) -> None:
        self.done += 1
        self.triangles = int(record.triangles)
        now = time.perf_counter()
        if self.enabled and now - self.last_draw >= _PROGRESS_INTERVAL:
            self.last_draw = now
            self._draw(now)

    def _draw(self, now: float) -> None:
        elapsed = max(now - self.started, 1e-9)
        rate = self.done / elapsed
        if self.total:
            filled = min(20, int(20 * self.done / self.total))
            head = f"[{'#' * filled}{'.' * (20 - filled)}] {self.done:,}/{self.total:,} cuts"
        else:
            head = f"{self.done:,} cuts"
        text = f"{head}  {rate:,.1f} cuts/s  {self.triangles:,} triangles  {elapsed:,.1f} s"
        self.stream.write("\r" + text.ljust(self.width))
        self.stream.flush()
        self.width = len(text)

    def finish(self) -> None:
        if self.enabled and self.done:
            self._draw(time.perf_counter())
            self.stream.write("\n")
            self.stream.flush()


def _tool_mesh(job, number: int):
    from millsim.errors import ConfigError

    try:
        return job.tools[number].mesh()
    except InputError as exc:
        raise ConfigError(str(exc), job.file, f"tools.{number}") from exc


# ---------------------------------------------------------------------------------------- check
def _cmd_check(args, status: _Status, out: TextIO, err: TextIO) -> int:
    from millsim.job.config import display_path, load_job
    from millsim.toolpath import linearize, parse_program

    status.stage = "loading the job"
    job = load_job(args.job)
    status.stage = "loading the stock"
    stock = job.stock.build()
    status.stage = "parsing the program"
    program = parse_program(job.toolpath, **job.program_options())
    check_program(job, program)
    status.stage = "counting the linear cuts"
    kinds = {"rapid": 0, "feed": 0, "arc": 0}
    cuts = 0
    for move in program.moves:
        kinds[move.kind] = kinds.get(move.kind, 0) + 1
        cuts += len(linearize(move, job.machine.arc_tolerance)) - 1
    status.stage = "building the cutter meshes"
    used = [t for t in program.tools_used if t in job.tools] or list(job.tools)[:1]
    tool_text = []
    for number in used:
        mesh = _tool_mesh(job, number)
        c = job.tools[number]
        tool_text.append(f"T{number} {c.type} {c.diameter:g} mm ({len(mesh.faces)} triangles)")
    for line, message in program.warnings:
        err.write(f"{display_path(program.filename)}:{line}: warning: {_one_line(message)}\n")
    lo, hi = stock.bounds
    size = " x ".join(f"{b - a:g}" for a, b in zip(lo, hi))
    out.write(f"{job.file}: ok\n"
              f"  program  {program.filename}: {len(program.moves):,} moves "
              f"({kinds['rapid']:,} rapid, {kinds['feed']:,} feed, {kinds['arc']:,} arc), "
              f"{cuts:,} linear cuts at arc tolerance {job.machine.arc_tolerance:g} mm; "
              f"ends with {program.end} at line {program.end_line}\n"
              f"  tools    {', '.join(tool_text)}\n"
              f"  stock    {'box' if job.stock.is_box else job.stock.mesh} {size} mm, "
              f"{len(stock.faces):,} triangles\n")
    return EXIT_OK


# ---------------------------------------------------------------------------------------- run
def _apply_overrides(job, args):
    output = job.output
    if args.out is not None:
        output = dataclasses.replace(output, dir=os.path.abspath(args.out))
    if args.frames_every is not None:
        output = dataclasses.replace(output, frames_every=args.frames_every)
    simulation = job.simulation
    if args.max_cuts is not None:
        simulation = dataclasses.replace(simulation, max_cuts=args.max_cuts)
    return dataclasses.replace(job, output=output, simulation=simulation)


class _InterruptRequest:
    """Ctrl-C (SIGINT) or SIGTERM (a scheduler, `kill`, a shutdown) during the cuts asks for a
    stop at the end of the current cut, where the workpiece is whole and a checkpoint can be
    written (an interrupt in the middle of a cut would leave it half changed); a second signal
    stops at once. Installed only in the main thread (signals reach no other)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, err: TextIO, status):
        self.err = err
        self.status = status
        self.requested = False
        self.previous = {}

    def _handle(self, signum, frame) -> None:
        self.status.signal = signum
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        name = signal.Signals(signum).name
        self.err.write(f"\nmillsim: {name}: finishing the current cut to write a checkpoint "
                       "(the same signal again stops at once)\n")
        self.err.flush()

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for number in self.SIGNALS:
                self.previous[number] = signal.signal(number, self._handle)
        return self

    def __exit__(self, *exc_info) -> None:
        for number, handler in self.previous.items():
            signal.signal(number, handler)
        self.previous = {}


#: Temporary names this command and the mesh / image writers use (`name.tmpPID`, `.name.tmpPID`,
#: `.stem.tmpPID.png`); a run killed while writing leaves one behind.
_TEMPORARY = re.compile(r"\.?[^/]+\.tmp[0-9]+(\.png)?")


def _remove_leftover_temporaries(folder: str) -> None:
    """Delete the temporary files a killed run left in `folder` (they are never complete files)."""
    if not os.path.isdir(folder):
        return
    for name in os.listdir(folder):
        if _TEMPORARY.fullmatch(name) and os.path.isfile(os.path.join(folder, name)):
            os.remove(os.path.join(folder, name))


def _remove_stale_frames(frames_dir: str) -> None:
    """Delete the frames an earlier run left (only names this command writes), so that frames/
    holds this run's frames alone even when frames_every changed."""
    for name in os.listdir(frames_dir):
        if re.fullmatch(r"cut_[0-9]{6,}\.png|final\.png", name):
            os.remove(os.path.join(frames_dir, name))


def _summary_dict(summary) -> dict[str, Any]:
    if dataclasses.is_dataclass(summary):
        data = dataclasses.asdict(summary)
    else:
        data = {name: getattr(summary, name) for name in _SUMMARY_FIELDS + ("warnings",) if hasattr(summary, name)}
    data["warnings"] = [{"line": int(line), "message": str(message)}
                        for line, message in getattr(summary, "warnings", [])]
    return {k: _finite_or_none(v) for k, v in data.items()}


def _cmd_run(args, status: _Status, out: TextIO, err: TextIO) -> int:
    from millsim.errors import CheckpointError
    from millsim.job.config import display_path, load_job

    wall_start = time.perf_counter()
    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    status.stage = "loading the job"
    job = _apply_overrides(load_job(args.job), args)
    out_dir = job.output.dir
    render = not args.no_render
    frames_every = job.output.frames_every if render else 0
    image_size = tuple(job.output.image_size)
    frames_dir = os.path.join(out_dir, "frames")

    status.stage = "setting up the simulation"
    from millsim.job import checkpoint
    from millsim.milling.simulation import (
        Simulation,  # after the job is read: a bad job fails without numba
    )

    sim = Simulation(job)     # parses the program: bad input fails here, before any file is written
    renderer = None
    bounds = volume0 = None
    if render:
        from millsim.job import render as renderer

        start_mesh = sim.workpiece_mesh()
        bounds = start_mesh.bounds        # one camera for every frame of the run, resumed or not
        volume0 = start_mesh.volume
    resumed = None
    if args.resume:
        status.stage = "reading the checkpoint"
        resumed = checkpoint.load(out_dir, job)
        if job.simulation.max_cuts is not None and resumed.cuts > job.simulation.max_cuts:
            raise CheckpointError(f"{display_path(resumed.path)}: the checkpoint is after cut "
                                  f"{resumed.cuts}, beyond max_cuts ({job.simulation.max_cuts})")
        checkpoint.restore(sim, resumed)
    resumed_after = None if resumed is None else resumed.cuts  # the run carries its summary on
    os.makedirs(frames_dir if render else out_dir, exist_ok=True)
    for folder in (out_dir, frames_dir):
        _remove_leftover_temporaries(folder)
    if render and resumed is None:
        _remove_stale_frames(frames_dir)

    rows: list[str] = []
    frames: list[str] = []
    if resumed is not None:
        rows = list(resumed.extra["rows"])
        frames = list(resumed.extra["frames"])
    columns = [row.split(",") for row in rows]
    cut_numbers: list[int] = [int(c[0]) for c in columns]
    triangle_counts: list[int] = [int(c[9]) for c in columns]
    volumes: list[float] = [float(c[11]) for c in columns]
    render_seconds = 0.0
    total = getattr(sim, "total_cuts", None) or job.simulation.max_cuts
    progress = _Progress(err, total, enabled=err.isatty() if hasattr(err, "isatty") else False)
    progress.done = len(rows)
    checkpoint_every = job.simulation.checkpoint_every
    checkpoint_gap = job.simulation.checkpoint_min_seconds
    checkpoint_time = time.monotonic()  # of the last checkpoint (the run's start before the first)
    interrupt = _InterruptRequest(err, status)

    writer = checkpoint.Writer()

    def checkpointing(step) -> None:
        """step() (the writer's save or wait) as the stage an error names, then the newest
        checkpoint written in `status` (for the messages that name it)."""
        stage, status.stage = status.stage, "writing a checkpoint"
        try:
            step()
        finally:
            status.checkpoint = writer.last
        status.stage = stage

    def write_checkpoint(wait: bool = False) -> None:
        """A checkpoint after the cut just recorded, written in the background unless `wait`."""
        nonlocal checkpoint_time
        checkpoint_time = time.monotonic()
        checkpointing(lambda: writer.save(out_dir, sim, sim.summary, {"rows": rows, "frames": frames}, wait=wait))

    def frame(name: str, cut: int, triangles: int, removed: float, tool_mesh=None) -> None:
        nonlocal render_seconds
        t0 = time.perf_counter()
        renderer.render_frame(sim.workpiece_mesh(), os.path.join(frames_dir, name), cut=cut,
                              triangles=triangles, removed=removed, image_size=image_size,
                              tool_mesh=tool_mesh, bounds=bounds)
        frames.append(f"frames/{name}")
        render_seconds += time.perf_counter() - t0

    def on_cut(record) -> None:
        status.record = record
        rows.append(_stats_row(record))
        cut_numbers.append(int(record.index))
        triangle_counts.append(int(record.triangles))
        volumes.append(float(record.volume))
        progress.update(record)
        if frames_every and record.index % frames_every == 0:
            status.stage = "rendering a frame"
            tool = sim.tool_meshes.get(record.tool)
            placed = tool.transformed(translation=record.end) if tool is not None else None
            frame(f"cut_{int(record.index):06d}.png", int(record.index), int(record.triangles),
                  volume0 - float(record.volume), placed)
            status.stage = "simulating"
        if (checkpoint_every and record.index % checkpoint_every == 0
                and time.monotonic() - checkpoint_time >= checkpoint_gap):
            write_checkpoint()
        if interrupt.requested:
            write_checkpoint(wait=True)
            raise KeyboardInterrupt

    def write_stats() -> None:
        def lines(handle):
            handle.write(",".join(STATS_COLUMNS) + "\n")
            handle.writelines(rows)

        write_atomic(os.path.join(out_dir, "stats.csv"), lines)

    def write_summary(summary, outcome: dict, extra: dict) -> dict:
        data = _summary_dict(summary)
        data.update({
            "outcome": outcome,
            "job": os.path.abspath(job.file),
            "toolpath": job.toolpath,
            "output_dir": out_dir,
            "started": started,
            "resumed_after_cut": resumed_after,
            "records": len(rows),
            **extra,
            "frames": frames,
            "warning_count": len(data["warnings"]),
        })
        write_atomic(os.path.join(out_dir, "summary.json"),
                     lambda h: (json.dump(data, h, indent=2, default=_json_default), h.write("\n")))
        return data

    def stopped(exc: Exception) -> None:
        """stats.csv and summary.json for the cuts the run made, saying how it ended, beside its
        checkpoint: after a limit or a failed final check the workpiece is that of a complete
        cut, and a checkpoint of it is written; after another internal error the last periodic
        checkpoint stays (the failed cut was undone, but nothing else is trusted)."""
        code, line = _failure(exc, status)
        if isinstance(exc, (LimitError, FinalCheckError)):
            write_checkpoint(wait=True)
        else:
            with contextlib.suppress(Exception):  # the run's own error is the one to report
                checkpointing(writer.wait)
        if code != EXIT_INTERNAL:
            return  # bad input found on the way: as before the run, nothing more is written
        stage, status.stage = status.stage, "writing stats.csv and summary.json after the error"
        write_stats()
        write_summary(sim.summary, {
            "status": "stopped at a limit" if isinstance(exc, LimitError) else "internal error",
            "exit_code": code, "error": line, "stage": stage,
            "after_cut": status.record.index if status.record is not None else 0,
            "checkpoint": status.checkpoint[0] if status.checkpoint else None,
        }, {"times": {"simulation": float(sim.summary.seconds), "total": time.perf_counter() - wall_start}})
        status.stage = stage

    status.stage = "simulating"
    try:
        with interrupt:
            summary = (sim.run(on_cut=on_cut) if resumed is None else
                       sim.run(on_cut=on_cut, resume=resumed.summary))
    except KeyboardInterrupt:
        with contextlib.suppress(Exception):  # the interrupt is the one to report
            checkpointing(writer.wait)
        raise
    except Exception as exc:
        stopped(exc)
        raise
    finally:
        progress.finish()
    checkpointing(writer.wait)   # on disk before the outputs, which end with its removal

    status.stage = "writing the outputs"
    t_write = time.perf_counter()
    final = sim.workpiece_mesh()
    final.save(os.path.join(out_dir, "final.stl"))
    final.save(os.path.join(out_dir, "final.ply"))
    tool_files = {}
    for number, mesh in sorted(sim.tool_meshes.items()):
        name = f"tool_T{int(number)}.ply"
        mesh.save(os.path.join(out_dir, name))
        tool_files[int(number)] = name
    write_stats()
    write_seconds = time.perf_counter() - t_write

    if render:
        status.stage = "rendering the final frame"
        last_cut = cut_numbers[-1] if cut_numbers else 0
        frame("final.png", last_cut, len(final.faces), float(summary.removed))
        status.stage = "plotting growth.png"
        t0 = time.perf_counter()
        renderer.render_growth(cut_numbers, triangle_counts, volumes, os.path.join(out_dir, "growth.png"))
        render_seconds += time.perf_counter() - t0

    status.stage = "writing summary.json"
    data = write_summary(summary, {"status": "done", "exit_code": EXIT_OK}, {
        "triangles_final_mesh": len(final.faces),
        "vertices_final_mesh": len(final.compact().vertices),
        "tools": {f"T{n}": {**dataclasses.asdict(job.tools[n]), "file": f,
                            "triangles": len(sim.tool_meshes[n].faces)}
                  for n, f in tool_files.items() if n in job.tools},
        "times": {"simulation": float(summary.seconds), "render": render_seconds,
                  "write": write_seconds, "total": time.perf_counter() - wall_start},
    })
    warnings = data["warnings"]
    # every output is complete: the checkpoint would only resume a finished run
    if os.path.exists(os.path.join(out_dir, checkpoint.FILE_NAME)):
        os.remove(os.path.join(out_dir, checkpoint.FILE_NAME))

    program_name = display_path(job.toolpath)
    for w in warnings[:SHOWN_WARNINGS]:
        err.write(f"{program_name}:{w['line']}: warning: {_one_line(w['message'])}\n")
    if len(warnings) > SHOWN_WARNINGS:
        err.write(f"{program_name}: warning: {len(warnings) - SHOWN_WARNINGS:,} more warnings, every one in "
                  f"{display_path(os.path.join(out_dir, 'summary.json'))}\n")
    out.write(f"{display_path(out_dir)}: {int(summary.cuts):,} cuts ({int(summary.air_moves):,} in air), "
              f"{len(final.faces):,} triangles, removed {float(summary.removed):,.3f} mm³ "
              f"in {float(summary.seconds):,.2f} s"
              + (f", {len(warnings)} warning{'s' * (len(warnings) != 1)}" if warnings else "") + "\n")
    return EXIT_OK


# ---------------------------------------------------------------------------------------- main
def _non_negative(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _positive(text: str) -> int:
    value = _non_negative(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _parser() -> argparse.ArgumentParser:
    from millsim.version import DESCRIPTION

    # --debug is accepted before and after the command; SUPPRESS keeps the subcommand's parser
    # from resetting a --debug given before it
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show tracebacks of errors")
    parser = argparse.ArgumentParser(prog="millsim", description=DESCRIPTION)
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    try:
        from importlib.metadata import version

        parser.add_argument("--version", action="version", version=f"millsim {version('millsim')}")
    except Exception:  # pragma: no cover - not installed as a distribution
        pass
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    run = commands.add_parser("run", parents=[common], help="simulate a job and write its outputs",
                              description="Simulate a job: sweep the cutter along every move and "
                                          "subtract it from the stock; write meshes, stats and images.")
    run.add_argument("job", metavar="JOB.yaml", help="the job file")
    run.add_argument("--out", metavar="DIR", help="output folder (default: the job's output.dir)")
    run.add_argument("--no-render", action="store_true", help="write no images (frames, growth.png)")
    run.add_argument("--max-cuts", type=_positive, metavar="N", help="stop after N cuts")
    run.add_argument("--frames-every", type=_non_negative, metavar="N",
                     help="a frame every N cuts (0: none; default: the job's output.frames_every)")
    run.add_argument("--resume", action="store_true",
                     help="carry on from the checkpoint in the output folder (same job, same program)")
    run.set_defaults(handler=_cmd_run)
    check = commands.add_parser("check", parents=[common], help="validate a job and parse its program",
                                description="Validate a job file, its stock, tools and G-code program "
                                            "without simulating.")
    check.add_argument("job", metavar="JOB.yaml", help="the job file")
    check.set_defaults(handler=_cmd_check)
    return parser


def entry() -> None:
    """The `millsim` command (and `python -m millsim`): `main`, then a prompt exit.

    Python's own shutdown tears down every module and object once the command is done, numba's
    compiled code among them: 0.3 to 0.75 s after a bear.nc run here, for nothing the finished
    command needs. Every output is written and closed by then (atomically, see millsim.files).
    So the exit handlers run, the standard streams are flushed, and the process ends with the
    exit code, without that teardown."""
    code = main()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken pipe: nothing more can reach it
            pass
    os._exit(code)


def _failure(exc: BaseException, status: _Status) -> tuple[int, str]:
    """(exit code, the one line on stderr) for an error that ends a command."""
    if isinstance(exc, LimitError):  # a resource limit after a complete cut: stopped with a checkpoint
        saved = f"; checkpoint {status.checkpoint[0]}" if status.checkpoint else ""
        return EXIT_INTERNAL, _one_line(f"millsim: stopped at {exc}{saved} (raise the limit or free memory, "
                                        "then run again with --resume)")
    if isinstance(exc, BooleanError):  # the engine failed, or the final check: internal
        return EXIT_INTERNAL, _one_line(f"millsim: internal error: {exc}")
    if isinstance(exc, MillsimError) and not isinstance(exc, BooleanError):
        return EXIT_INPUT, _one_line(str(exc))
    if isinstance(exc, OSError):
        where = exc.filename if exc.filename is not None else "millsim"
        return EXIT_INPUT, _one_line(f"{where}: {exc.strerror or exc} (while {status.stage})")
    return EXIT_INTERNAL, _one_line(f"millsim: internal error {status.where(exc)}: {type(exc).__name__}: {exc}")


def main(argv: list[str] | None = None) -> int:
    """Run the millsim command line; return the exit code (see the module docstring)."""
    out, err = sys.stdout, sys.stderr
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors: argparse has printed already
        return exc.code if isinstance(exc.code, int) else EXIT_INPUT
    if args.command is None:
        parser.print_usage(err)
        err.write("millsim: error: give a command: run or check\n")
        return EXIT_INPUT
    status = _Status()
    try:
        return args.handler(args, status, out, err)
    except KeyboardInterrupt:
        done = f" after cut {status.record.index}" if status.record is not None else ""
        saved = ""
        if status.checkpoint:
            path, cut = status.checkpoint
            saved = f"; checkpoint after cut {cut} in {path} (continue with --resume)"
        err.write(f"\nmillsim: interrupted{done}{saved}\n")
        # 130 for Ctrl-C, 128 + n for another signal n (143 for SIGTERM), as shells report them
        return EXIT_INTERRUPTED if status.signal in (None, signal.SIGINT) else 128 + int(status.signal)
    except Exception as exc:  # noqa: BLE001 - the one place errors become an exit code
        if args.debug:
            traceback.print_exc(file=err)
        code, line = _failure(exc, status)
        hint = ("" if args.debug or code != EXIT_INTERNAL or isinstance(exc, LimitError)
                else " (run with --debug for the traceback)")
        err.write(line + hint + "\n")
        return code
    finally:
        out.flush()
        err.flush()


if __name__ == "__main__":  # pragma: no cover
    entry()
