"""Checkpoints and `--resume`: a run killed anywhere (SIGKILL, Ctrl-C, a resource limit) and
resumed ends with the same final.ply, byte for byte, and the same stats.csv (but for the `ms`
timing column) as a run never interrupted. Every run here is the real CLI in a subprocess."""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from millsim.milling.limits import Limits, growth_bytes

JOB = """
stock:
  box: {{min: [0, 0, -10], max: [40, 30, 0]}}
tools:
  1: {{type: ball, diameter: 6, length: 30, segments: 16}}
toolpath: prog.ngc
simulation:
  checkpoint_every: 5
  checkpoint_min_seconds: 0
  max_triangles: {max_triangles}
output:
  dir: out
  frames_every: 0
"""


#: Raster rows: enough cuts that a run is still going when the test has seen its checkpoints
#: and waited its random moment (a cut takes a few milliseconds).
ROWS = 12


def program() -> str:
    """A raster of ROWS rows of six collinear pieces at Z-1, and a quarter arc away from it."""
    lines = ["G21 G90", "G0 Z5", "G0 X4 Y5", "G1 Z-1 F300"]
    for row in range(ROWS):
        xs = [4 + 5 * i for i in range(1, 7)]
        for x in xs if row % 2 == 0 else xs[::-1][1:] + [4]:
            lines.append(f"G1 X{x}")
        if row < ROWS - 1:
            lines.append(f"G1 Y{5 + 2 * (row + 1)}")
    lines += ["G0 Z5", "G0 X26 Y27", "G1 Z-0.5", "G2 X28 Y29 I2 J0", "G0 Z5", "M30"]
    return "\n".join(lines) + "\n"


def write_job(folder, max_triangles=20_000_000):
    folder.mkdir(exist_ok=True)
    (folder / "prog.ngc").write_text(program())
    (folder / "job.yaml").write_text(JOB.format(max_triangles=max_triangles))
    return folder / "job.yaml"


def command(job, *extra):
    return [sys.executable, "-m", "millsim", "run", str(job), "--no-render", *extra]


def run(job, *extra):
    return subprocess.run(command(job, *extra), capture_output=True, text=True, timeout=120)


def stats_without_ms(folder) -> list[str]:
    lines = (folder / "stats.csv").read_text().splitlines()
    assert lines[0].endswith(",ms")
    return [line.rsplit(",", 1)[0] for line in lines]


def checkpoint_state(path):
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return (st.st_mtime_ns, st.st_size, st.st_ino)


def wait_for_checkpoints(process, path, count, deadline=60.0):
    """Block until `process` has renamed `count` new checkpoints into place (each a new inode)."""
    seen, last = 0, checkpoint_state(path)
    end = time.monotonic() + deadline
    while seen < count:
        assert process.poll() is None, "the run ended before its checkpoints"
        assert time.monotonic() < end, "no checkpoint in time"
        now = checkpoint_state(path)
        if now is not None and now != last:
            seen += 1
            last = now
        time.sleep(0.002)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run: its final.ply bytes and stats rows."""
    folder = tmp_path_factory.mktemp("reference")
    job = write_job(folder)
    result = run(job)
    assert result.returncode == 0, result.stderr
    out = folder / "out"
    assert not (out / "checkpoint.npz").exists()     # removed once the outputs are complete
    rows = stats_without_ms(out)
    assert len(rows) - 1 == 7 * ROWS + 14
    return (out / "final.ply").read_bytes(), rows


def assert_same_as_reference(out, reference):
    final, rows = reference
    assert (out / "final.ply").read_bytes() == final
    assert stats_without_ms(out) == rows
    assert not (out / "checkpoint.npz").exists()
    assert not [n for n in os.listdir(out) if ".tmp" in n]


def test_sigkill_at_checkpoints_and_random_points_then_resume(tmp_path, reference):
    job = write_job(tmp_path)
    out = tmp_path / "out"
    ckpt = out / "checkpoint.npz"
    rng = random.Random(5)
    # right after the run's 2nd checkpoint (cut 10) is in place; then at random moments after the
    # resumed runs' 1st (cut 15) and 2nd (cut 25) checkpoints
    for count, delay in ((2, 0.0), (1, rng.uniform(0.0, 0.05)), (2, rng.uniform(0.0, 0.05))):
        extra = ("--resume",) if ckpt.exists() else ()
        process = subprocess.Popen(command(job, *extra), stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL)
        try:
            wait_for_checkpoints(process, ckpt, count)
            time.sleep(delay)
        finally:
            process.send_signal(signal.SIGKILL)
            process.wait(timeout=30)
        assert process.returncode == -signal.SIGKILL
        assert ckpt.exists()
    result = run(job, "--resume")
    assert result.returncode == 0, result.stderr
    assert_same_as_reference(out, reference)


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_ctrl_c_or_sigterm_writes_a_checkpoint_and_exits(tmp_path, reference, signum, code):
    job = write_job(tmp_path)
    out = tmp_path / "out"
    process = subprocess.Popen(command(job), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_checkpoints(process, out / "checkpoint.npz", 1)
        process.send_signal(signum)
        _, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == code, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert "interrupted after cut" in last and "checkpoint after cut" in last and "--resume" in last
    assert (out / "checkpoint.npz").exists() and not (out / "final.ply").exists()
    result = run(job, "--resume")
    assert result.returncode == 0, result.stderr
    assert_same_as_reference(out, reference)


def triangle_limit(reference) -> tuple[int, int]:
    """A max_triangles the reference run exceeds midway, and the first cut that exceeds it."""
    rows = [row.split(",") for row in reference[1][1:]]
    limit = max(int(r[9]) for r in rows[:len(rows) // 2])
    first = next(int(r[0]) for r in rows if int(r[9]) > limit)
    return limit, first


def test_max_triangles_stops_with_a_checkpoint_then_resumes(tmp_path, reference):
    limit, first = triangle_limit(reference)
    job = write_job(tmp_path, max_triangles=limit)
    out = tmp_path / "out"
    result = run(job)
    assert result.returncode == 3
    [line] = result.stderr.splitlines()
    assert line.startswith(f"millsim: stopped at cut {first} (line ")
    assert f"simulation.max_triangles ({limit:,})" in line and "checkpoint" in line
    assert (out / "checkpoint.npz").exists() and not (out / "final.ply").exists()
    # the limit is a run-length option: raising it does not change the job's fingerprint
    write_job(tmp_path)
    result = run(job, "--resume")
    assert result.returncode == 0, result.stderr
    assert_same_as_reference(out, reference)
    assert json.loads((out / "summary.json").read_text())["resumed_after_cut"] == first


def test_resume_refuses_a_changed_job_or_a_missing_checkpoint(tmp_path, reference):
    job = write_job(tmp_path)
    result = run(job, "--resume")
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        f"{tmp_path / 'out' / 'checkpoint.npz'}: no checkpoint to resume from (run without --resume)"]
    # a checkpoint from a run stopped by its triangle limit, then a changed program
    write_job(tmp_path, max_triangles=triangle_limit(reference)[0])
    assert run(job).returncode == 3
    (tmp_path / "prog.ngc").write_text(program().replace("Z-1 ", "Z-1.5 "))
    result = run(job, "--resume")
    assert result.returncode == 2
    [line] = result.stderr.splitlines()
    assert "the job changed since this checkpoint was written (program)" in line
    (tmp_path / "out" / "checkpoint.npz").write_bytes(b"PK\x03\x04 not a zip")   # a torn copy
    result = run(job, "--resume")
    assert result.returncode == 2
    [line] = result.stderr.splitlines()
    assert line.startswith(f"{tmp_path / 'out' / 'checkpoint.npz'}: cannot read the checkpoint")


def test_memory_guard_stops_before_the_workpiece_outgrows_the_machine():
    from millsim.geometry.mesh import Mesh
    from millsim.milling.workpiece import Workpiece

    wp = Workpiece(Mesh.box([0, 0, 0], [1, 1, 1]), cell_size=1.0)
    need = growth_bytes(wp)
    assert need > 0
    assert Limits(100, available=lambda: 4 * need).problem(wp) is None
    problem = Limits(100, available=lambda: need).problem(wp)
    assert problem.startswith("out of memory") and "GiB available" in problem
    assert Limits(100, available=lambda: None).problem(wp) is None   # no /proc/meminfo: no guard
    assert "more than simulation.max_triangles (11)" in Limits(11).problem(wp)


def _checkpoint_contents(path):
    import json

    import numpy as np

    with np.load(path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files if name != "meta"}
        meta = json.loads(data["meta"].tobytes().decode("utf-8"))
    return arrays, meta


def test_a_background_checkpoint_holds_the_state_it_was_taken_in(tmp_path, monkeypatch):
    """The run cuts on while `Writer` writes: what it writes is the workpiece and progress of
    the cut it was asked after, as `checkpoint.save` writes them then, even when the file is
    written only once the run has ended."""
    import threading

    from millsim.job import checkpoint
    from millsim.job.config import load_job
    from millsim.milling.simulation import Simulation

    sim = Simulation(load_job(str(write_job(tmp_path))))
    in_line, behind = tmp_path / "in_line", tmp_path / "behind"
    in_line.mkdir()
    behind.mkdir()
    gate = threading.Event()
    write = checkpoint._write

    def held_write(*args):
        assert gate.wait(timeout=60)
        return write(*args)

    monkeypatch.setattr(checkpoint, "_write", held_write)
    writer = checkpoint.Writer()
    rows = []

    def on_cut(record):
        rows.append(str(record.index))
        if record.index == 20:
            with monkeypatch.context() as m:
                m.setattr(checkpoint, "_write", write)
                checkpoint.save(str(in_line), sim, sim.summary, {"rows": rows})
            writer.save(str(behind), sim, sim.summary, {"rows": rows})

    sim.run(on_cut=on_cut)
    assert sim.summary.cuts > 40 and writer.last is None   # cut on past it, the file not written yet
    gate.set()
    writer.wait()
    assert writer.last == (str(behind / checkpoint.FILE_NAME), 20)
    arrays, meta = _checkpoint_contents(in_line / checkpoint.FILE_NAME)
    arrays_behind, meta_behind = _checkpoint_contents(behind / checkpoint.FILE_NAME)
    assert meta_behind == meta and meta["summary"]["cuts"] == 20 and len(meta["extra"]["rows"]) == 20
    assert arrays_behind.keys() == arrays.keys()
    for name, value in arrays.items():
        assert np.array_equal(arrays_behind[name], value), name


def test_a_failed_background_checkpoint_is_raised_by_wait(tmp_path):
    from millsim.job import checkpoint
    from millsim.job.config import load_job
    from millsim.milling.simulation import Simulation

    sim = Simulation(load_job(str(write_job(tmp_path))))
    summary = sim.run()
    writer = checkpoint.Writer()
    writer.save(str(tmp_path / "missing"), sim, summary, {})
    with pytest.raises(FileNotFoundError):
        writer.wait()
    writer.wait()   # raised once
    writer.save(str(tmp_path), sim, summary, {}, wait=True)
    assert writer.last == (str(tmp_path / checkpoint.FILE_NAME), summary.cuts)


def test_a_checkpoint_that_cannot_be_written_stops_the_run_with_one_line(tmp_path):
    job = write_job(tmp_path)
    blocked = tmp_path / "out" / "checkpoint.npz"
    blocked.mkdir(parents=True)
    (blocked / "in the way").write_text("")   # a folder where the checkpoint goes
    result = run(job)
    assert result.returncode == 2
    [line] = result.stderr.splitlines()
    assert line == f"{blocked}: Is a directory (while writing a checkpoint)"
    assert not (tmp_path / "out" / "final.ply").exists()
    assert not [n for n in os.listdir(tmp_path / "out") if ".tmp" in n]


@pytest.mark.parametrize("min_seconds, expected", [(0, "every 5 cuts"), (3600, "none")])
def test_checkpoints_wait_for_their_minimum_interval(tmp_path, monkeypatch, min_seconds, expected):
    """checkpoint_every cuts, and only once checkpoint_min_seconds have passed since the last one
    (the run's start before the first): a fast run writes few, however small checkpoint_every."""
    from millsim.job import checkpoint, cli

    job = write_job(tmp_path)
    job.write_text(job.read_text().replace("checkpoint_min_seconds: 0", f"checkpoint_min_seconds: {min_seconds}"))
    after = []
    save = checkpoint.Writer.save

    def counted(self, folder, sim, summary, extra, wait=False):
        after.append(int(summary.cuts))
        return save(self, folder, sim, summary, extra, wait=wait)

    monkeypatch.setattr(checkpoint.Writer, "save", counted)
    assert cli.main(["run", str(job), "--no-render"]) == 0
    cuts = 7 * ROWS + 14
    assert after == (list(range(5, cuts + 1, 5)) if expected == "every 5 cuts" else [])
    assert not (tmp_path / "out" / "checkpoint.npz").exists()
