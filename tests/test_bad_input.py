"""A battery of bad inputs through the real command line (`python -m millsim` in a subprocess).

Every case must end `millsim run` with exit code 2 and exactly one line on stderr that names the
file and the line (`prog.ngc:3: ...`) or the key path (`job.yaml: tools.1.diameter: ...`), with
no traceback, and leave no file in the output folder: nothing is written before the job and its
program have been read and checked. `millsim check` must reject the same inputs with the same
line (called in-process through `cli.main`, which the entry point runs (`cli.entry`), to keep the
battery fast: a subprocess costs about half a second of imports).
"""
from __future__ import annotations

import concurrent.futures
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

from millsim.job import cli
from millsim.geometry.mesh import Mesh

GOOD_PROGRAM = "G21 G90\nG0 Z5\nG0 X5 Y5\nG1 Z-1 F300\nG1 X20\nG0 Z5\nM30\n"

GOOD_JOB = {
    "stock": {"box": {"min": [0, 0, -10], "max": [40, 30, 0]}},
    "tools": {1: {"type": "ball", "diameter": 6, "length": 30, "segments": 8}},
    "toolpath": "prog.ngc",
    "output": {"dir": "out", "frames_every": 0},
}

# ------------------------------------------------------------------------------ G-code programs
# (case id, program text or bytes, the line the error must name)
PROGRAMS = [
    ("unknown G code", "G21\nG0 X1\nG7 X2\nM30\n", 3),
    ("unknown dotted G code", "G21\nG17.1\nM30\n", 2),
    ("unknown M code", "G21\nM123\nM30\n", 2),
    ("unknown word letter", "G21\nG1 X1 E5 F100\nM30\n", 2),
    ("rotary axis word", "G21\nG0 A90\nM30\n", 2),
    ("malformed number", "G21\nG1 X1.2.3 F100\nM30\n", 2),
    ("word without a number", "G21\nG1 X F100\nM30\n", 2),
    ("G without a number", "G21\nG X1\nM30\n", 2),
    ("stray character", "G21\nG1 X1 @ F100\nM30\n", 2),
    ("repeated axis word", "G21\nG1 X1 X2 F100\nM30\n", 2),
    ("two motion codes on a line", "G21\nG0 G1 X1 F100\nM30\n", 2),
    ("G20 and G21 on a line", "G20 G21\nM30\n", 1),
    ("feed move without a feed rate", "G21\nG1 X10\nM30\n", 2),
    ("negative feed rate", "G21\nG1 X10 F-5\nM30\n", 2),
    ("negative spindle speed", "G21\nS-100 M3\nM30\n", 2),
    ("dwell without P", "G21\nG4\nM30\n", 2),
    # (LinuxCNC takes `G2 I5` without axis words as a full circle; only the R form needs them)
    ("G2 in R form without axis words", "G21\nG0 X5 Y5\nG2 R5 F100\nM30\n", 3),
    ("G2 with neither R nor IJK", "G21\nG2 X10 Y0 F100\nM30\n", 2),
    ("arc radius cannot reach the end point", "G21\nG2 X50 Y0 R1 F100\nM30\n", 2),
    ("arc centre not equidistant", "G21\nG2 X10 Y0 I1 J0 F100\nM30\n", 2),
    ("arc with both R and IJK", "G21\nG2 X10 Y0 R5 I5 F100\nM30\n", 2),
    ("arc of ten million turns", "G21\nG0 X0 Y0\nG2 X0 Y0 I10 J0 P10000000 F100\nM30\n", 3),
    ("full circle in R form", "G21\nG0 X5\nG2 X5 Y0 R3 F100\nM30\n", 3),
    ("unbalanced open bracket", "G21\nG1 X[1+2 F100\nM30\n", 2),
    ("unbalanced close bracket", "G21\nG1 X1+2] F100\nM30\n", 2),
    ("division by zero", "G21\nG1 X[1/0] F100\nM30\n", 2),
    ("modulo by zero", "G21\n#1=0\nG1 X[3 MOD #1] F100\nM30\n", 3),
    ("square root of a negative number", "G21\nG1 X[SQRT[-1]] F100\nM30\n", 2),
    ("logarithm of zero", "G21\nG1 X[LN[0]] F100\nM30\n", 2),
    ("ACOS out of range", "G21\nG1 X[ACOS[2]] F100\nM30\n", 2),
    ("unknown function", "G21\nG1 X[FOO[1]] F100\nM30\n", 2),
    ("unknown operator", "G21\nG1 X[1 ^ 2] F100\nM30\n", 2),
    ("undefined named parameter", "G21\nG1 X#<nope> F100\nM30\n", 2),
    ("parameter out of range", "G21\n#99999=1\nM30\n", 2),
    ("parameter assignment without a value", "G21\n#1=\nM30\n", 2),
    ("system parameter", "G21\nG1 X#5221 F100\nM30\n", 2),
    ("unterminated comment", "G21\nG1 X1 (going right F100\nM30\n", 2),
    ("nested comment", "G21\n(a (b) c)\nM30\n", 2),
    ("endwhile without while", "G21\no100 endwhile\nM30\n", 2),
    ("call of a missing subroutine", "G21\no<nowhere> call\nM30\n", 2),
    ("unterminated subroutine", "G21\no100 sub\nG0 X1\nM30\n", 2),
    ("canned cycle", "G21\nG81 X1 Y1 Z-1 R1 F100\nM30\n", 2),
    ("cutter compensation", "G21\nG41 D1\nM30\n", 2),
    ("tool the job lacks", "G21\nT5 M6\nG0 X1\nM30\n", 3),
    ("negative tool number", "G21\nT-1 M6\nM30\n", 2),
    ("G90 and G91 on a line", "G21\nG90 G91 G0 X1\nM30\n", 2),
    ("M3 and M4 on a line", "G21\nS1000 M3 M4\nM30\n", 2),
    ("huge number", "G21\nG0 X" + "9" * 400 + "\nM30\n", 2),
    ("empty program", "", 1),
    ("program of blank lines only", "\n   \n\t\n", 3),
    ("program without moves", "G21\n(nothing here)\nM30\n", 3),
    ("non-UTF-8 bytes outside a comment", b"G21\nG0 X1\nG0 Y\xff2\nM30\n", 3),
    ("binary garbage", bytes(range(256)) * 4, 1),
    ("NUL bytes", b"G21\nG0 X1\x00\x00\nM30\n", 2),
]

# ------------------------------------------------------------------------------ job files
STL_BOX = Mesh.box([0, 0, -10], [40, 30, 0])


def _stl(path, vertices, faces):
    Mesh(vertices, faces).save(str(path))


def _open_box(folder):
    _stl(folder / "stock.stl", STL_BOX.vertices, STL_BOX.faces[1:])


def _unoriented_box(folder):
    faces = STL_BOX.faces.copy()
    faces[0] = faces[0, ::-1]
    _stl(folder / "stock.stl", STL_BOX.vertices, faces)


def _inward_box(folder):
    _stl(folder / "stock.stl", STL_BOX.vertices, STL_BOX.faces[:, ::-1])


def _garbage_stl(folder):
    (folder / "stock.stl").write_bytes(np.random.default_rng(1).integers(0, 256, 3000, dtype=np.uint8).tobytes())


def _empty_stl(folder):
    (folder / "stock.stl").write_bytes(b"")


def _toolpath_directory(folder):
    (folder / "progdir").mkdir()


def _output_is_a_file(folder):
    (folder / "taken").write_text("not a folder")


def _job(**changes):
    """GOOD_JOB with `changes` ({"a.b": value} sets a nested key, value None deletes it)."""
    job = yaml.safe_load(yaml.safe_dump(GOOD_JOB))
    for key, value in changes.items():
        *parents, last = key.split(".")
        node = job
        for name in parents:
            node = node[int(name) if name.isdigit() else name]
        last = int(last) if last.isdigit() else last
        if value is None:
            del node[last]
        else:
            node[last] = value
    return yaml.safe_dump(job, sort_keys=False)


MESH_STOCK = {"stock": {"mesh": "stock.stl"}}

# (case id, job text or bytes, a function preparing extra files, what the message must start with
#  after "job.yaml": ":N: " for a line, ": key.path: " for a key)
JOBS = [
    ("YAML syntax error", "stock: {box: {min: [0, 0, -10], max: [40, 30, 0]}\ntools: [\n", None, ":2: "),
    ("tab indentation", "stock:\n\tbox: 1\n", None, ":2: "),
    ("duplicate key", _job() + "toolpath: other.ngc\n", None, ":"),
    ("empty job file", "", None, ": "),
    ("job file not UTF-8", b"stock: \xff\xfe\n", None, ": "),
    ("job is a list", "- stock\n- tools\n", None, ": "),
    ("unknown top-level key", _job(colour="red"), None, ": colour: "),
    ("misspelt tool key", _job(**{"tools.1.diamter": 6}), None, ": tools.1.diamter: "),
    ("missing tools", _job(tools=None), None, ": tools: "),
    ("missing toolpath key", _job(toolpath=None), None, ": toolpath: "),
    ("diameter is a string", _job(**{"tools.1.diameter": "six"}), None, ": tools.1.diameter: "),
    ("diameter is a boolean", _job(**{"tools.1.diameter": True}), None, ": tools.1.diameter: "),
    ("negative diameter", _job(**{"tools.1.diameter": -6}), None, ": tools.1.diameter: "),
    ("zero diameter", _job(**{"tools.1.diameter": 0}), None, ": tools.1.diameter: "),
    ("zero length", _job(**{"tools.1.length": 0}), None, ": tools.1.length: "),
    ("too few segments", _job(**{"tools.1.segments": 2}), None, ": tools.1.segments: "),
    ("fractional segments", _job(**{"tools.1.segments": 8.5}), None, ": tools.1.segments: "),
    ("unknown tool type", _job(**{"tools.1.type": "drill"}), None, ": tools.1.type: "),
    ("cutter finer than the segment limit",
     _job(**{"tools.1.type": "flat", "tools.1.diameter": 600, "tools.1.segments": None,
             "tools.1.chord_tolerance": 0.001}), None,
     ": tools.1: "),
    ("bull corner radius beyond the radius",
     _job(**{"tools.1": {"type": "bull", "diameter": 6, "length": 30, "corner_radius": 4}}), None, ": tools.1"),
    ("tool number zero", _job(tools={0: GOOD_JOB["tools"][1]}), None, ": tools.0: "),
    ("stock box min equals max", _job(**{"stock.box.max": [40, 30, -10]}), None, ": stock.box: "),
    ("stock box min above max", _job(**{"stock.box.min": [50, 0, -10]}), None, ": stock.box: "),
    ("stock box point of two numbers", _job(**{"stock.box.min": [0, 0]}), None, ": stock.box.min: "),
    ("stock box and mesh", _job(**{"stock.mesh": "stock.stl"}), None, ": stock: "),
    ("missing stock mesh file", _job(**MESH_STOCK), None, ": stock.mesh: "),
    ("stock mesh not closed", _job(**MESH_STOCK), _open_box, ": stock.mesh: "),
    ("stock mesh not oriented", _job(**MESH_STOCK), _unoriented_box, ": stock.mesh: "),
    ("stock mesh inside out", _job(**MESH_STOCK), _inward_box, ": stock.mesh: "),
    ("stock mesh binary garbage", _job(**MESH_STOCK), _garbage_stl, ": stock.mesh: "),
    ("stock mesh empty file", _job(**MESH_STOCK), _empty_stl, ": stock.mesh: "),
    ("missing toolpath file", _job(toolpath="nope.ngc"), None, ": toolpath: "),
    ("toolpath is a directory", _job(toolpath="progdir"), _toolpath_directory, ": toolpath: "),
    ("zero arc tolerance", _job(machine={"arc_tolerance": 0}), None, ": machine.arc_tolerance: "),
    ("start point of a string", _job(machine={"start": "origin"}), None, ": machine.start: "),
    ("negative checkpoint interval", _job(simulation={"checkpoint_every": -1}), None,
     ": simulation.checkpoint_every: "),
    ("zero max_triangles", _job(simulation={"max_triangles": 0}), None, ": simulation.max_triangles: "),
    ("strict is a string", _job(simulation={"strict": "yes"}), None, ": simulation.strict: "),
    ("negative frames_every", _job(**{"output.frames_every": -1}), None, ": output.frames_every: "),
    ("tiny image", _job(**{"output.image_size": [10, 10]}), None, ": output.image_size.0: "),
    ("output dir is a file", _job(**{"output.dir": "taken"}), _output_is_a_file, ": output.dir: "),
    ("several tools, none selected",
     _job(tools={1: GOOD_JOB["tools"][1], 2: GOOD_JOB["tools"][1]}), None, None),
]


def millsim(folder, *args):
    return subprocess.run([sys.executable, "-m", "millsim", *args], cwd=folder, capture_output=True,
                          timeout=120)


def check_in_process(folder, monkeypatch, capsys):
    """`millsim check job.yaml` run in `folder` through cli.main; a CompletedProcess look-alike."""
    monkeypatch.chdir(folder)
    capsys.readouterr()
    code = cli.main(["check", "job.yaml"])
    captured = capsys.readouterr()
    return subprocess.CompletedProcess([], code, captured.out.encode(), captured.err.encode("utf-8", "replace"))


def files_under(folder) -> list[str]:
    return sorted(os.path.relpath(os.path.join(d, n), folder)
                  for d, _, names in os.walk(folder) for n in names)


def assert_one_line_error(result, prefix):
    err = result.stderr.decode("utf-8", "replace")
    assert result.returncode == 2, (result.returncode, err)
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(prefix), (prefix, err)
    assert len(lines[0]) > len(prefix) + 5, err      # and says something after the location
    return lines[0]


def write(path, data):
    if isinstance(data, bytes):
        path.write_bytes(data)
    else:
        path.write_text(data)


def _prepare_program_case(folder, program):
    write(folder / "prog.ngc", program)
    write(folder / "job.yaml", _job())


def _prepare_job_case(folder, job, prepare):
    write(folder / "prog.ngc", GOOD_PROGRAM)
    write(folder / "job.yaml", job)
    if prepare is not None:
        prepare(folder)


@pytest.fixture(scope="module")
def battery(tmp_path_factory):
    """Every case's folder, its files before the run, and the result of `millsim run` there.

    The subprocesses run a few at a time (each is mostly a second of imports)."""
    cases = {}
    for name, program, _ in PROGRAMS:
        folder = tmp_path_factory.mktemp("program")
        _prepare_program_case(folder, program)
        cases["program", name] = folder
    for name, job, prepare, _ in JOBS:
        folder = tmp_path_factory.mktemp("job")
        _prepare_job_case(folder, job, prepare)
        cases["job", name] = folder
    before = {key: files_under(folder) for key, folder in cases.items()}
    with concurrent.futures.ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        futures = {key: pool.submit(millsim, folder, "run", "job.yaml", "--no-render")
                   for key, folder in cases.items()}
        return {key: (cases[key], before[key], futures[key].result()) for key in cases}


@pytest.mark.parametrize("name, program, line", PROGRAMS, ids=[c[0] for c in PROGRAMS])
def test_bad_program(battery, monkeypatch, capsys, name, program, line):
    folder, before, result = battery["program", name]
    message = assert_one_line_error(result, f"prog.ngc:{line}: ")
    assert files_under(folder) == before, "the failed run wrote files"
    # `check` finds the same fault and says the same
    assert assert_one_line_error(check_in_process(folder, monkeypatch, capsys), f"prog.ngc:{line}: ") == message


@pytest.mark.parametrize("name, job, prepare, where", JOBS, ids=[c[0] for c in JOBS])
def test_bad_job(battery, monkeypatch, capsys, name, job, prepare, where):
    folder, before, result = battery["job", name]
    # the one case whose fault lies in the program: it names the program's first move
    prefix = "prog.ngc:2: " if where is None else f"job.yaml{where}"
    message = assert_one_line_error(result, prefix)
    assert files_under(folder) == before, "the failed run wrote files"
    assert assert_one_line_error(check_in_process(folder, monkeypatch, capsys), prefix) == message


def test_debug_adds_the_traceback(tmp_path):
    write(tmp_path / "prog.ngc", "G21\nG1 X[1/0] F100\n")
    write(tmp_path / "job.yaml", _job())
    result = millsim(tmp_path, "run", "job.yaml", "--debug")
    err = result.stderr.decode()
    assert result.returncode == 2 and "Traceback" in err
    assert err.splitlines()[-1].startswith("prog.ngc:2: ")


def test_missing_job_file_and_job_directory(tmp_path):
    assert_one_line_error(millsim(tmp_path, "run", "nope.yaml"), "nope.yaml: ")
    (tmp_path / "jobdir").mkdir()
    assert_one_line_error(millsim(tmp_path, "run", "jobdir"), "jobdir: ")


def test_check_accepts_the_good_job(tmp_path):
    """`millsim check` as a subprocess too: the battery's in-process calls stand for this."""
    write(tmp_path / "prog.ngc", GOOD_PROGRAM)
    write(tmp_path / "job.yaml", _job())
    result = millsim(tmp_path, "check", "job.yaml")
    assert result.returncode == 0, result.stderr
    assert result.stdout.decode().startswith("job.yaml: ok")
    assert not (tmp_path / "out").exists()   # check simulates nothing and writes nothing
