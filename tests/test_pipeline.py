"""Pipelined cutting (Workpiece.prepare / settle / finish, Simulation.run): each cut's check runs
on a second thread while the next cut is prepared. The results must be those of one cut after
the other, bit for bit, whether the checks pass, fail or leave a fin, and an error must leave
the workpiece as the last record has it."""
import dataclasses
import os
import time

import numba
import numpy as np
import pytest

import millsim.milling.workpiece as W
from millsim.job.config import load_job
from millsim.compile.jit import compare_exchange
from millsim.milling.simulation import PIPELINE_AFTER, Simulation

CUTS = 300


def _job(max_cuts=CUTS):
    job = load_job(os.path.join(os.path.dirname(__file__), "..", "configs", "finish_1200.yaml"))
    return dataclasses.replace(job, simulation=dataclasses.replace(job.simulation, max_cuts=max_cuts))


def _run(pipelined, job=None, on_cut=None):
    sim = Simulation(job or _job(), pipelined=pipelined)
    records = []

    def record(r):
        records.append(r)
        if on_cut is not None:
            on_cut(r)

    sim.run(on_cut=record)
    return sim, records


def _same(a, b):
    ma, mb = a[0].workpiece_mesh(), b[0].workpiece_mesh()
    assert np.array_equal(ma.vertices, mb.vertices) and np.array_equal(ma.faces, mb.faces)
    fields = [(r.index, r.line, r.start, r.end, r.triangles, r.vertices, r.volume, r.removed) for r in a[1]]
    assert fields == [(r.index, r.line, r.start, r.end, r.triangles, r.vertices, r.volume, r.removed) for r in b[1]]
    assert a[0].workpiece.nudged == b[0].workpiece.nudged


@pytest.fixture(scope="module")
def sequential():
    return _run(False)


def test_pipelined_cuts_are_the_sequential_cuts(sequential):
    piped = _run(True)
    _same(piped, sequential)
    assert len(piped[1]) == CUTS
    wp = piped[0].workpiece
    assert wp.overlapped > 0.9 * (CUTS - PIPELINE_AFTER)  # almost every cut after those was checked on the thread
    assert wp._generation < 0.05 * CUTS  # and passed (an undone cut is cut again: the same result)
    assert wp._pending is None


@pytest.mark.parametrize("verdict", [(False, 0), (True, 1)], ids=["failed", "finned"])
def test_a_check_that_fails_undoes_the_cut_and_cuts_it_again(sequential, monkeypatch, verdict):
    """Every fifth check of the check thread says the cut failed (or left a fin): the cut is
    undone (its rows dropped, the patch alive again, the next cut's preparation stale) and cut
    again by `subtract`, whose own checks are the real ones."""
    from millsim.milling.checker import Checker

    real = Checker.result
    calls = []

    def flaky(self):
        status, fins = real(self)
        calls.append(1)
        if len(calls) % 5 == 0:
            return (0 if verdict[0] else 1), verdict[1]
        return status, fins

    monkeypatch.setattr(Checker, "result", flaky)
    piped = _run(True)
    _same(piped, sequential)
    assert piped[0].workpiece._generation >= len(calls) // 5 > 10
    mesh = piped[0].workpiece_mesh()
    from millsim import check

    assert check(mesh).is_valid


def test_an_error_leaves_the_workpiece_of_the_last_record():
    """on_cut failing at a pipelined cut (a checkpoint's disk full, a user's interrupt): the
    workpiece is the one after that cut, with nothing pending, as in a run that stops there."""

    class Stop(Exception):
        pass

    def stop(r):
        if r.index == PIPELINE_AFTER + 40:
            raise Stop

    sim = Simulation(_job(), pipelined=True)
    with pytest.raises(Stop):
        sim.run(on_cut=stop)
    assert sim.workpiece._pending is None
    assert sim.workpiece.overlapped > 0
    reference = _run(False, job=_job(PIPELINE_AFTER + 40))
    a, b = sim.workpiece_mesh(), reference[0].workpiece_mesh()
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert sim.workpiece.volume == reference[0].workpiece.volume


def test_subtract_refuses_while_a_cut_is_pending():
    sim = Simulation(_job(), pipelined=True)
    wp = sim.workpiece
    cuts = [c for c in sim.linear_cuts() if not np.array_equal(c[2], c[3])]
    plan = sim.tool_plan(cuts[0][4])
    for line, kind, p0, p1, tool in cuts:
        solid = plan.sweep(p0, p1)
        if solid is not None and wp.finish(wp.prepare(solid), solid) is W.PENDING:
            break
    else:
        pytest.fail("no cut of the program was pipelined")
    with pytest.raises(RuntimeError, match="pending"):
        wp.subtract(solid)
    assert wp.settle() >= 0.0  # the volume it removed, now confirmed
    assert wp.settle() is None


def test_the_check_thread_stops_after_a_run_and_on_one_core(monkeypatch):
    from millsim.compile import warmup
    from millsim.milling.checker import checker

    sim, _ = _run(True, job=_job(PIPELINE_AFTER))
    assert sim.workpiece.overlapped == 0  # a short job is not pipelined
    sim, _ = _run(True, job=_job(PIPELINE_AFTER + 30))
    assert sim.workpiece.overlapped > 0 and checker().thread is None  # it spins only while a run lasts
    monkeypatch.setattr(warmup, "cores", lambda: 1)  # one core: a spinning thread would take it
    sim, _ = _run(True, job=_job(PIPELINE_AFTER + 30))
    assert sim.workpiece.overlapped == 0


def test_a_failing_check_thread_is_a_cut_error(monkeypatch):
    """An exception in the check thread's kernel reaches the main thread as the CutError of the
    pending cut; the workpiece is left as the last record has it."""
    from millsim.milling import checker as C
    from millsim.milling.simulation import CutError

    take = numba.njit(lambda header: compare_exchange(header, C._STATE, C.READY, C.RUNNING))

    def broken(header, floats, ints, flags, cosine):
        while not take(header):  # a check the main thread has not claimed meanwhile
            time.sleep(0)
        raise ValueError("broken check")

    monkeypatch.setattr(C, "_serve", broken)
    sim = Simulation(_job(), pipelined=True)
    records = []
    with pytest.raises(CutError, match="ValueError: broken check") as failure:
        sim.run(on_cut=records.append)
    assert failure.value.cut == len(records) + 1
    assert sim.workpiece._pending is None and C.checker().thread is None
    reference = _run(False, job=_job(len(records)))
    a, b = sim.workpiece_mesh(), reference[0].workpiece_mesh()
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)


def test_checks_the_thread_has_not_taken_are_run_by_the_main_thread(sequential, monkeypatch):
    """A check thread that never gets to run (its core taken by the host): the main thread,
    needing each result, takes the check itself; the results are the same, bit for bit."""
    from millsim.milling import checker as C

    def unscheduled(header, floats, ints, flags, cosine):
        while header[C._STATE] != C.STOP:
            time.sleep(0.001)

    monkeypatch.setattr(C, "_serve", unscheduled)
    before = C.checker().claimed
    piped = _run(True)
    _same(piped, sequential)
    assert piped[0].workpiece.overlapped > 0.9 * (CUTS - PIPELINE_AFTER)
    assert C.checker().claimed - before == piped[0].workpiece.overlapped
