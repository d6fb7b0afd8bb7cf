"""Job files: valid jobs load into the frozen tree; every bad input names the file and the key path."""
from __future__ import annotations

import copy
import dataclasses
import os
import pickle

import pytest
import yaml

from millsim.job.config import FrozenDict, Job, load_job
from millsim.milling.cutter import Cutter
from millsim.errors import ConfigError
from millsim.geometry.mesh import Mesh

PROGRAM = "G21 G90\nG0 Z5\nG0 X10 Y10\nG1 Z-1 F300\nG1 X20\nG0 Z5\nM30\n"


def base_job() -> dict:
    return {
        "stock": {"box": {"min": [0, 0, -20], "max": [60, 40, 0]}},
        "tools": {1: {"type": "ball", "diameter": 6, "length": 30, "segments": 32}},
        "toolpath": "prog.ngc",
    }


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "prog.ngc").write_text(PROGRAM)
    return tmp_path


def write(folder, data, name="job.yaml") -> str:
    path = folder / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return str(path)


def error_of(path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_job(path)
    return info.value


def set_key(data: dict, dotted: str, value) -> dict:
    """A copy of data with data[a][b]... = value (tool numbers as ints); value DELETE removes it."""
    data = copy.deepcopy(data)
    keys = [int(k) if k.isdigit() else k for k in dotted.split(".")]
    node = data
    for key in keys[:-1]:
        node = node.setdefault(key, {})
    if value is DELETE:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return data


DELETE = object()


# ---------------------------------------------------------------------------------------- valid
def test_minimal_job_defaults(folder):
    job = load_job(write(folder, base_job()))
    assert isinstance(job, Job)
    assert job.stock.is_box and job.stock.box_min == (0.0, 0.0, -20.0) and job.stock.box_max == (60.0, 40.0, 0.0)
    assert job.tools[1] == Cutter("ball", 6.0, 30.0, segments=32)
    assert job.toolpath == str(folder / "prog.ngc")
    assert job.machine.start is None and job.machine.start_position == (0.0, 0.0, 0.0)
    assert job.machine.arc_tolerance == 0.01
    assert job.machine.home_position == (0.0, 0.0, 0.0)
    assert job.machine.tool_table is None and dict(job.machine.work_offsets) == {}
    assert job.simulation.max_cuts is None and job.simulation.strict is False
    assert job.simulation.simplify_tolerance == 1e-6 and job.simulation.checkpoint_every == 500
    assert job.simulation.checkpoint_min_seconds == 10.0
    assert job.simulation.max_triangles == 20_000_000
    assert job.output.dir == str(folder / "out" / "job")
    assert job.output.frames_every == 100 and job.output.image_size == (800, 600)


def test_full_job(folder):
    text = """
stock:
  box: {min: [0, 0, -20], max: [60, 40, 0]}
tools:
  1: {type: ball, diameter: 6, length: 30, segments: 32}
  T2: {type: bull, diameter: 10, length: 40, corner_radius: 1, chord_tolerance: 0.01}
  "3": {type: flat, diameter: 3.175, length: 20}
toolpath: prog.ngc
machine:
  start: [1, 2, 3]
  arc_tolerance: 0.005
  home: [0, 0, 50]
  work_offsets: {G54: [10, 0, 0], g55: [0, 5, 0], G59.1: [1, 1, 1]}
  tool_table: {1: 0.0, 2: 12.5}
simulation:
  max_cuts: 1200
  simplify_tolerance: 1e-6
  checkpoint_every: 0
  checkpoint_min_seconds: 2.5
  strict: true
  max_triangles: 1000
output:
  dir: results/here
  frames_every: 0
  image_size: [320, 240]
"""
    job = load_job(write(folder, text))
    assert list(job.tools) == [1, 2, 3]
    assert job.tools[2].type == "bull" and job.tools[2].corner_radius == 1.0 and job.tools[2].chord_tolerance == 0.01
    assert job.tools[3].type == "flat" and job.tools[3].segments is None
    assert job.machine.start == (1.0, 2.0, 3.0) and job.machine.home == (0.0, 0.0, 50.0)
    assert job.machine.work_offsets == {"G54": (10.0, 0.0, 0.0), "G55": (0.0, 5.0, 0.0), "G59.1": (1.0, 1.0, 1.0)}
    assert job.machine.tool_table == {1: 0.0, 2: 12.5}
    assert job.simulation == dataclasses.replace(job.simulation, max_cuts=1200, simplify_tolerance=1e-6,
                                                 checkpoint_every=0, checkpoint_min_seconds=2.5, strict=True,
                                                 max_triangles=1000)
    assert isinstance(job.simulation.simplify_tolerance, float)  # 1e-6 is a number (YAML 1.2 float)
    assert job.output.dir == str(folder / "results" / "here")
    assert job.output.frames_every == 0 and job.output.image_size == (320, 240)


def test_job_is_frozen_hashable_and_picklable(folder):
    job = load_job(write(folder, base_job()))
    with pytest.raises(dataclasses.FrozenInstanceError):
        job.toolpath = "x"  # type: ignore[misc]
    with pytest.raises(TypeError):
        job.tools[2] = job.tools[1]  # type: ignore[index]
    assert isinstance(job.tools, FrozenDict)
    assert hash(job) == hash(load_job(job.file))
    assert pickle.loads(pickle.dumps(job)) == job


def test_relative_paths_resolve_against_the_job_folder(tmp_path, monkeypatch):
    jobs = tmp_path / "configs"
    progs = tmp_path / "toolpaths"
    jobs.mkdir()
    progs.mkdir()
    (progs / "p.ngc").write_text(PROGRAM)
    Mesh.box([0, 0, -5], [10, 10, 0]).save(str(progs / "stock.stl"))
    data = base_job()
    data["stock"] = {"mesh": "../toolpaths/stock.stl"}
    data["toolpath"] = "../toolpaths/p.ngc"
    data["output"] = {"dir": "../out/p"}
    path = write(jobs, data)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    job = load_job(os.path.relpath(path))
    assert job.toolpath == str(progs / "p.ngc")
    assert job.stock.mesh == str(progs / "stock.stl") and not job.stock.is_box
    assert job.output.dir == str(tmp_path / "out" / "p")
    assert job.stock.build().volume == pytest.approx(500.0)


def test_program_options_feed_the_interpreter(folder):
    from millsim.toolpath import parse_program

    data = set_key(base_job(), "machine", {"start": [0, 0, 10], "tool_table": {1: 0.0},
                                           "work_offsets": {"G54": [0, 0, 0]}})
    job = load_job(write(folder, data))
    program = parse_program(job.toolpath, **job.program_options())
    assert program.moves[0].start == (0.0, 0.0, 10.0)
    assert program.filename.endswith("prog.ngc")


def test_subroutine_path_and_max_iterations_reach_the_interpreter(folder):
    from millsim.errors import GCodeError
    from millsim.toolpath import parse_program

    (folder / "subs").mkdir()
    (folder / "subs" / "drill.ngc").write_text("o<drill> sub\nG1 F100 Z[0 - #1]\nG0 Z5\no<drill> endsub\n")
    (folder / "prog.ngc").write_text("o1 repeat [3]\nG0 X1\no<drill> call [2]\no1 endrepeat\nM2\n")
    data = set_key(base_job(), "machine", {"subroutine_path": ["subs"], "max_iterations": 1000})
    job = load_job(write(folder, data))
    assert job.machine.subroutine_path == (str(folder / "subs"),)
    program = parse_program(job.toolpath, **job.program_options())
    assert [m.end[2] for m in program.moves] == [0.0, -2.0, 5.0] + [5.0, -2.0, 5.0] * 2
    assert program.moves[1].file == str(folder / "subs" / "drill.ngc")
    job = load_job(write(folder, set_key(data, "machine.max_iterations", 10)))
    with pytest.raises(GCodeError, match="max_iterations"):
        parse_program(job.toolpath, **job.program_options())
    assert load_job(write(folder, base_job())).machine.max_iterations == 10_000_000


def test_home_defaults_to_start_in_machine_coordinates(folder):
    data = set_key(base_job(), "machine", {"start": [1, 2, 3], "work_offsets": {"G54": [10, 20, 30]}})
    job = load_job(write(folder, data))
    assert job.machine.home_position == (11.0, 22.0, 33.0)
    data = set_key(base_job(), "machine", {"work_offsets": {"G54": [10, 20, 30]}})
    job = load_job(write(folder, data))
    assert job.machine.start_position == (-10.0, -20.0, -30.0)  # machine zero, as LinuxCNC starts
    assert job.machine.home_position == (0.0, 0.0, 0.0)


def test_the_projects_own_configs_load():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for name in ("demo", "finish_1200", "arcs"):
        job = load_job(os.path.join(root, "configs", f"{name}.yaml"))
        assert job.tools[1] == Cutter("ball", 6.0, 30.0, segments=32)
        assert job.stock.box_min == (0.0, 0.0, -20.0) and job.stock.box_max == (60.0, 40.0, 0.0)
        assert job.toolpath == os.path.join(root, "toolpaths", f"{name}.ngc")
        assert job.output.dir == os.path.join(root, "out", name)


# ---------------------------------------------------------------------------------------- invalid
BAD = [
    # (key to set, value, key path in the message, words in the message)
    ("tools.1.diameter", -6, "tools.1.diameter", "must be > 0"),
    ("tools.1.diameter", 0, "tools.1.diameter", "must be > 0"),
    ("tools.1.diameter", "six", "tools.1.diameter", "must be a number"),
    ("tools.1.diameter", True, "tools.1.diameter", "must be a number"),
    ("tools.1.diameter", float("nan"), "tools.1.diameter", "finite"),
    ("tools.1.length", DELETE, "tools.1.length", "required key is missing"),
    ("tools.1.type", DELETE, "tools.1.type", "required key is missing"),
    ("tools.1.type", "drill", "tools.1.type", "must be one of"),
    ("tools.1.type", 3, "tools.1.type", "must be flat, ball or bull"),
    ("tools.1.segments", 2, "tools.1.segments", "must be >= 3"),
    ("tools.1.segments", 32.5, "tools.1.segments", "must be an integer"),
    ("tools.1.segments", 100000, "tools.1.segments", "segments must be in"[len("segments "):]),
    ("tools.1.chord_tolerance", 0.01, "tools.1", "not both"),
    ("tools.1.corner_radius", 1, "tools.1.corner_radius", "ball cutter"),
    ("tools.1.colour", "red", "tools.1.colour", "unknown key"),
    ("tools.0", {"type": "ball", "diameter": 6, "length": 30}, "tools.0", "integers >= 1"),
    ("tools.1", "ball", "tools.1", "must be a mapping"),
    ("tools", {}, "tools", "at least one tool"),
    ("tools", [1, 2], "tools", "must be a mapping"),
    ("tools", DELETE, "tools", "required key is missing"),
    ("stock", DELETE, "stock", "required key is missing"),
    ("stock.box.min", [0, 0], "stock.box.min", "three numbers"),
    ("stock.box.min", [0, "a", 0], "stock.box.min.1", "must be a number"),
    ("stock.box.max", DELETE, "stock.box.max", "required key is missing"),
    ("stock.box.min", [0, 0, 0], "stock.box", "min must be < max"),
    ("stock.box.min", [70, 0, -20], "stock.box", "not on x"),
    ("stock.box.size", [1, 2, 3], "stock.box.size", "unknown key"),
    ("stock.mesh", "stock.stl", "stock", "exactly one of box or mesh"),
    ("stock", {}, "stock", "exactly one of box or mesh"),
    ("stock", {"mesh": "nowhere.stl"}, "stock.mesh", "no such file"),
    ("toolpath", "missing.ngc", "toolpath", "no such file"),
    ("toolpath", ".", "toolpath", "not a file"),
    ("toolpath", 5, "toolpath", "must be a path"),
    ("toolpath", DELETE, "toolpath", "required key is missing"),
    ("machine.start", [0, 0], "machine.start", "three numbers"),
    ("machine.start", "origin", "machine.start", "three numbers"),
    ("machine.arc_tolerance", 0, "machine.arc_tolerance", "must be > 0"),
    ("machine.arc_tolerance", "fine", "machine.arc_tolerance", "must be a number"),
    ("machine.home", [0, 0, None], "machine.home.2", "must be a number"),
    ("machine.work_offsets", {"G60": [0, 0, 0]}, "machine.work_offsets.G60", "unknown key"),
    ("machine.work_offsets", [0, 0, 0], "machine.work_offsets", "must be a mapping"),
    ("machine.tool_table", {1: "long"}, "machine.tool_table.1", "must be a number"),
    ("machine.tool_table", {"x": 1.0}, "machine.tool_table.x", "tool numbers"),
    ("machine.spindle", 1000, "machine.spindle", "unknown key"),
    ("machine.subroutine_path", ["nowhere"], "machine.subroutine_path.0", "no such folder"),
    ("machine.subroutine_path", ["prog.ngc"], "machine.subroutine_path.0", "not a folder"),
    ("machine.subroutine_path", 5, "machine.subroutine_path", "must be a list of folders"),
    ("machine.subroutine_path", [5], "machine.subroutine_path.0", "must be a path"),
    ("machine.max_iterations", 0, "machine.max_iterations", "must be >= 1"),
    ("machine.max_iterations", 1.5e6, "machine.max_iterations", "must be an integer"),
    ("machine.max_iterations", True, "machine.max_iterations", "must be an integer"),
    ("machine", [1], "machine", "must be a mapping"),
    ("simulation.max_cuts", 0, "simulation.max_cuts", "must be >= 1"),
    ("simulation.max_cuts", 12.0, "simulation.max_cuts", "must be an integer"),
    ("simulation.strict", "yes", "simulation.strict", "true or false"),
    ("simulation.simplify_tolerance", -1.0, "simulation.simplify_tolerance", "must be >= 0"),
    ("simulation.checkpoint_every", -1, "simulation.checkpoint_every", "must be >= 0"),
    ("simulation.checkpoint_min_seconds", -1, "simulation.checkpoint_min_seconds", "must be >= 0"),
    ("simulation.checkpoint_min_seconds", "10 s", "simulation.checkpoint_min_seconds", "must be a number"),
    ("simulation.max_triangles", 0, "simulation.max_triangles", "must be >= 1"),
    ("simulation.threads", 4, "simulation.threads", "unknown key"),
    ("output.frames_every", -1, "output.frames_every", "must be >= 0"),
    ("output.image_size", [800], "output.image_size", "[width, height]"),
    ("output.image_size", [800, 4], "output.image_size.1", "must be >= 16"),
    ("output.image_size", [800.0, 600], "output.image_size.0", "must be an integer"),
    ("output.dir", ["a"], "output.dir", "must be a path"),
    ("output.format", "png", "output.format", "unknown key"),
    ("extra", 1, "extra", "unknown key"),
]


@pytest.mark.parametrize("key, value, where, words", BAD, ids=[f"{b[0]}={b[1]!r}"[:60] for b in BAD])
def test_bad_input_names_file_and_key(folder, key, value, where, words):
    path = write(folder, set_key(base_job(), key, value))
    err = error_of(path)
    assert err.file == path
    assert err.key == where
    assert str(err).startswith(f"{path}: {where}: "), str(err)
    assert words in err.message, err.message
    assert "\n" not in str(err)


def test_bull_nose_limits_map_to_key_paths(folder):
    data = set_key(base_job(), "tools.1", {"type": "bull", "diameter": 6, "length": 30, "corner_radius": 4})
    assert error_of(write(folder, data)).key == "tools.1.corner_radius"
    data = set_key(base_job(), "tools.1", {"type": "bull", "diameter": 6, "length": 1, "corner_radius": 2})
    assert error_of(write(folder, data)).key == "tools.1.length"


def test_output_dir_that_is_a_file(folder):
    (folder / "taken").write_text("")
    err = error_of(write(folder, set_key(base_job(), "output.dir", "taken")))
    assert err.key == "output.dir" and "not a folder" in err.message


def test_missing_job_file(tmp_path):
    path = str(tmp_path / "nope.yaml")
    err = error_of(path)
    assert str(err) == f"{path}: no such job file"


def test_empty_job_and_not_a_mapping(folder):
    assert "empty" in str(error_of(write(folder, "")))
    err = error_of(write(folder, "- 1\n- 2\n"))
    assert str(err).startswith(f"{folder / 'job.yaml'}: must be a mapping")


def test_yaml_syntax_error_names_file_and_line(folder):
    text = "stock:\n  box: {min: [0, 0, -20], max: [60, 40, 0]}\ntools:\n  1: {type: ball, diameter: 6\ntoolpath: prog.ngc\n"
    path = write(folder, text)
    err = error_of(path)
    assert str(err).startswith(f"{path}:5: YAML error"), str(err)
    assert err.line == 5
    assert "\n" not in str(err)


def test_duplicate_keys_are_rejected(folder):
    text = ("stock:\n  box: {min: [0, 0, -20], max: [60, 40, 0]}\n"
            "tools:\n  1: {type: ball, diameter: 6, length: 30}\n"
            "toolpath: prog.ngc\ntoolpath: other.ngc\n")
    err = error_of(write(folder, text))
    assert str(err).startswith(f"{folder / 'job.yaml'}:6: ") and "duplicate key 'toolpath'" in str(err)


def test_same_tool_twice(folder):
    text = ("stock:\n  box: {min: [0, 0, -20], max: [60, 40, 0]}\n"
            "tools:\n  1: {type: ball, diameter: 6, length: 30}\n  T1: {type: ball, diameter: 4, length: 30}\n"
            "toolpath: prog.ngc\n")
    err = error_of(write(folder, text))
    assert err.key == "tools.T1" and "twice" in err.message


def test_unsafe_yaml_is_not_executed(folder):
    text = "!!python/object/apply:os.system ['echo pwned']\n"
    err = error_of(write(folder, text))
    assert "YAML error" in str(err)


def test_unreadable_stock_mesh(folder):
    (folder / "bad.stl").write_text("this is not an stl")
    job = load_job(write(folder, set_key(base_job(), "stock", {"mesh": "bad.stl"})))
    with pytest.raises(ConfigError) as info:
        job.stock.build()
    assert info.value.key == "stock.mesh" and info.value.file == job.file
