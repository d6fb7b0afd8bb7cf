"""Run LinuxCNC's standalone interpreter `rs274` on a program and read its canonical output.

The reference for millsim's G-code interpreter (tests/test_gcode.py). rs274 is found at the path in
the environment variable MILLSIM_RS274, else at /tmp/lcnc/usr/bin/rs274; to get it without
installing LinuxCNC (see ../shared/gcode/SOURCES.md):

    apt-get download linuxcnc-uspace libboost-python1.74.0
    mkdir -p /tmp/lcnc && for f in linuxcnc-uspace_*.deb libboost-python1.74.0_*.deb; do dpkg -x "$f" /tmp/lcnc; done

What rs274 prints (canon.txt) and how it is read here:

* positions are in the program's units at the time (USE_LENGTH_UNITS), with 4 decimals, in the
  active coordinate system (SET_G5X_OFFSET, SET_G92_OFFSET printed separately, in program units);
* ARC_FEED(first_end, second_end, first_centre, second_centre, rotation, normal_end, a, b, c) in
  the plane of the last SELECT_PLANE: XY = (X, Y; Z), XZ = (Z, X; Y), YZ = (Y, Z; X);
  rotation = +turns counter-clockwise, -turns clockwise;
* the standalone rs274 keeps its tool table and parameter (.var) file in inches: lengths written
  to them here are divided by 25.4;
* an error stops the run (-n 2); it is printed on stderr as the message, then the offending line.

Golden data: the canonical output of rs274 for the fixture programs in tests/data/gcode/ is stored
next to them (`<run>.canon`), so the comparisons also run where rs274 is absent. Regenerate with

    python tests/gcode_reference.py          # needs rs274; rewrites tests/data/gcode/*.canon

`RefMove.end` is in mm in the offset-free frame "printed + G5x offset + G92 offset", i.e. machine
coordinates of the controlled point minus the tool-length offset; millsim's positions are in the
G54 frame, so `millsim + G54 offset` must equal it. `RefMove.resolution` is half a unit of the last
printed digit in mm, summed over every rounded term that went into the value.
"""
from __future__ import annotations

import os
import re
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

MM_PER_INCH = 25.4
DEFAULT_RS274 = "/tmp/lcnc/usr/bin/rs274"
COORDINATE_SYSTEMS = ("G54", "G55", "G56", "G57", "G58", "G59", "G59.1", "G59.2", "G59.3")
_PLANES = {"CANON_PLANE_XY": (0, 1, 2), "CANON_PLANE_XZ": (2, 0, 1), "CANON_PLANE_YZ": (1, 2, 0)}
_CANON_LINE = re.compile(r"^\s*\d+\s+N\S*\s+([A-Z_0-9]+)\((.*)\)\s*$")
_HALF_DIGIT = 0.5e-4  # rs274 prints %.4f
DATA = Path(__file__).parent / "data" / "gcode"

#: Fixture runs: name -> (program in tests/data/gcode, keyword arguments for both interpreters).
FIXTURE_RUNS: dict[str, tuple[str, dict]] = {
    "arcs": ("arcs.ngc", {}),
    "expressions": ("expressions.ngc", {}),
    "linear": ("linear.ngc", {}),
    "modal": ("modal.ngc", {}),
    "offsets": ("offsets.ngc", dict(tool_table={1: 12.5, 2: 30.0})),
    "offsets_job": ("offsets.ngc", dict(
        tool_table={1: 12.5, 2: 30.0},
        work_offsets={"G54": (100.0, 50.0, -20.0), "G55": (-30.0, 10.0, 5.0), "G59.1": (1.0, 2.0, 3.0)},
        home=(200.0, 150.0, 40.0))),
}


@dataclass(frozen=True)
class RefMove:
    """One motion from rs274, in mm (see the module notes for the frame)."""

    kind: str                           # "rapid" | "feed" | "arc"
    end: tuple[float, float, float]
    resolution: float                   # mm, uncertainty of every coordinate from printing
    feed: float                         # mm/min
    tool: int
    center: tuple[float, float, float] | None = None   # normal coordinate = the start's
    plane: str | None = None            # "XY" | "XZ" | "YZ"
    rotation: int = 0                   # +n ccw, -n cw (n = turns)


@dataclass(frozen=True)
class RefRun:
    moves: list[RefMove]
    error: str | None                   # rs274's message, None if the program ran to its end
    error_text: str | None              # the offending line as rs274 printed it
    canon: str


def find_rs274() -> str | None:
    """Path of a runnable rs274, or None."""
    path = os.environ.get("MILLSIM_RS274", DEFAULT_RS274)
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        return None
    try:
        probe = subprocess.run([path, "-x"], env=_environment(path), capture_output=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return path if b"Usage" in probe.stderr + probe.stdout else None


def _environment(rs274: str) -> dict[str, str]:
    prefix = Path(rs274).resolve().parent.parent          # .../usr
    libs = [str(prefix / "lib"), str(prefix / "lib" / "x86_64-linux-gnu")]
    env = dict(os.environ)
    env["LD_LIBRARY_PATH"] = ":".join(libs + [p for p in env.get("LD_LIBRARY_PATH", "").split(":") if p])
    return env


def run_rs274(program: str | os.PathLike, *, rs274: str | None = None,
              tool_table: Mapping[int, float] | None = None,
              work_offsets: Mapping[str, Sequence[float]] | None = None,
              home: Sequence[float] | None = None, timeout: float = 120.0,
              files: Mapping[str, str] | None = None) -> RefRun:
    """Run rs274 on a program (a path, or the text) and parse what it did.

    tool_table : {tool: length offset mm}; None gives tools 1-99 of length 0
    work_offsets : {"G54".."G59.3": (x, y, z) mm}; home : (x, y, z) machine mm (G28)
    files : {file name: text} written to rs274's working folder, where it finds `o<name> call`'s
        name.ngc
    """
    rs274 = rs274 or find_rs274()
    if rs274 is None:
        raise RuntimeError("rs274 is not available")
    with tempfile.TemporaryDirectory(prefix="millsim_rs274_") as work:
        work_dir = Path(work)
        for file_name, text in (files or {}).items():
            (work_dir / file_name).write_text(text, encoding="latin-1")
        if isinstance(program, os.PathLike):
            source = Path(program)
        else:
            source = work_dir / "program.ngc"
            source.write_text(program, encoding="latin-1")
        tools = tool_table if tool_table is not None else {n: 0.0 for n in range(1, 100)}
        (work_dir / "tool.tbl").write_text(
            "".join(f"T{n} P{n} Z{length / MM_PER_INCH!r}\n" for n, length in sorted(tools.items())
                    if n > 0) or "T1 P1 Z0\n")
        (work_dir / "params.var").write_text(_var_file(work_offsets, home))
        canon_path = work_dir / "canon.txt"
        result = subprocess.run(
            [rs274, "-t", "tool.tbl", "-v", "params.var", "-n", "2", "-g", str(source.resolve()),
             str(canon_path)],
            cwd=work_dir, env=_environment(rs274), stdin=subprocess.DEVNULL, capture_output=True,
            timeout=timeout)
        canon = canon_path.read_text(errors="replace") if canon_path.exists() else ""
    error = error_text = None
    if result.returncode != 0:
        lines = [line for line in result.stderr.decode(errors="replace").splitlines()
                 if line.strip() and line.strip() != "executing"]
        error = lines[-2] if len(lines) >= 2 else (lines[-1] if lines else f"rs274 exit {result.returncode}")
        error_text = lines[-1] if len(lines) >= 2 else None
    return RefRun(moves=parse_canon(canon), error=error, error_text=error_text, canon=canon)


def _var_file(work_offsets: Mapping[str, Sequence[float]] | None, home: Sequence[float] | None) -> str:
    values: dict[int, float] = {5220: 1.0}
    for axis, value in enumerate(home or (0.0, 0.0, 0.0)):
        values[5161 + axis] = value / MM_PER_INCH
    for name, offset in (work_offsets or {}).items():
        base = 5221 + 20 * COORDINATE_SYSTEMS.index(name.upper())
        for axis, value in enumerate(offset):
            values[base + axis] = value / MM_PER_INCH
    return "".join(f"{index}\t{value!r}\n" for index, value in sorted(values.items()))


def _numbers(arguments: str) -> list[float]:
    return [float(token) for token in re.split(r"[,\s]+", arguments.strip()) if token]


def parse_canon(canon: str) -> list[RefMove]:
    """Motions of a canon.txt, in mm, in the offset-free frame (see the module notes)."""
    scale = 1.0
    plane = (0, 1, 2)
    plane_name = "XY"
    g5x = [0.0, 0.0, 0.0]
    g92 = [0.0, 0.0, 0.0]
    offset_resolution = 0.0
    feed = 0.0
    tool = 0
    position = [0.0, 0.0, 0.0]
    moves: list[RefMove] = []
    for raw in canon.splitlines():
        match = _CANON_LINE.match(raw)
        if not match:
            continue
        name, arguments = match.groups()
        if name == "USE_LENGTH_UNITS":
            scale = MM_PER_INCH if "INCHES" in arguments else 1.0
        elif name == "SELECT_PLANE":
            plane = _PLANES[arguments.strip()]
            plane_name = arguments.strip()[-2:]
        elif name in ("SET_G5X_OFFSET", "SET_G92_OFFSET"):
            values = _numbers(arguments)
            xyz = values[1:4] if name == "SET_G5X_OFFSET" else values[0:3]
            target = g5x if name == "SET_G5X_OFFSET" else g92
            target[:] = [v * scale for v in xyz]
            offset_resolution = _HALF_DIGIT * scale * (any(g5x) + any(g92))
        elif name == "SET_FEED_RATE":
            feed = _numbers(arguments)[0] * scale
        elif name == "CHANGE_TOOL":
            tool = int(_numbers(arguments)[0])
        elif name in ("STRAIGHT_TRAVERSE", "STRAIGHT_FEED", "ARC_FEED"):
            raw_values = _numbers(arguments)
            values = [v * scale for v in raw_values]
            resolution = _HALF_DIGIT * scale + offset_resolution
            shift = [g5x[i] + g92[i] for i in range(3)]
            if name == "ARC_FEED":
                first, second, normal = plane
                end = [0.0, 0.0, 0.0]
                end[first], end[second], end[normal] = values[0], values[1], values[5]
                end = [end[i] + shift[i] for i in range(3)]
                center = list(position)
                center[first] = values[2] + shift[first]
                center[second] = values[3] + shift[second]
                moves.append(RefMove("arc", tuple(end), resolution, feed, tool, tuple(center),
                                     plane_name, int(raw_values[4])))
            else:
                end = [values[i] + shift[i] for i in range(3)]
                moves.append(RefMove("rapid" if name == "STRAIGHT_TRAVERSE" else "feed", tuple(end),
                                     resolution, feed, tool))
            position = end
    return moves


# ---------------------------------------------------------------------------------------------
# comparison geometry: how far a polyline is from an arc
# ---------------------------------------------------------------------------------------------
def segment_distance(p, a, b):
    """Distance from points p to segments [a, b]: all (m, 3) float64 -> (m,) float64."""
    ab = b - a
    length2 = np.einsum("ij,ij->i", ab, ab)
    t = np.where(length2 > 0.0, np.einsum("ij,ij->i", p - a, ab) / np.where(length2 > 0, length2, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def deviation_from_arc(points, geometry, samples: int = 16) -> float:
    """Largest distance, both ways, between a polyline and an arc (millsim.toolpath.arcs.ArcGeometry).

    points : (k, 3) float64, k - 1 chords meant to follow the arc from its start to its end.
    Polyline -> arc: each chord sample is compared with the arc point at the same angle about the
    centre (the exact distance for a planar circle, an upper bound for helices and spirals).
    Arc -> polyline: each arc sample is compared with the nearby chords (point-segment distance,
    an upper bound of the distance to the polyline).
    """
    n = len(points) - 1
    a, b = points[:-1], points[1:]
    t = np.linspace(0.0, 1.0, samples)
    q = (a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]).reshape(-1, 3)
    s0 = ((np.arange(n)[:, None] + t[None, :]) / n).reshape(-1)
    rel = q - geometry.center
    phi = np.arctan2(rel @ geometry.v, rel @ geometry.u)
    alpha = geometry.direction * (phi - geometry.start_angle)
    alpha += 2.0 * np.pi * np.round((s0 * geometry.sweep - alpha) / (2.0 * np.pi))
    s_same = np.clip(alpha / geometry.sweep, 0.0, 1.0)
    to_arc = np.linalg.norm(q - geometry.points(s_same), axis=1).max()

    s = np.linspace(0.0, 1.0, n * samples + 1)
    curve = geometry.points(s)
    index = np.clip(np.floor(s * n).astype(np.int64), 0, n - 1)
    best = np.full(len(s), np.inf)
    for shift in range(-2, 3):
        j = np.clip(index + shift, 0, n - 1)
        best = np.minimum(best, segment_distance(curve, a[j], b[j]))
    return float(max(to_arc, best.max()))


def regenerate_golden() -> None:
    """Rewrite tests/data/gcode/<run>.canon from rs274 for every FIXTURE_RUNS entry."""
    rs274 = find_rs274()
    if rs274 is None:
        raise SystemExit("rs274 is not available: set MILLSIM_RS274 (see this module's docstring)")
    for name, (program, job) in FIXTURE_RUNS.items():
        run = run_rs274(DATA / program, rs274=rs274, **job)
        if run.error:
            raise SystemExit(f"{program}: rs274 failed: {run.error} ({run.error_text})")
        (DATA / f"{name}.canon").write_text(run.canon)
        print(f"{name}.canon: {len(run.moves)} moves")


if __name__ == "__main__":
    regenerate_golden()
