"""Cuts made in a pipeline on two cores: a cut's exact check runs while the next cut is computed.

A cut (`Workpiece.subtract`) computes the cut patch, checks it exactly (no face it made may
cross another, zero area, the open boundary kept; millsim/workpiece.py) and writes it back. The
check is about a third of the work and almost never fails (a fraction of a percent of the cuts,
which then try their other options). So the pipeline writes the first option back at once,
hands its check to a second thread, and starts the next cut on the workpiece that results:
gathering its patch and running the Boolean stages, whose kernels release the GIL like the
check's. Before the next cut writes anything back, the check is waited for (`settle`). When it
failed, the cut is taken back (`Workpiece._undo`) and made again the sequential way, and the next
cut starts again on that workpiece. Every cut is written back only after the one before it has
passed, so the results are those of `Workpiece.subtract` cut by cut, bit for bit.

Used by `Simulation.run` when two cores are available (MILLSIM_PIPELINE=0 turns it off).
"""
from __future__ import annotations

import dataclasses
import os
from concurrent.futures import ThreadPoolExecutor

from millsim.errors import BooleanError
from millsim.geometry.mesh import Mesh
from millsim.workpiece import MILLING_GROWTH, Workpiece

SWITCH_ENV = "MILLSIM_PIPELINE"


def available() -> bool:
    """Whether cuts should be pipelined: two cores or more for this process, not turned off."""
    if os.environ.get(SWITCH_ENV, "").strip().lower() in ("0", "false", "no", "off"):
        return False
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - platforms without affinity
        cores = os.cpu_count() or 1
    return cores >= 2


@dataclasses.dataclass
class Prepared:
    """A cut computed on the workpiece as it stood (`compactions` and `takebacks` at that time):
    its patch (None: no face near the tool) and its first option, or the error its first attempt
    raised."""

    tool: Mesh
    patch: object
    option: object
    error: Exception | None
    state: tuple


class CutPipeline:
    """prepare(tool) -> settle() -> launch(prepared), cut after cut (`Simulation.run`).

    prepare : the cut's patch and first option, on the workpiece with the pending cut in it
    settle  : waits for the pending cut's check; takes the cut back and makes it again the
              sequential way when it failed. Returns that cut's removed volume (None if no cut
              was pending); the workpiece is then exactly as after that cut.
    launch  : writes the prepared cut back and starts its check (returns None: it is pending),
              or makes the cut the sequential way when its first option cannot be taken on
              trust (returns the removed volume). A prepared cut whose workpiece changed in
              `settle` is prepared again first.
    """

    def __init__(self, workpiece: Workpiece):
        self.wp = workpiece
        self.takebacks = 0  # cuts whose check failed, taken back and made again
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="millsim-check")
        self._pending = None  # (tool, journal, future, removed)

    def _state(self) -> tuple:
        return (self.wp.compactions, self.takebacks)

    def prepare(self, tool: Mesh) -> Prepared:
        patch = self.wp._gather(tool)
        if patch is None:
            return Prepared(tool, None, None, None, self._state())
        try:
            option = self.wp._options(patch, None, MILLING_GROWTH)[0]
        except BooleanError as exc:
            return Prepared(tool, patch, None, exc, self._state())
        return Prepared(tool, patch, option, None, self._state())

    def launch(self, prepared: Prepared):
        if self._pending is not None:
            raise RuntimeError("launch before the pending cut settled")
        if prepared.state != self._state():
            prepared = self.prepare(prepared.tool)
        if prepared.option is None:  # no face near, or the first attempt failed: sequentially
            return self.wp.subtract(prepared.tool)
        patch, option = prepared.patch, prepared.option
        outside = self.wp._outside_faces(patch, option)  # reads the grid: before the write-back
        removed, journal = self.wp._commit(patch, option.mesh)
        future = self._pool.submit(Workpiece._verdict, patch, option, outside)
        self._pending = (prepared.tool, journal, future, removed)
        return None

    def settle(self):
        if self._pending is None:
            return None
        tool, journal, future, removed = self._pending
        self._pending = None
        try:
            problem, fins = future.result()
        except BaseException:
            self.wp._undo(journal)
            self.takebacks += 1
            raise
        if problem is None and fins == 0:
            self.wp._compact_if_mostly_dead()
            return removed
        self.wp._undo(journal)
        self.takebacks += 1
        return self.wp.subtract(tool)

    def abandon(self) -> None:
        """Take back the pending cut, if any, unchecked (a run stopped by an exception): the
        workpiece is then as after the last settled cut."""
        if self._pending is not None:
            tool, journal, future, removed = self._pending
            self._pending = None
            future.cancel()
            try:
                future.result()
            except BaseException:
                pass
            self.wp._undo(journal)
            self.takebacks += 1

    def close(self) -> None:
        self.abandon()
        self._pool.shutdown(wait=True)
