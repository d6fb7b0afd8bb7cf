"""The milling loop end to end: G-code -> sweeps -> local differences, against manifold3d."""
import numpy as np
import pytest

from millsim import check
from millsim.job.config import load_job
from millsim.milling.simulation import Simulation
from millsim.milling.sweep import sweep
from booleans_oracle import to_manifold

JOB = """
stock:
  box: {{min: [0, 0, -20], max: [60, 40, 0]}}
tools:
  1: {{type: ball, diameter: 6, length: 30, segments: 16}}
toolpath: prog.ngc
machine:
  start: [0, 0, 0]
output:
  dir: out
  frames_every: 0
"""


def run_program(tmp_path, program):
    (tmp_path / "prog.ngc").write_text(program)
    (tmp_path / "job.yaml").write_text(JOB.format())
    sim = Simulation(load_job(tmp_path / "job.yaml"))
    records = []
    summary = sim.run(on_cut=records.append)
    return sim, summary, records


def manifold_volume(sim, records):
    stock = to_manifold(sim.job.stock.build())
    tool = sim.tool_meshes[1]
    for r in records:
        if r.start != r.end:
            stock = stock - to_manifold(sweep(tool, r.start, r.end))
    return stock.volume()


def test_plunge_and_collinear_slot(tmp_path):
    program = "G21 G90\nG0 Z5\nG0 X5 Y8\nG1 Z-1.5 F300\nX20 F800\nX35\nX55\nZ-3 F300\nG0 Z5\nM30\n"
    sim, summary, records = run_program(tmp_path, program)
    mesh = sim.workpiece_mesh()
    assert check(mesh).is_valid, check(mesh).summary()
    assert [r.kind for r in records][:3] == ["rapid", "rapid", "feed"]
    assert records[0].start == (0.0, 0.0, 0.0)
    want = manifold_volume(sim, records)
    assert mesh.volume == pytest.approx(want, rel=1e-9)
    assert summary.volume_final == pytest.approx(want, rel=1e-9)
    # the volume column never increases
    vols = [r.volume for r in records]
    assert all(b <= a + 1e-9 for a, b in zip(vols, vols[1:]))


def test_moves_in_air_cost_nothing(tmp_path):
    program = "G21 G90\nG0 Z5\nG0 X50 Y30\nG0 X10\nM30\n"
    sim, summary, records = run_program(tmp_path, program)
    assert summary.air_moves == len(records) == 3
    assert sim.workpiece_mesh().volume == pytest.approx(60 * 40 * 20)
    assert any("never touches" in w for _, w in summary.warnings)


def test_repeated_pass_same_depth(tmp_path):
    program = "G21 G90\nG0 Z5\nG0 X5 Y8\nG1 Z-3 F300\nX55 F800\nX5\nX55\nG0 Z5\nM30\n"
    sim, summary, records = run_program(tmp_path, program)
    mesh = sim.workpiece_mesh()
    assert check(mesh).is_valid
    assert mesh.volume == pytest.approx(manifold_volume(sim, records), rel=1e-9)


def test_demo_job_runs_clean():
    import os

    job = load_job(os.path.join(os.path.dirname(__file__), "..", "configs", "demo.yaml"))
    sim = Simulation(job)
    records = []
    sim.run(on_cut=records.append)
    mesh = sim.workpiece_mesh()
    assert check(mesh).is_valid
    assert mesh.volume == pytest.approx(manifold_volume(sim, records), rel=1e-9)


def test_compacting_the_workpiece_changes_nothing(monkeypatch):
    """Dropping dead rows (renumbering faces and vertices in order, rebuilding the grid) after
    every cut gives the same workpiece, bit for bit, and the same per-cut records as never
    compacting; and it keeps the arrays at the live rows."""
    import os

    import millsim.milling.workpiece as wp

    job = load_job(os.path.join(os.path.dirname(__file__), "..", "configs", "demo.yaml"))

    def run(slack):
        monkeypatch.setattr(wp, "COMPACT_SLACK", slack)
        sim = Simulation(job)
        records = []
        sim.run(on_cut=records.append)
        return sim, [(r.triangles, r.vertices, r.volume, r.removed) for r in records]

    never, never_records = run(1 << 62)
    always, always_records = run(-(1 << 62))
    assert never.workpiece.compactions == 0 and always.workpiece.compactions > 20
    assert always_records == never_records
    a, b = never.workpiece_mesh(), always.workpiece_mesh()
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert always.workpiece.F.n == always.workpiece.n_faces
    assert never.workpiece.F.n > 2 * never.workpiece.n_faces


SHANK_JOB = """
stock:
  box: {min: [0, 0, -40], max: [60, 40, 0]}
tools:
  1: {type: flat, diameter: 6, length: 30, segments: 16}
toolpath: prog.ngc
output:
  dir: out
  frames_every: 0
"""


def run_shank_program(tmp_path, program):
    (tmp_path / "prog.ngc").write_text(program)
    (tmp_path / "job.yaml").write_text(SHANK_JOB)
    sim = Simulation(load_job(tmp_path / "job.yaml"))
    records = []
    summary = sim.run(on_cut=records.append)
    return sim, summary, records


def test_material_above_the_cutting_length_is_warned_with_its_volume(tmp_path):
    """A slot at Z-35 with a 30 mm cutter: its shank goes through the stock's top 5 mm, which
    the cutter leaves (warned on the slot's line, with manifold3d's volume of what is left there
    inside the shank's sweep); the plunge before it cleared its own column (no warning), and the
    rapid out of the slot cuts through the top layer (the rapid warning)."""
    from millsim.milling.cutter import shank

    program = "G21 G90\nG0 Z5\nG0 X10 Y30\nG1 Z-35 F300\nG1 X40\nG0 Z50\nM30\n"
    sim, summary, records = run_shank_program(tmp_path, program)
    lines = {line: message for line, message in summary.warnings}
    assert sorted(lines) == [5, 6] and lines[6].startswith("rapid move removes")
    assert lines[5].startswith("the tool above its cutting length (30 mm) meets ")
    warned = float(lines[5].split(" meets ")[1].split()[0])
    # manifold3d: the stock after the cuts up to the slot, within the shank's sweep along it
    stock = to_manifold(sim.job.stock.build())
    tool = sim.tool_meshes[1]
    slot = next(r for r in records if r.line == 5)
    for r in records[:records.index(slot) + 1]:
        if r.start != r.end:
            stock = stock - to_manifold(sweep(tool, r.start, r.end))
    prism = shank(tool, 50)
    above = stock ^ to_manifold(sweep(prism, slot.start, slot.end))
    assert above.volume() == pytest.approx(warned, rel=1e-5)
    # the 5 mm top layer over the slot's 30 mm, as wide as the shank (a little under the
    # cutter's 6 mm), with the shank's round end at X40, less the plunge's round hole at X10
    width = np.ptp(prism.vertices[:, 1])
    assert 5.85 < width < 6 and (30 * width - np.pi * 9 / 2) * 5 < warned < (30 * width + np.pi * 9 / 2) * 5


def test_a_shank_in_a_slot_its_cutter_cleared_is_not_warned(tmp_path):
    """A slot 5 mm deep, then the same path again 35 mm deep: the shank runs exactly where the
    cutter's flank cut the first slot (the same ring), touching its walls, and meets nothing."""
    program = "G21 G90\nG0 Z5\nG0 X10 Y20\nG1 Z-5 F300\nG1 X40\nG1 Z-35\nG1 X10\nG1 Z50\nM30\n"
    sim, summary, records = run_shank_program(tmp_path, program)
    assert summary.warnings == []
    assert check(sim.workpiece_mesh()).is_valid
