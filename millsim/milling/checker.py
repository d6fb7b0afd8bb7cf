"""The thread that checks pipelined cuts (`Workpiece.finish` / `settle`).

While cuts are pipelined, a second thread runs one kernel, `_serve`: it spins on a mailbox for
the next cut's check, runs `workpiece._verdict_kernel` on the arrays the main thread copied in
and posts (status, fins). Nothing passes between the threads but memory: no Python, no GIL, no
system call. Handing a call to a sleeping thread through a queue cost about 0.1 ms here (waking
a sleeping thread in this KVM guest), a sixteenth of a cut, and the thread's Python then
waited for the GIL the main thread holds between its kernels. The price is a second core kept
busy while a run lasts: `stop` (Simulation.run does at its end) lets the thread finish.

Mailbox: `header` (int64) holds the state, the results and the arrays' sizes; the arrays lie
in three growable buffers (float64, int64, bool). The main thread writes them, then stores
READY with release ordering; the thread takes the check (READY -> RUNNING, one atomic
exchange), checks, writes the results and stores DONE (millsim.compile.jit.load_acquire /
store_release / compare_exchange).

A check the thread has not taken by the time the main thread needs its result, the main
thread takes itself (READY -> CLAIMED) and runs: the thread is not running. On a virtual
machine whose host is busy, a virtual core is now and then left unscheduled for milliseconds
(steal time): in 3,000 cuts of bear.nc, 250 to 440 checks kept the main thread waiting over
0.1 ms, up to 19 ms from post to result, for a check that takes about 0.4 ms. A check the
thread has begun is waited for. A thread that died before taking a check no longer leaves the
main thread spinning either.
"""
from __future__ import annotations

import atexit
import threading

import numpy as np

from millsim.compile.jit import (
    compare_exchange,
    inner,
    load_acquire,
    njit,
    spin_pause,
    store_release,
)
from millsim.milling.verdict import _verdict_kernel

IDLE, READY, DONE, STOP, FAILED, RUNNING, CLAIMED = 0, 1, 2, 3, 4, 5, 6
# header slots: the state, the results, then the sizes `_post` writes
_STATE, _STATUS, _FINS, _SIZES = 0, 1, 2, 3
_HEADER = 16


class Checker:
    """One check in flight at a time (`submit`, then `result`)."""

    def __init__(self):
        self.header = np.zeros(_HEADER, dtype=np.int64)
        self.floats = np.empty(1 << 14)
        self.ints = np.empty(1 << 15, dtype=np.int64)
        self.flags = np.empty(1 << 12, dtype=np.bool_)
        self.cosine = np.empty(1)
        self.thread = None
        self.error = None
        self.in_flight = False
        self.claimed = 0  # checks the main thread ran itself (`result`)

    def submit(self, V, F, boundary, n_patch, n_local, fresh, alike, OV, OF, k, fin_cosine) -> None:
        """Hand `_verdict_kernel`'s arguments to the thread."""
        if self.in_flight:
            raise RuntimeError("a check is in flight: take its result first")
        floats = 3 * (len(V) + len(OV))
        ints = 3 * (len(F) + len(OF)) + len(boundary) + len(fresh)
        if floats > len(self.floats) or ints > len(self.ints) or len(alike) > len(self.flags):
            self.stop()  # the thread holds the buffers: grown while it rests
            self.floats = np.empty(max(2 * len(self.floats), floats))
            self.ints = np.empty(max(2 * len(self.ints), ints), dtype=np.int64)
            self.flags = np.empty(max(2 * len(self.flags), len(alike)), dtype=np.bool_)
        if self.thread is None:
            self.error = None
            self.header[_STATE] = IDLE
            self.thread = threading.Thread(target=self._serve, name="millsim-check", daemon=True)
            self.thread.start()
        self.cosine[0] = fin_cosine  # read by the thread after READY, as the arrays are
        _post(self.header, self.floats, self.ints, self.flags, V, F, boundary, n_patch, n_local, fresh, alike, OV,
              OF, k)
        self.in_flight = True

    def result(self) -> tuple[int, int]:
        """Wait for the check in flight: `_verdict_kernel`'s (status, fins)."""
        if not self.in_flight:
            raise RuntimeError("no check is in flight")
        self.in_flight = False
        try:
            state, status, fins = _await(self.header, self.floats, self.ints, self.flags, self.cosine)
        except BaseException:  # the check failed on this thread (CLAIMED): the mailbox is free
            self.header[_STATE] = IDLE
            raise
        if state == CLAIMED:
            self.claimed += 1
        elif state == FAILED:
            error, self.error = self.error, None
            self.stop()
            raise error
        return int(status), int(fins)

    def stop(self) -> None:
        """Let the thread finish, unless a check is in flight (its workpiece's `settle` or
        `cancel` takes it; the thread is a daemon, so an exit does not wait for it)."""
        if self.thread is None or self.in_flight:
            return
        _stop(self.header)
        self.thread.join()
        self.thread = None

    def _serve(self):
        try:
            _serve(self.header, self.floats, self.ints, self.flags, self.cosine)
        except BaseException as exc:  # handed to the main thread by `result`
            self.error = exc
            _fail(self.header)


@njit
def _post(header, floats, ints, flags, V, F, boundary, n_patch, n_local, fresh, alike, OV, OF, k):
    """Copy a check's arrays into the buffers, its sizes into the header, then store READY."""
    nv, nf, nb, nr, na, nov, nof = V.shape[0], F.shape[0], len(boundary), len(fresh), len(alike), OV.shape[0], OF.shape[0]
    for i in range(nv):
        for c in range(3):
            floats[3 * i + c] = V[i, c]
    for i in range(nov):
        for c in range(3):
            floats[3 * (nv + i) + c] = OV[i, c]
    at = 0
    for i in range(nf):
        for c in range(3):
            ints[at] = F[i, c]
            at += 1
    for i in range(nof):
        for c in range(3):
            ints[at] = OF[i, c]
            at += 1
    for i in range(nb):
        ints[at] = boundary[i]
        at += 1
    for i in range(nr):
        ints[at] = fresh[i]
        at += 1
    for i in range(na):
        flags[i] = alike[i]
    sizes = (nv, nf, nb, nr, na, nov, nof, k, n_patch, n_local)
    for i in range(len(sizes)):
        header[_SIZES + i] = sizes[i]
    store_release(header, _STATE, READY)


@njit
def _serve(header, floats, ints, flags, cosine):
    """The thread's loop: check each cut posted that it takes (READY -> RUNNING -> DONE) until STOP."""
    while True:
        state = load_acquire(header, _STATE)
        if state == STOP:
            return
        if state != READY or not compare_exchange(header, _STATE, READY, RUNNING):
            spin_pause()
            continue
        status, fins = _check_posted(header, floats, ints, flags, cosine)
        header[_STATUS] = status
        header[_FINS] = fins
        store_release(header, _STATE, DONE)


@inner
def _check_posted(header, floats, ints, flags, cosine):
    """`_verdict_kernel` on the check posted in the mailbox: (status, fins)."""
    nv, nf, nb, nr, na, nov, nof = (header[_SIZES], header[_SIZES + 1], header[_SIZES + 2], header[_SIZES + 3],
                                    header[_SIZES + 4], header[_SIZES + 5], header[_SIZES + 6])
    k, n_patch, n_local = header[_SIZES + 7], header[_SIZES + 8], header[_SIZES + 9]
    V = floats[:3 * nv].reshape((nv, 3))
    OV = floats[3 * nv:3 * (nv + nov)].reshape((nov, 3))
    F = ints[:3 * nf].reshape((nf, 3))
    OF = ints[3 * nf:3 * (nf + nof)].reshape((nof, 3))
    at = 3 * (nf + nof)
    boundary = ints[at:at + nb]
    fresh = ints[at + nb:at + nb + nr]
    alike = flags[:na]
    return _verdict_kernel(V, F, boundary, n_patch, n_local, fresh, alike, OV, OF, k, cosine[0])


@njit
def _await(header, floats, ints, flags, cosine):
    """The posted check's (state, status, fins), IDLE after: the thread's (DONE) or its failure
    (FAILED), spinning while it runs; or, when the thread has not taken it yet, this thread's
    own (CLAIMED)."""
    while True:
        state = load_acquire(header, _STATE)
        if state == DONE or state == FAILED:
            break
        if state == READY and compare_exchange(header, _STATE, READY, CLAIMED):
            status, fins = _check_posted(header, floats, ints, flags, cosine)
            store_release(header, _STATE, IDLE)
            return CLAIMED, status, fins
        spin_pause()
    status, fins = header[_STATUS], header[_FINS]
    if state == DONE:
        store_release(header, _STATE, IDLE)
    return state, status, fins


@njit
def _stop(header):
    store_release(header, _STATE, STOP)


@njit
def _fail(header):
    store_release(header, _STATE, FAILED)


_CHECKER: list = []


def checker() -> Checker:
    """The process's checker (made on first use; its thread stops at exit)."""
    if not _CHECKER:
        _CHECKER.append(Checker())
        atexit.register(_CHECKER[0].stop)
    return _CHECKER[0]
