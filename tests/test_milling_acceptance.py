"""Issue 3's first acceptance check, end to end through the command line: a program of linear
moves (G0 and G1, modal axis words, a G91 and a G20 section, collinear pieces, a pass repeated at
the same depth, a pass grazing the stock's top face, a rapid through material).

`final.ply` must pass `check`, its volume must equal what manifold3d gets applying the same cuts
(hulls of `tool_T1.ply` between the start and end points in `stats.csv`) one by one, within 1e-6
of the stock volume, and every cut's end point must lie on the path LinuxCNC's interpreter makes
of the program (its stored canonical output, tests/data/gcode/linear.canon).
"""
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from millsim import check
from millsim.geometry.mesh import Mesh
from millsim.milling.sweep import prepare
from booleans_oracle import to_manifold
import gcode_reference

DATA = Path(__file__).parent / "data" / "gcode"
STOCK_VOLUME = 60 * 40 * 20

JOB = """\
stock:
  box: {{min: [0, 0, -20], max: [60, 40, 0]}}
tools:
  1: {{type: ball, diameter: 6, length: 30, segments: 16}}
toolpath: {program}
output:
  dir: out
  frames_every: 0
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("linear")
    (folder / "job.yaml").write_text(JOB.format(program=DATA / "linear.ngc"))
    done = subprocess.run([sys.executable, "-m", "millsim", "run", str(folder / "job.yaml"), "--no-render"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    with open(folder / "out" / "stats.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    return folder / "out", rows, done.stderr


def test_final_mesh_is_valid(run):
    out, rows, _ = run
    report = check(Mesh.load(out / "final.ply"))
    assert report.is_valid, report.summary()


def test_volume_matches_manifold3d_applying_the_same_cuts(run):
    out, rows, _ = run
    tool = Mesh.load(out / "tool_T1.ply")
    plan = prepare(tool)
    stock = to_manifold(Mesh.box([0, 0, -20], [60, 40, 0]))
    for r in rows:
        p0 = np.array([float(r["x0"]), float(r["y0"]), float(r["z0"])])
        p1 = np.array([float(r["x1"]), float(r["y1"]), float(r["z1"])])
        if np.array_equal(p0, p1):
            continue
        solid = plan.sweep(p0, p1)
        if solid is not None:
            stock = stock - to_manifold(solid)
    final = Mesh.load(out / "final.ply")
    assert abs(final.volume - stock.volume()) <= 1e-6 * STOCK_VOLUME
    assert float(rows[-1]["volume"]) == pytest.approx(final.volume, rel=1e-12)


def test_cut_end_points_lie_on_linuxcncs_path(run):
    _, rows, _ = run
    moves = gcode_reference.parse_canon((DATA / "linear.canon").read_text())
    assert len(rows) == len(moves)
    start = np.zeros(3)  # LinuxCNC starts at the origin, as the job does
    for r, move in zip(rows, moves):
        p0 = np.array([float(r["x0"]), float(r["y0"]), float(r["z0"])])
        p1 = np.array([float(r["x1"]), float(r["y1"]), float(r["z1"])])
        # cut points are snapped to millsim's 2**-20 mm grid
        tolerance = move.resolution + 2.0 ** -20
        assert np.abs(p0 - start).max() <= tolerance
        assert np.abs(p1 - np.array(move.end)).max() <= tolerance
        assert r["kind"] == move.kind
        start = np.array(move.end)


def test_the_rapid_through_material_is_reported(run):
    _, rows, stderr = run
    lines = stderr.splitlines()
    # the G0 X55 along the slot bottom, and only it (the retracts and the graze remove nothing)
    assert len(lines) == 1 and lines[0].endswith(" mm^3 of material")
    assert "linear.ngc:42: warning: rapid move removes" in lines[0]
