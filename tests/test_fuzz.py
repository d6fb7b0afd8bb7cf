"""Fuzzing (hypothesis, derandomized, no example database, bounded examples: reproducible in CI).

- G-code: random text and mutated lines of the project's own programs never make the interpreter
  or the linearizer raise anything but GCodeError;
- Booleans on near-degenerate inputs (vertices on a coarse grid, boxes tilted by 1e-9 rad, tiny
  triangles, the same cut repeated on the same spot) give a mesh that `check` passes or raise
  BooleanError, never a broken mesh;
- strict mode (`simulation.strict: true`) checks the workpiece after every cut and names the cut
  that broke it.

Run alone with `pytest tests/test_fuzz.py`; raise the example counts locally with
`MILLSIM_FUZZ_EXAMPLES=2000` (the defaults keep the file around a minute).
"""
from __future__ import annotations

import glob
import math
import os

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings, strategies as st

import millsim.boolean as mb
from millsim import check
from millsim.milling.cutter import Cutter, snap_to_grid
from millsim.errors import BooleanError, GCodeError
from millsim.geometry.mesh import Mesh
from millsim.milling.sweep import sweep
from millsim.toolpath import linearize, parse_program
from millsim.milling.workpiece import Workpiece

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCALE = int(os.environ.get("MILLSIM_FUZZ_EXAMPLES", "0")) or None


def fuzz_settings(examples: int):
    """Deterministic settings: the same examples on every run and every machine."""
    return settings(max_examples=SCALE or examples, derandomize=True, database=None, deadline=None,
                    suppress_health_check=list(HealthCheck), print_blob=True)


# ---------------------------------------------------------------------------------------- G-code
def _program_lines() -> list[str]:
    lines = []
    for pattern in ("toolpaths/*.ngc", "tests/data/gcode/*.ngc"):
        for path in sorted(glob.glob(os.path.join(ROOT, pattern))):
            with open(path, encoding="latin-1") as handle:
                lines += [line.rstrip("\n") for line in handle if line.strip()][:400]
    return lines


LINES = _program_lines()
GCODE_ALPHABET = "GgMmXYZIJKRFSTPHNxyz0123456789.-+[]()#<>=*/;% \t\r" + "ABCDEOQUVW" + "\x00\xff"
WORDS = ["G0", "G1", "G2", "G3", "G17", "G18", "G19", "G20", "G21", "G90", "G91", "G90.1", "G91.1",
         "G43", "G49", "G54", "G28", "G53", "G4", "M3", "M5", "M6", "M30", "T1", "F100", "S1000"]
NUMBERS = ["0", "-0", "1e3", "1.2.3", ".", "-", "999999999999999999999", "1e-300", "[1/0]",
           "[SQRT[-1]]", "#1", "#<x>", "[2**1000]", "[-1**0.5]", "0.0000001", "123456.789"]


def _parse_and_linearize(text: str) -> None:
    """The only allowed failure is GCodeError, from the interpreter or the linearizer; the chords
    of every arc must be finite points."""
    try:
        program = parse_program(text, filename="fuzz.ngc")
    except GCodeError:
        return
    for move in program.moves:
        try:
            points = linearize(move, 0.01)
        except GCodeError:
            return
        assert np.all(np.isfinite(points)), (move, points)


@st.composite
def mutated_program(draw):
    rng_lines = draw(st.lists(st.sampled_from(LINES), min_size=1, max_size=12))
    out = []
    for line in rng_lines:
        kind = draw(st.sampled_from(["keep", "char", "delete", "word", "number", "swap"]))
        if kind == "char" and line:
            i = draw(st.integers(0, len(line) - 1))
            line = line[:i] + draw(st.sampled_from(GCODE_ALPHABET)) + line[i + 1:]
        elif kind == "delete" and line:
            i = draw(st.integers(0, len(line) - 1))
            line = line[:i] + line[i + 1:]
        elif kind == "word":
            line = line + " " + draw(st.sampled_from(WORDS))
        elif kind == "number":
            letter = draw(st.sampled_from("XYZIJKRFP"))
            line = line + f" {letter}{draw(st.sampled_from(NUMBERS))}"
        elif kind == "swap" and len(line) > 1:
            i = draw(st.integers(0, len(line) - 2))
            line = line[:i] + line[i + 1] + line[i] + line[i + 2:]
        out.append(line)
    return "\n".join(out) + "\n"


@fuzz_settings(300)
@given(mutated_program())
def test_mutated_programs_raise_only_gcode_errors(text):
    _parse_and_linearize(text)


@fuzz_settings(300)
@given(st.text(alphabet=GCODE_ALPHABET, max_size=200))
def test_random_text_raises_only_gcode_errors(text):
    _parse_and_linearize(text)


@fuzz_settings(150)
@given(st.lists(st.tuples(st.sampled_from(["G0", "G1", "G2", "G3", "G17", "G18", "G19", "G91", "G90"]),
                          st.lists(st.tuples(st.sampled_from("XYZIJKR"),
                                             st.one_of(st.integers(-50, 50).map(str),
                                                       st.floats(-1e6, 1e6, allow_nan=False).map(repr),
                                                       st.sampled_from(NUMBERS))),
                                   max_size=5)),
                min_size=1, max_size=8))
def test_random_moves_raise_only_gcode_errors(blocks):
    lines = ["G21 F100"] + [code + " " + " ".join(f"{k}{v}" for k, v in words) for code, words in blocks]
    _parse_and_linearize("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------- Booleans
def _valid_or_boolean_error(operation):
    """Run `operation()`; a returned mesh must pass `check`; BooleanError is an allowed outcome."""
    try:
        result = operation()
    except BooleanError:
        return None
    report = check(result)
    assert report.is_valid, report.summary()
    return result


def _hull(points) -> Mesh | None:
    points = np.asarray(points, dtype=np.float64)
    try:
        tm = trimesh.convex.convex_hull(points)
    except Exception:  # qhull refuses flat point sets: no solid, nothing to test
        return None
    if not tm.volume > 1e-9:
        return None
    return Mesh.from_trimesh(tm)


@fuzz_settings(40)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["union", "intersection", "difference"]))
def test_grid_polytopes_valid_or_boolean_error(seed, op):
    """Vertices on a coarse grid: coplanar faces, shared edges and vertices everywhere."""
    rng = np.random.default_rng(seed)
    a = _hull(rng.integers(0, 3, size=(10, 3)))
    b = _hull(rng.integers(0, 3, size=(10, 3)))
    if a is None or b is None:
        return
    _valid_or_boolean_error(lambda: getattr(mb, op)(a, b))


def _rotation(axis, angle):
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


TILT_ANGLES = (1e-9, -1e-9, 3e-9, 1e-12)
TILT_AXES = ((0, 0, 1), (1, 0, 0), (1, 1, 0), (1, 2, 3))
TILT_SHIFTS = ((0, 0, 0), (0.5, 0, 0), (0.5, 0.5, 0.5), (1, 0, 0))
OPS = ("union", "intersection", "difference")
#: Cases where rounding breaks the engine's result with either perturbation sign, so that it raises
#: BooleanError instead of returning a mesh (it returned an invalid one before its output check):
#: 18 of the 192 (30 before the engine retried the other sign); open in the Boolean engine (issue 2
#: wants a valid result).
#: Strict xfails in test_tilted_boxes_give_a_valid_result, so that a fix shows up as XPASS.
TILT_BROKEN = {
    (1e-09, (1, 0, 0), (0.5, 0, 0), "union"),
    (1e-09, (1, 0, 0), (0.5, 0, 0), "difference"),
    (1e-09, (1, 2, 3), (0.5, 0, 0), "difference"),
    (-1e-09, (1, 1, 0), (0.5, 0, 0), "union"),
    (3e-09, (1, 0, 0), (0.5, 0, 0), "union"),
    (3e-09, (1, 0, 0), (0.5, 0, 0), "difference"),
    (3e-09, (1, 1, 0), (0, 0, 0), "union"),
    (3e-09, (1, 1, 0), (0, 0, 0), "difference"),
    (1e-12, (0, 0, 1), (0, 0, 0), "difference"),
    (1e-12, (0, 0, 1), (1, 0, 0), "intersection"),
    (1e-12, (1, 0, 0), (0, 0, 0), "difference"),
    (1e-12, (1, 1, 0), (0, 0, 0), "union"),
    (1e-12, (1, 1, 0), (0, 0, 0), "difference"),
    (1e-12, (1, 1, 0), (0.5, 0, 0), "difference"),
    (1e-12, (1, 1, 0), (1, 0, 0), "union"),
    (1e-12, (1, 1, 0), (1, 0, 0), "intersection"),
    # valid until the triangulation's edge registry was fixed (commit 408a2c1: edges made by the
    # slow path may no longer be reused by later pieces); its pieces now need Steiner vertices
    # whose rounded positions self-intersect with either sign
    (1e-12, (1, 1, 0), (1, 0, 0), "difference"),
    (1e-12, (1, 2, 3), (0, 0, 0), "union"),
    (1e-12, (1, 2, 3), (0, 0, 0), "difference"),
}


def _tilt_cases(known_broken_fail):
    for angle in TILT_ANGLES:
        for axis in TILT_AXES:
            for shift in TILT_SHIFTS:
                for op in OPS:
                    case = (angle, axis, shift, op)
                    marks = [pytest.mark.xfail(strict=True, reason="open: rounding breaks the result "
                                               "with either perturbation sign (BooleanError)")] \
                        if known_broken_fail and case in TILT_BROKEN else []
                    yield pytest.param(*case, marks=marks, id=f"{angle:g}-{axis}-{shift}-{op}")


def _tilted_pair(angle, axis, shift):
    a = Mesh.box([0, 0, 0], [1, 1, 1])
    b = Mesh.box([0, 0, 0], [1, 1, 1])
    centre = np.array([0.5, 0.5, 0.5])
    vertices = (b.vertices - centre) @ _rotation(axis, angle).T + centre + np.asarray(shift)
    return a, Mesh(vertices, b.faces)


@pytest.mark.parametrize("angle, axis, shift, op", _tilt_cases(False))
def test_box_against_a_box_tilted_by_nanoradians(angle, axis, shift, op):
    """Every combination (an exhaustive grid, not a sample: the faces are nearly coplanar in all):
    a valid mesh or a BooleanError, never a broken mesh."""
    a, tilted = _tilted_pair(angle, axis, shift)
    _valid_or_boolean_error(lambda: getattr(mb, op)(a, tilted))


@pytest.mark.parametrize("angle, axis, shift, op", _tilt_cases(True))
def test_tilted_boxes_give_a_valid_result(angle, axis, shift, op):
    """The same grid, holding the engine to a result (issue 2's acceptance), not an error."""
    a, tilted = _tilted_pair(angle, axis, shift)
    assert check(getattr(mb, op)(a, tilted)).is_valid


@fuzz_settings(30)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1e-4, 1e-6, 1e-8]))
def test_tiny_triangles_valid_or_boolean_error(seed, size):
    """A tiny tetrahedron on a box's face, edge or corner, or a box with one sliver-thin slab."""
    rng = np.random.default_rng(seed)
    box = Mesh.box([0, 0, 0], [1, 1, 1])
    anchor = rng.choice([0.0, 0.5, 1.0], size=3)
    corners = anchor + size * rng.integers(-1, 2, size=(6, 3))
    tiny = _hull(corners)
    if tiny is None:
        tiny = Mesh.box(anchor - size, anchor + size)
    _valid_or_boolean_error(lambda: mb.difference(box, tiny))
    slab = Mesh.box([-0.5, -0.5, 1 - size], [0.5 + rng.uniform(0, 1), 1.5, 1 + size])
    _valid_or_boolean_error(lambda: mb.difference(box, slab))


TOOL = Cutter(type="ball", diameter=4, length=20, segments=8).mesh()


@fuzz_settings(12)
@given(st.integers(0, 2**32 - 1))
def test_repeated_cuts_on_the_same_spot(seed):
    """The same sweep, its reverse, and sweeps a grid step or two away, cut one after another:
    each cut's result passes `check` or the cut raises BooleanError (and the workpiece is then
    left as it was before that cut)."""
    rng = np.random.default_rng(seed)
    wp = Workpiece(Mesh.box([0, 0, -5], [10, 10, 0]), cell_size=2.0)
    p0 = snap_to_grid(np.array([rng.uniform(2, 4), rng.uniform(2, 8), rng.choice([-1.0, 0.0, -0.5])]))
    p1 = snap_to_grid(p0 + np.array([rng.uniform(1, 5), rng.uniform(-2, 2), rng.choice([0.0, -1.0])]))
    step = 2.0 ** -20
    cuts = [(p0, p1), (p0, p1), (p1, p0), (p0 + [step, 0, 0], p1), (p0, p1 + [0, 0, step]), (p0, p1)]
    for a, b in cuts:
        solid = sweep(TOOL, a, b)
        before = wp.mesh()
        try:
            wp.subtract(solid)
        except BooleanError:
            after = wp.mesh()
            assert np.array_equal(after.vertices, before.vertices) and np.array_equal(after.faces, before.faces)
            continue
        report = check(wp.mesh())
        assert report.is_valid, report.summary()


# ---------------------------------------------------------------------------------------- strict mode
STRICT_JOB = """
stock:
  box: {{min: [0, 0, -10], max: [30, 20, 0]}}
tools:
  1: {{type: ball, diameter: 6, length: 30, segments: 8}}
toolpath: prog.ngc
simulation:
  strict: {strict}
output:
  dir: out
  frames_every: 0
"""
STRICT_PROGRAM = "G21 G90\nG0 Z5\nG0 X5 Y5\nG1 Z-1 F300\nG1 X10\nG1 X15\nG1 X20\nG0 Z5\nM30\n"


def _breaking_subtract(monkeypatch, broken_at):
    """Make the `broken_at`-th cut (a call of Workpiece.subtract, or of Workpiece.finish when the
    cuts are pipelined) flip one live face afterwards: a cut that leaves the workpiece
    unoriented, as an engine bug would."""
    calls = {"n": 0, "depth": 0}

    def breaking(real):
        def cut(self, *args):
            calls["depth"] += 1
            try:
                removed = real(self, *args)
            finally:
                calls["depth"] -= 1
            if calls["depth"] == 0:  # finish may cut with subtract: one cut
                calls["n"] += 1
                if calls["n"] == broken_at:
                    face = int(np.flatnonzero(self.alive.view)[0])
                    self.F.view[face] = self.F.view[face][::-1]
            return removed
        return cut

    monkeypatch.setattr(Workpiece, "subtract", breaking(Workpiece.subtract))
    monkeypatch.setattr(Workpiece, "finish", breaking(Workpiece.finish))


@pytest.mark.parametrize("strict", [True, False])
def test_strict_mode_names_the_cut_that_broke_the_workpiece(tmp_path, monkeypatch, strict):
    from millsim.job.config import load_job
    from millsim.errors import FinalCheckError
    from millsim.milling.simulation import CutError, Simulation

    (tmp_path / "prog.ngc").write_text(STRICT_PROGRAM)
    (tmp_path / "job.yaml").write_text(STRICT_JOB.format(strict=str(strict).lower()))
    sim = Simulation(load_job(tmp_path / "job.yaml"))
    _breaking_subtract(monkeypatch, broken_at=4)   # cut 4: G1 X10 at line 5 (moves in air count)
    records = []
    with pytest.raises(CutError if strict else FinalCheckError) as failure:
        sim.run(on_cut=records.append)
    if strict:   # caught right after the cut that broke it, before its record
        assert (failure.value.cut, failure.value.line) == (4, 5)
        assert [r.index for r in records] == [1, 2, 3]
        assert "not oriented" in str(failure.value)
    else:        # only the final check sees it, after every cut
        assert len(records) == 7
        assert "the final check of the workpiece (after cut 7, the last): the workpiece is invalid" in str(
            failure.value)
