"""The 1,200-cut regression suite (issue 4): four jobs, each a different stress, against golden data.

    configs/raster_1200.yaml    ball-end raster finish, rows split into collinear pieces
    configs/rough_1200.yaml     multi-depth roughing with plunges and ramps
    configs/surface_1200.yaml   3-D surface finish with arcs (I J, R, helical; 1,200 chords)
    configs/coincide_1200.yaml  coincidences: repeated and reversed passes, skims, tangent walls

(the programs are made by toolpaths/generate.py). For each job: the workpiece passes
`millsim.check` every 100 cuts and at the end, the stock volume never increases (beyond 1e-9
relative), and the run matches tests/data/regression/<name>.json: the triangle count after every
cut exactly, the volume every 100 cuts within 1e-9 relative. The test stops at the first cut
that differs. The golden volumes agree with manifold3d applying the same cuts one by one (checked
by the regeneration, recorded in the data file, and re-checked here on the stored numbers).

When a change is meant to alter what the jobs produce, regenerate the data and say so in the
commit:

    python tests/regression/regenerate.py [NAME ...]      # default: all four jobs

The four jobs took 30 to 60 s each at commit bcad0a4 (16-segment cutters so that the suite
stays within 5 minutes on a 2-core machine).
"""
from __future__ import annotations

import os

import pytest

import golden

from millsim.milling.simulation import CutError

#: Jobs the engine cannot finish yet: name -> reason (the cut, the line and the message). The
#: test expects a CutError or an invalid workpiece at a checkpoint (and still checks every cut
#: before it against the golden data); once the engine is fixed it fails (strict) until the
#: golden data are regenerated.
KNOWN_FAILURES: dict[str, str] = {}


def _params():
    for name in golden.JOBS:
        marks = []
        if name in KNOWN_FAILURES:
            marks.append(pytest.mark.xfail(raises=(CutError, golden.InvalidWorkpiece), strict=True,
                                           reason=KNOWN_FAILURES[name]))
        yield pytest.param(name, marks=marks, id=name)


def _golden(name: str) -> dict:
    path = golden.data_path(name)
    if not os.path.exists(path):
        pytest.fail(f"no golden data {path}: run python tests/regression/regenerate.py {name}")
    return golden.load(name)


@pytest.mark.parametrize("name", golden.JOBS)
def test_golden_data_agree_with_manifold3d(name):
    """The stored millsim volumes agree with the stored manifold3d ones (a hand-edited or
    half-written data file fails here) and the checkpoints are the suite's."""
    data = _golden(name)
    stock = data["stock_volume"]
    cuts = [row["cut"] for row in data["checkpoints"]]
    last = data["cuts"]
    if data["failure"] is None:
        expected = list(range(golden.CHECK_EVERY, last + 1, golden.CHECK_EVERY))
        if last % golden.CHECK_EVERY:
            expected.append(last)
    else:  # the checkpoints before the failing cut
        expected = list(range(golden.CHECK_EVERY, data["failure"]["cut"], golden.CHECK_EVERY))
    assert cuts == expected
    assert len(data["triangles_per_cut"]) == last
    for row in data["checkpoints"]:
        assert abs(row["volume"] - row["manifold3d_volume"]) <= golden.ORACLE_STOCK_RTOL * stock, row
        assert row["triangles"] == data["triangles_per_cut"][row["cut"] - 1]
    if data["failure"] is None:
        assert last == 1200
        assert data["triangles_final"] == data["triangles_per_cut"][-1]
    assert data["triangles_peak"] == max(data["triangles_per_cut"])


@pytest.mark.parametrize("name", list(_params()))
def test_regression(name):
    data = _golden(name)
    triangles = data["triangles_per_cut"]
    volumes = {row["cut"]: row["volume"] for row in data["checkpoints"]}

    def on_cut(record):
        i = record.index
        assert i <= len(triangles), f"{name}: cut {i} (line {record.line}): golden data end at cut {len(triangles)}"
        assert record.triangles == triangles[i - 1], (
            f"{name}: cut {i} (line {record.line}) leaves {record.triangles} triangles, golden "
            f"{triangles[i - 1]} (regenerate if meant: python tests/regression/regenerate.py {name})")

    def on_checkpoint(cut, volume, count):
        assert volume == pytest.approx(volumes[cut], rel=golden.VOLUME_RTOL, abs=0), \
            f"{name}: volume after cut {cut} is {volume!r}, golden {volumes[cut]!r}"

    run = golden.run_job(name, on_checkpoint=on_checkpoint, on_cut=on_cut)
    # reached only when the job ran to the end
    assert data["failure"] is None, (
        f"{name}: the golden data record a failure ({data['failure']['message']}) but the run "
        f"completed: regenerate with python tests/regression/regenerate.py {name}")
    assert len(run.records) == data["cuts"] == run.sim.total_cuts == 1200
    assert [c for c, _, _ in run.checkpoints] == list(volumes)


def test_coincide_program_touches_the_walls_exactly():
    """coincide_1200.ngc places the cutter's outermost vertex exactly on the walls x = 60 and
    y = 0 for the job's tessellation; a change of the cutter mesh or the job breaks that."""
    import numpy as np

    from millsim.job.config import load_job
    from millsim.milling.simulation import Simulation

    sim = Simulation(load_job(golden.job_path("coincide_1200")))
    tool = sim.job.tools[1].mesh().vertices
    xs = {p[0] for _, _, p0, p1, _ in sim.linear_cuts() for p in (p0, p1)}
    ys = {p[1] for _, _, p0, p1, _ in sim.linear_cuts() for p in (p0, p1)}
    assert any(x + tool[:, 0].max() == 60.0 for x in xs)
    assert any(y + tool[:, 1].min() == 0.0 for y in ys)
    assert np.all(tool[:, 2] >= 0.0) and tool[:, 2].min() == 0.0  # the tip skims Z0 exactly
