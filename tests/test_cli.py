"""The command line, against a stub of the simulation API (millsim.milling.simulation is replaced in sys.modules)."""
from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import yaml

from millsim.job import cli
from millsim.errors import GCodeError
from millsim.geometry.mesh import Mesh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROGRAM = """G21 G90
T1 M6
G0 Z5
G0 X10 Y10
G1 Z-1 F300
G1 X20
G1 X30 Y20
G2 X40 Y20 I5 J0
G0 Z5
M30
"""


# ---------------------------------------------------------------------------------------- the stub
# the real record types; only the Simulation itself is faked below
from millsim.milling.simulation import CutRecord, Summary  # noqa: E402


class FakeSimulation:
    """Follows the contract of millsim.milling.simulation.Simulation: one record per linear cut of the real program.

    Class attributes configure faults: `fail_at` (cut index) raises `failure` there.
    """

    fail_at: int | None = None
    failure: BaseException = RuntimeError("kernel exploded")
    instances: list = []

    def __init__(self, job):
        from millsim.toolpath import linearize, parse_program

        self.job = job
        self.program = parse_program(job.toolpath, **job.program_options())
        self.cuts = []
        for move in self.program.moves:
            points = linearize(move, job.machine.arc_tolerance)
            self.cuts += [(move, points[i], points[i + 1]) for i in range(len(points) - 1)]
        self.mesh = job.stock.build()
        self.tool_meshes = {}
        self.records = []
        FakeSimulation.instances.append(self)

    def workpiece_mesh(self):
        return self.mesh

    def run(self, on_cut):
        volume0 = volume = self.mesh.volume
        self.summary = Summary(volume_initial=volume0)  # up to date at each on_cut
        limit = self.job.simulation.max_cuts or len(self.cuts)
        for index, (move, p0, p1) in enumerate(self.cuts[:limit], start=1):
            if index == self.fail_at:
                raise self.failure
            self.tool_meshes[1] = Mesh.box([-3, -3, 0], [3, 3, 30])
            removed = 0.0 if move.kind == "rapid" else 1.0 / 3.0   # not a short decimal
            volume -= removed
            record = CutRecord(index, move.line, move.kind, tuple(p0 + 1e-17), tuple(p1 * (1 + 2**-50)),
                               1, 12 + 10 * index, 8 + 5 * index, volume, removed, 0.25)
            self.records.append(record)
            self.summary.cuts, self.summary.volume_final = index, volume
            on_cut(record)
        return Summary(cuts=len(self.records), air_moves=sum(r.removed == 0 for r in self.records),
                       triangles_final=self.records[-1].triangles if self.records else 12,
                       triangles_peak=max((r.triangles for r in self.records), default=12),
                       volume_initial=volume0, volume_final=volume, removed=volume0 - volume,
                       seconds=0.5, warnings=[(4, "a rapid move removes material")])


@pytest.fixture
def fake_sim(monkeypatch):
    module = types.ModuleType("millsim.milling.simulation")
    module.Simulation = FakeSimulation
    module.CutRecord = CutRecord
    module.Summary = Summary
    monkeypatch.setitem(sys.modules, "millsim.milling.simulation", module)
    monkeypatch.setattr(FakeSimulation, "fail_at", None)
    monkeypatch.setattr(FakeSimulation, "instances", [])
    return FakeSimulation


@pytest.fixture
def job(tmp_path):
    (tmp_path / "prog.ngc").write_text(PROGRAM)
    data = {
        "stock": {"box": {"min": [0, 0, -20], "max": [60, 40, 0]}},
        "tools": {1: {"type": "ball", "diameter": 6, "length": 30, "segments": 8}},
        "toolpath": "prog.ngc",
        "output": {"dir": "out", "frames_every": 4, "image_size": [96, 72]},
    }
    path = tmp_path / "job.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(path)


def run(argv, capsys):
    code = cli.main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def leftovers(folder):
    return [name for _, _, names in os.walk(folder) for name in names if ".tmp" in name]


# ---------------------------------------------------------------------------------------- run
def test_run_writes_every_output(job, fake_sim, capsys, tmp_path):
    code, out, err = run(["run", job], capsys)
    assert code == 0, err
    sim = fake_sim.instances[-1]
    n = len(sim.records)
    assert n == len(sim.cuts) > 20   # the arc is linearised into many cuts
    folder = tmp_path / "out"
    expected = {"final.stl", "final.ply", "stats.csv", "summary.json", "tool_T1.ply", "growth.png", "frames"}
    assert expected <= set(os.listdir(folder))
    frames = sorted(os.listdir(folder / "frames"))
    assert frames == sorted([f"cut_{i:06d}.png" for i in range(4, n + 1, 4)] + ["final.png"])
    assert not leftovers(folder)
    assert "out: " in out and f"{n} cuts" in out
    assert "prog.ngc:4: warning: a rapid move removes material" in err

    # the meshes are the simulation's, lossless
    final = Mesh.load(str(folder / "final.ply"))
    assert np.array_equal(final.vertices, sim.mesh.vertices) and np.array_equal(final.faces, sim.mesh.faces)
    assert Mesh.load(str(folder / "final.stl")).volume == pytest.approx(sim.mesh.volume)
    assert np.array_equal(Mesh.load(str(folder / "tool_T1.ply")).vertices, sim.tool_meshes[1].vertices)


def test_stats_csv_rows_and_exact_floats(job, fake_sim, capsys, tmp_path):
    assert run(["run", job, "--no-render"], capsys)[0] == 0
    records = fake_sim.instances[-1].records
    with open(tmp_path / "out" / "stats.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    assert tuple(rows[0]) == cli.STATS_COLUMNS
    assert rows[0] == "cut,line,kind,x0,y0,z0,x1,y1,z1,triangles,vertices,volume,removed,ms".split(",")
    assert len(rows) - 1 == len(records)
    for row, record in zip(rows[1:], records):
        assert int(row[0]) == record.index and int(row[1]) == record.line and row[2] == record.kind
        assert tuple(float(v) for v in row[3:6]) == record.start      # bit for bit
        assert tuple(float(v) for v in row[6:9]) == record.end
        assert int(row[9]) == record.triangles and int(row[10]) == record.vertices
        assert float(row[11]) == record.volume and float(row[12]) == record.removed
        assert float(row[13]) == pytest.approx(record.ms)
    assert {r[2] for r in rows[1:]} == {"rapid", "feed", "arc"}


def test_summary_json(job, fake_sim, capsys, tmp_path):
    assert run(["run", job, "--no-render"], capsys)[0] == 0
    data = json.loads((tmp_path / "out" / "summary.json").read_text())
    records = fake_sim.instances[-1].records
    assert data["cuts"] == data["records"] == len(records)
    assert data["warnings"] == [{"line": 4, "message": "a rapid move removes material"}]
    assert data["warning_count"] == 1
    assert data["removed"] == pytest.approx(data["volume_initial"] - data["volume_final"])
    assert set(data["times"]) == {"simulation", "render", "write", "total"}
    assert data["tools"]["T1"]["file"] == "tool_T1.ply" and data["tools"]["T1"]["diameter"] == 6.0
    assert data["frames"] == []


def test_no_render_max_cuts_and_out(job, fake_sim, capsys, tmp_path):
    other = tmp_path / "elsewhere"
    code, _, err = run(["run", job, "--no-render", "--max-cuts", "3", "--out", str(other)], capsys)
    assert code == 0, err
    assert fake_sim.instances[-1].job.simulation.max_cuts == 3
    assert len((other / "stats.csv").read_text().splitlines()) == 1 + 3
    assert not (other / "frames").exists() and not (other / "growth.png").exists()
    assert not (tmp_path / "out").exists()


def test_frames_every_override_and_stale_frames_removed(job, fake_sim, capsys, tmp_path):
    assert run(["run", job, "--frames-every", "2", "--max-cuts", "5"], capsys)[0] == 0
    assert sorted(os.listdir(tmp_path / "out" / "frames")) == ["cut_000002.png", "cut_000004.png", "final.png"]
    (tmp_path / "out" / "frames" / "notes.txt").write_text("mine")
    assert run(["run", job, "--frames-every", "0", "--max-cuts", "5"], capsys)[0] == 0
    assert sorted(os.listdir(tmp_path / "out" / "frames")) == ["final.png", "notes.txt"]
    assert (tmp_path / "out" / "growth.png").exists()


def test_bad_job_is_one_line_exit_2(job, fake_sim, capsys, tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(open(job).read().replace("diameter: 6", "diameter: -6"))
    code, out, err = run(["run", str(path)], capsys)
    assert code == 2
    assert err == f"{path}: tools.1.diameter: must be > 0, got -6\n"
    assert "Traceback" not in err


def test_debug_shows_the_traceback(job, fake_sim, capsys, tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(open(job).read() + "colour: red\n")
    code, _, err = run(["run", str(path), "--debug"], capsys)
    assert code == 2
    assert "Traceback" in err and err.splitlines()[-1] == f"{path}: colour: unknown key " \
        "(allowed: stock, tools, toolpath, machine, simulation, output)"
    code, _, err = run(["--debug", "run", str(path)], capsys)
    assert code == 2 and "Traceback" in err


def test_gcode_error_is_file_line_exit_2(job, fake_sim, capsys, tmp_path):
    (tmp_path / "prog.ngc").write_text("G21\nG0 X1\nG7 X2\nM30\n")
    code, _, err = run(["run", job], capsys)
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith(f"{tmp_path / 'prog.ngc'}:3: "), err
    assert "Traceback" not in err


def test_error_raised_by_the_simulation_mid_run(job, fake_sim, capsys):
    fake_sim.fail_at = 5
    fake_sim.failure = GCodeError("arc radius cannot reach the end point", "prog.ngc", 8)
    code, _, err = run(["run", job], capsys)
    assert (code, err) == (2, "prog.ngc:8: arc radius cannot reach the end point\n")


def test_internal_error_exit_3_names_the_cut(job, fake_sim, capsys):
    fake_sim.fail_at = 5
    fake_sim.failure = RuntimeError("kernel exploded")
    code, _, err = run(["run", job], capsys)
    assert code == 3
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "cut after cut 4" in err and "line 6" in err and "RuntimeError: kernel exploded" in err
    code, _, err = run(["run", job, "--debug"], capsys)
    assert code == 3 and "Traceback" in err


def test_internal_error_while_rendering(job, fake_sim, capsys, monkeypatch):
    from millsim.job import render

    def broken(*args, **kwargs):
        raise MemoryError("no memory for the frame")

    monkeypatch.setattr(render, "render_frame", broken)
    code, _, err = run(["run", job], capsys)
    assert code == 3 and "rendering a frame (cut 4, program line 6)" in err


def test_missing_job_and_usage_errors(tmp_path, fake_sim, capsys):
    code, _, err = run(["run", str(tmp_path / "nope.yaml")], capsys)
    assert (code, err) == (2, f"{tmp_path / 'nope.yaml'}: no such job file\n")
    assert run([], capsys)[0] == 2
    assert run(["run"], capsys)[0] == 2
    assert run(["run", "x.yaml", "--max-cuts", "0"], capsys)[0] == 2
    assert run(["frobnicate"], capsys)[0] == 2
    assert run(["--help"], capsys)[0] == 0


def test_unwritable_output_is_exit_2(job, fake_sim, capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    code, _, err = run(["run", job, "--out", str(blocker / "sub")], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err


def test_progress_line():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    stream = Terminal()
    progress = cli._Progress(stream, total=10, enabled=True)
    for i in range(1, 11):
        progress.update(CutRecord(i, i, "feed", (0, 0, 0), (1, 1, 1), 1, 100 * i, 50 * i, 1.0, 0.0, 1.0))
    progress.finish()
    text = stream.getvalue()
    assert text.startswith("\r") and text.endswith("\n")
    last = text.rstrip("\n").split("\r")[-1]
    assert "10/10 cuts" in last and "cuts/s" in last and "1,000 triangles" in last
    quiet = io.StringIO()
    progress = cli._Progress(quiet, total=None, enabled=False)
    progress.update(CutRecord(1, 1, "feed", (0, 0, 0), (1, 1, 1), 1, 1, 1, 1.0, 0.0, 1.0))
    progress.finish()
    assert quiet.getvalue() == ""


# ---------------------------------------------------------------------------------------- check
def test_check_valid_job(job, capsys):
    code, out, err = run(["check", job], capsys)
    assert code == 0, err
    assert out.startswith(f"{job}: ok\n")
    assert "7 moves" in out and "1 arc" in out and "T1 ball 6 mm" in out


def test_check_reports_gcode_errors(job, capsys, tmp_path):
    (tmp_path / "prog.ngc").write_text("G21\nG0 X1\nG1 X2 Q5 F100\nM30\n")
    code, _, err = run(["check", job], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and ":3: " in err and "Traceback" not in err


def test_check_program_tool_not_in_job(job, capsys, tmp_path):
    (tmp_path / "prog.ngc").write_text("G21\nT2 M6\nG0 X1\nM30\n")
    code, _, err = run(["check", job], capsys)
    assert code == 2 and ":3: tool T2 is not among the job's tools" in err


def test_check_no_tool_selected_with_several_tools(job, capsys, tmp_path):
    data = yaml.safe_load(open(job))
    data["tools"][2] = {"type": "flat", "diameter": 3, "length": 20}
    path = tmp_path / "two.yaml"
    path.write_text(yaml.safe_dump(data))
    (tmp_path / "prog.ngc").write_text("G21\nG0 X1\nM30\n")
    code, _, err = run(["check", str(path)], capsys)
    assert code == 2 and ":2: the program moves before selecting a tool" in err


@pytest.mark.parametrize("name", ["demo", "finish_1200", "arcs"])
def test_check_the_projects_own_jobs(name, capsys):
    code, out, err = run(["check", os.path.join(ROOT, "configs", f"{name}.yaml")], capsys)
    assert code == 0, err
    if name == "finish_1200":
        assert "1,200 moves" in out and "1,200 linear cuts" in out


def test_the_command_exits_with_its_output_flushed():
    """The entry point ends the process without Python's teardown (`cli.entry`): what it wrote to
    a pipe arrives whole, and the exit code is main's."""
    root = Path(__file__).resolve().parent.parent
    done = subprocess.run([sys.executable, "-m", "millsim", "check", "configs/demo.yaml"], cwd=root,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("configs/demo.yaml: ok\n") and "stock    box 60 x 40 x 20 mm" in done.stdout
    done = subprocess.run([sys.executable, "-m", "millsim", "check", "configs/no_such_job.yaml"], cwd=root,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == cli.EXIT_INPUT
    assert done.stderr == "configs/no_such_job.yaml: no such job file\n" and done.stdout == ""


def _flat_tool_job(folder, depth):
    """folder/job.yaml: a 60 x 40 x depth mm box cut by a 6 mm flat end mill 30 mm long along
    folder/prog.ngc, into folder/out, no frames."""
    (folder / "job.yaml").write_text(
        f"stock:\n  box: {{min: [0, 0, -{depth}], max: [60, 40, 0]}}\n"
        "tools:\n  1: {type: flat, diameter: 6, length: 30, segments: 16}\n"
        "toolpath: prog.ngc\noutput:\n  dir: out\n  frames_every: 0\n")


def test_a_run_shows_its_first_warnings_and_counts_the_rest(tmp_path, capsys):
    """A 30 mm cutter in a raster 35 mm deep warns on every one of its 25 passes (the stock's
    top 5 mm above its cutting length): stderr shows the first SHOWN_WARNINGS and one line for
    the rest, summary.json holds them all. The real simulation, not a fake one."""
    rows = "".join(f"G1 Y{5 + row}\nG1 X{10 if row % 2 else 40}\n" for row in range(1, 13))
    (tmp_path / "prog.ngc").write_text("G21 G90\nG0 Z5\nG0 X10 Y5\nG1 Z-35 F300\nG1 X40\n" + rows + "G1 Z50\nM30\n")
    _flat_tool_job(tmp_path, depth=40)
    code, out, err = run(["run", str(tmp_path / "job.yaml"), "--no-render"], capsys)
    assert code == 0, err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    above = [w for w in summary["warnings"] if "above its cutting length (30 mm)" in w["message"]]
    assert len(above) == summary["warning_count"] == 25
    lines = err.splitlines()
    assert len(lines) == cli.SHOWN_WARNINGS + 1
    assert lines[0].startswith(f"{tmp_path / 'prog.ngc'}:5: warning: the tool above its cutting length")
    assert lines[-1] == (f"{tmp_path / 'prog.ngc'}: warning: 5 more warnings, every one in "
                         f"{tmp_path / 'out' / 'summary.json'}")


def test_a_run_reports_the_programs_own_warnings(tmp_path, capsys):
    """A program that ends without M2 or M30: `run` warns as `check` does, on stderr with the
    program's last line, and summary.json keeps the warning."""
    (tmp_path / "prog.ngc").write_text("G21 G90\nG0 Z5\nG0 X10 Y5\nG1 Z-1 F300\nG1 X40\n")
    _flat_tool_job(tmp_path, depth=10)
    code, out, err = run(["run", str(tmp_path / "job.yaml"), "--no-render"], capsys)
    assert code == 0, err
    assert f"{tmp_path / 'prog.ngc'}:5: warning: file ended without a program end (M2 or M30)" in err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [w["line"] for w in summary["warnings"] if "program end" in w["message"]] == [5]
    code, out, err = run(["check", str(tmp_path / "job.yaml")], capsys)
    assert code == 0 and f"{tmp_path / 'prog.ngc'}:5: warning: file ended without" in err


def test_an_error_in_the_final_check_leaves_the_records_and_a_checkpoint(tmp_path, capsys, monkeypatch):
    """A failure of the final exact check (here a MemoryError injected into it) exits 3 with a
    message naming the final check, not a cut; stats.csv and summary.json hold the cuts made and
    say how the run ended, beside a checkpoint from which --resume finishes the run."""
    import millsim.geometry.check as check_module

    (tmp_path / "prog.ngc").write_text("G21 G90\nG0 Z5\nG0 X10 Y5\nG1 Z-1 F300\nG1 X40\nG1 Y20\nM30\n")
    _flat_tool_job(tmp_path, depth=10)
    real_check = check_module.check

    def failing(mesh, *args, **kwargs):
        raise MemoryError("Allocation failed (probably too large).")

    monkeypatch.setattr(check_module, "check", failing)
    code, out, err = run(["run", str(tmp_path / "job.yaml"), "--no-render"], capsys)
    assert code == cli.EXIT_INTERNAL
    [line] = err.splitlines()
    assert line.startswith("millsim: internal error: the final check of the workpiece (after cut 5, the last): "
                           "MemoryError: Allocation failed")
    folder = tmp_path / "out"
    assert (folder / "checkpoint.npz").exists() and not (folder / "final.ply").exists()
    with open(folder / "stats.csv") as f:
        assert [row["cut"] for row in csv.DictReader(f)] == ["1", "2", "3", "4", "5"]
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["cuts"] == 5 and summary["outcome"]["status"] == "internal error"
    assert summary["outcome"]["exit_code"] == 3 and line.startswith(summary["outcome"]["error"])
    assert summary["outcome"]["after_cut"] == 5 and summary["outcome"]["checkpoint"]
    assert not [n for n in os.listdir(folder) if ".tmp" in n]
    monkeypatch.setattr(check_module, "check", real_check)
    code, out, err = run(["run", str(tmp_path / "job.yaml"), "--no-render", "--resume"], capsys)
    assert code == 0, err
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["outcome"] == {"status": "done", "exit_code": 0} and summary["resumed_after_cut"] == 5
    assert (folder / "final.ply").exists() and not (folder / "checkpoint.npz").exists()
