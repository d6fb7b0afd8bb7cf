"""Resource limits of a run: the job's triangle budget and the memory the machine has left.

A long job that outgrows the machine must stop with a message and a checkpoint, not be killed by
the kernel's out-of-memory killer hours in. The workpiece keeps its state in growable arrays that
double their capacity (millsim/milling/workpiece.py, `_Grow`), so the dangerous moment is the next
doubling: new arrays of twice the capacity are allocated while the old ones are still alive. The
guard asks whether that doubling, plus the spatial grid entries of the faces it would hold, fits
in a share of what the machine reports as available, and stops the run before it does not.
"""
from __future__ import annotations

import time

#: Estimated bytes of the workpiece's spatial grid per face (millsim/milling/facegrid.py: two int64 per
#: cell a face's box meets, and a stamp): a conservative figure for faces spanning a few cells.
GRID_BYTES_PER_FACE = 96

#: Share of the available memory the workpiece's next growth may claim; the rest is left to the
#: per-cut engine work, the final mesh copies written at the end, and the other processes.
MEMORY_SHARE = 0.5

#: Seconds between reads of /proc/meminfo (a read costs tens of microseconds; moves in air cost
#: about as much, so reading every cut would slow air-heavy programs).
MEMINFO_INTERVAL = 1.0

_GROWN_ARRAYS = ("V", "F", "alive", "lo", "hi", "refs")


def available_memory() -> int | None:
    """Bytes the kernel reports as available (MemAvailable in /proc/meminfo), or None where that
    file does not exist (not Linux), in which case no memory guard applies."""
    try:
        with open("/proc/meminfo", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def growth_bytes(workpiece) -> int:
    """Bytes the workpiece's next doubling would allocate: twice the capacity of each growable
    array, and grid entries for as many new faces as its face array can hold again."""
    arrays = sum(getattr(workpiece, name).data.nbytes for name in _GROWN_ARRAYS)
    return 2 * arrays + GRID_BYTES_PER_FACE * len(workpiece.F.data)


class Limits:
    """Checks a workpiece against `max_triangles` and the machine's memory after each cut.

    available : a function returning the available bytes or None (tests pass their own)
    """

    def __init__(self, max_triangles: int, available=available_memory):
        self.max_triangles = int(max_triangles)
        self._available = available
        self._read_at = -float("inf")
        self._bytes: int | None = None

    def problem(self, workpiece) -> str | None:
        """Why the run must stop now, or None."""
        if workpiece.n_faces > self.max_triangles:
            return (f"the workpiece has {workpiece.n_faces:,} triangles, more than "
                    f"simulation.max_triangles ({self.max_triangles:,})")
        now = time.monotonic()
        if now - self._read_at >= MEMINFO_INTERVAL:
            self._bytes = self._available()
            self._read_at = now
        if self._bytes is None:
            return None
        need = growth_bytes(workpiece)
        if need > MEMORY_SHARE * self._bytes:
            return (f"out of memory: the workpiece ({workpiece.n_faces:,} triangles) would need "
                    f"{need / 2**30:.2f} GiB more to grow, and the machine has "
                    f"{self._bytes / 2**30:.2f} GiB available (at most {MEMORY_SHARE:.0%} of it is used)")
        return None
