"""Checkpoints of a running simulation: the workpiece and the progress, written atomically and
read back exactly, so that a resumed run ends bit for bit where an uninterrupted one would.

A checkpoint is one uncompressed `.npz` file (`FILE_NAME` in the output folder) holding

- the workpiece's growable arrays (vertices, faces, alive flags, face boxes, vertex reference
  counts) with their full length, so that face and vertex ids stay what they were and every later
  cut, whose patch is gathered and ordered by those ids, does exactly what it would have done. Only
  the rows of live faces and of referenced vertices are stored (bit masks say which): the arrays
  are never compacted, so most of their rows are dead after a few hundred cuts, and no cut reads a
  dead row again (patches, point queries and the final mesh see live faces only, and a vertex no
  live face references is never referenced again). Dead rows come back as zeros;
- its vectors and scalars (origin, stock box, grid cell, counts, volume), and the run's progress
  (the `Summary` so far and the tools used), in JSON: Python writes floats as `repr`, which reads
  back to the same float64;
- `extra`, what the caller needs to carry on (the CLI: its stats rows and frame list);
- a fingerprint, per part, of everything that decides the result (program, stock, tools and
  their meshes, machine, simulation geometry options), so that resuming a changed job is refused
  with the parts that changed. Run-length options (max_cuts, max_triangles, checkpoint_every,
  checkpoint_min_seconds, strict, output) may change between the run and its resumption.

The spatial grid (with its set of large faces) is not stored: it is rebuilt from the live faces
(`Workpiece._rebuild_grid`), which gives the same cells holding the same face ids (in another
order within a cell, which no result depends on: queries are sorted). Nor are the scratch marks
that gather a patch's vertices (all -1 between cuts), made again there.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import threading
import zipfile

import numpy as np

from millsim.errors import CheckpointError
from millsim.version import __version__

__all__ = ["FILE_NAME", "Checkpoint", "Writer", "save", "load", "restore", "fingerprint"]

FILE_NAME = "checkpoint.npz"
FORMAT = 1

#: The workpiece's state, by kind: growable arrays (millsim.milling.workpiece._Grow, stored as their
#: live rows: faces by `alive`, vertices by `refs`) and the index rebuilt from the live faces.
#: Other growable arrays are stored whole. Every other attribute must be
#: a numpy array (stored as is) or a bool / int / float scalar (stored with its type): `save`
#: refuses anything else, since state it cannot store would be lost silently and the resumed run
#: would differ.
_GROWN = ("V", "F", "alive", "lo", "hi", "refs")
_FACE_ROWS = ("F", "lo", "hi")
_VERTEX_ROWS = ("V", "refs")
_REBUILT = ("grid", "scratch")
#: Attributes that hold a pipelined cut between `Workpiece.finish` and `settle`: empty (None)
#: whenever a record is out, which is when checkpoints are written; a pending cut is refused.
_BETWEEN_CUTS = ("_pending",)
_SCALAR_TYPES = {"bool": bool, "int": int, "float": float}


@dataclasses.dataclass
class Checkpoint:
    """A checkpoint read back (`load`); `restore` puts it into a fresh Simulation of the same job.

    summary : millsim.milling.simulation.Summary, the run up to and including cut `summary.cuts`
    extra   : the caller's JSON data, as given to `save`
    """

    path: str
    summary: object
    tools_used: list
    extra: dict
    arrays: dict
    scalars: dict

    @property
    def cuts(self) -> int:
        return int(self.summary.cuts)


def _digest(*chunks: bytes) -> str:
    h = hashlib.sha256()
    for chunk in chunks:
        h.update(len(chunk).to_bytes(8, "little"))
        h.update(chunk)
    return h.hexdigest()


def _file_bytes(path: str) -> bytes:
    with open(path, "rb") as handle:
        return handle.read()


def fingerprint(job) -> dict[str, str]:
    """{part: sha256 hex} of what decides a run's result, part by part (see the module docstring)."""
    stock = job.stock
    tool_chunks = []
    for number in sorted(job.tools):
        mesh = job.tools[number].mesh()
        tool_chunks += [repr((number, dataclasses.asdict(job.tools[number]))).encode(),
                        np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes(),
                        np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes()]
    return {
        "millsim": _digest(__version__.encode()),
        "program": _digest(_file_bytes(job.toolpath)),
        "stock": _digest(_file_bytes(stock.mesh)) if stock.mesh is not None
        else _digest(repr((stock.box_min, stock.box_max)).encode()),
        "tools": _digest(*tool_chunks),
        "machine": _digest(repr(job.machine).encode()),
        "simulation": _digest(repr(job.simulation.simplify_tolerance).encode()),
    }


def _scalar_type(value) -> str | None:
    """'bool', 'int' or 'float' for a Python or numpy scalar of that kind, else None."""
    if isinstance(value, (bool, np.bool_)):
        return "bool"
    if isinstance(value, (int, np.integer)):
        return "int"
    if isinstance(value, (float, np.floating)):
        return "float"
    return None


def _split_state(workpiece) -> tuple[dict, dict]:
    """The workpiece's attributes other than _GROWN and _REBUILT: ({name: array}, {name: [type, value]});
    the arrays include other growable arrays' live slices (restored as growable arrays)."""
    from millsim.milling.growable import _Grow

    arrays, scalars, unknown = {}, {}, []
    for name, value in vars(workpiece).items():
        if name in _GROWN or name in _REBUILT:
            continue
        if name in _BETWEEN_CUTS:
            if value is not None:
                raise RuntimeError("a checkpoint was asked for while a pipelined cut is pending")
            continue
        if isinstance(value, _Grow):
            arrays[name] = value.view
        elif isinstance(value, np.ndarray):
            arrays[name] = value
        elif _scalar_type(value) is not None:
            kind = _scalar_type(value)
            scalars[name] = [kind, _SCALAR_TYPES[kind](value)]
        else:
            unknown.append(f"{name} ({type(value).__name__})")
    if unknown:
        raise RuntimeError(f"the workpiece has state millsim/job/checkpoint.py cannot store "
                           f"({', '.join(unknown)}); a resumed run would differ")
    return arrays, scalars


def save(folder: str, sim, summary, extra: dict) -> str:
    """Write the checkpoint of `sim` after cut `summary.cuts` into `folder`; return its path.

    Written to a temporary name, flushed to disk and renamed into place, so a kill at any moment
    leaves either the previous checkpoint or this one, never a torn file.
    """
    return _write(folder, *_snapshot(sim, summary, extra, fingerprint(sim.job)))


class Writer:
    """Writes checkpoints as `save` does, on a thread of its own: the caller's thread only takes
    the snapshot (the live rows and state copied, the progress as JSON), then cuts on while the
    file is written and flushed to disk. One write is in flight at a time; a later `save` waits
    for it first. On bear.nc (30 checkpoints, the last 20 MB) writing them in line took 1.3 s of
    a 27 s run.

    `wait` joins the write in flight and raises its error, if any; `last` is (path, cut) of the
    newest checkpoint written. Call `wait` before anything that must follow the file (an exit, a
    message naming it, its removal). One writer serves the checkpoints of one simulation."""

    def __init__(self):
        self.last: tuple[str, int] | None = None
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._fingerprint: dict | None = None  # the job's, made once

    def save(self, folder: str, sim, summary, extra: dict, wait: bool = False) -> None:
        """The checkpoint of `sim` after cut `summary.cuts`, written in the background (or before
        returning, with wait=True). `extra` is serialised as it is now."""
        if self._fingerprint is None:
            self._fingerprint = fingerprint(sim.job)
        arrays, meta = _snapshot(sim, summary, extra, self._fingerprint)
        self.wait()
        cut = int(summary.cuts)

        def write():
            try:
                self.last = (_write(folder, arrays, meta), cut)
            except BaseException as exc:  # handed to the caller by `wait`
                self._error = exc

        self._thread = threading.Thread(target=write, name="millsim-checkpoint")
        self._thread.start()
        if wait:
            self.wait()

    def wait(self) -> None:
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        error, self._error = self._error, None
        if error is not None:
            raise error


def _snapshot(sim, summary, extra: dict, prints: dict) -> tuple[dict, bytes]:
    """The arrays (copies: no later cut changes them) and the JSON meta data of a checkpoint of
    `sim` now."""
    wp = sim.workpiece
    vectors, scalars = _split_state(wp)
    meta = {
        "format": FORMAT,
        "fingerprint": prints,
        "summary": dataclasses.asdict(summary),
        "tools_used": sorted(int(t) for t in sim.tool_meshes),
        "workpiece": scalars,
        "extra": extra,
    }
    arrays = _live_rows(wp)  # copies
    arrays.update({f"array_{name}": value.copy() for name, value in vectors.items()})
    return arrays, json.dumps(meta).encode("utf-8")


def _write(folder: str, arrays: dict, meta: bytes) -> str:
    arrays = {**arrays, "meta": np.frombuffer(meta, dtype=np.uint8)}
    path = os.path.join(folder, FILE_NAME)
    tmp = os.path.join(folder, f".{FILE_NAME}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as handle:
            np.savez(handle, **arrays)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except OSError as exc:  # named by the checkpoint, not by its temporary name
        raise OSError(exc.errno, exc.strerror, path) from None
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    _sync_folder(folder)
    return path


def _sync_folder(folder: str) -> None:
    """Make the rename durable (a power cut after it must not bring the old file back)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # folders cannot be opened on some platforms; the rename stands regardless
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _live_rows(wp) -> dict[str, np.ndarray]:
    """The growable arrays as their live rows and two bit masks (see the module docstring)."""
    alive = wp.alive.view
    referenced = wp.refs.view != 0
    if len(wp.V.view) != len(referenced) or any(len(getattr(wp, n).view) != len(alive) for n in _FACE_ROWS):
        raise RuntimeError("the workpiece's vertex or face arrays differ in length")
    arrays = {"live_faces": np.packbits(alive), "live_vertices": np.packbits(referenced),
              "rows": np.array([len(alive), len(referenced)], dtype=np.int64)}
    arrays.update({f"grown_{name}": getattr(wp, name).view[alive] for name in _FACE_ROWS})
    arrays.update({f"grown_{name}": getattr(wp, name).view[referenced] for name in _VERTEX_ROWS})
    return arrays


def _full_rows(arrays) -> dict[str, np.ndarray]:
    """Inverse of _live_rows: full-length arrays, dead rows zero."""
    n_faces, n_vertices = (int(n) for n in arrays["rows"])
    alive = np.unpackbits(arrays["live_faces"], count=n_faces).astype(np.bool_)
    referenced = np.unpackbits(arrays["live_vertices"], count=n_vertices).astype(np.bool_)
    full = {"alive": alive}
    for names, mask in ((_FACE_ROWS, alive), (_VERTEX_ROWS, referenced)):
        for name in names:
            live = arrays[f"grown_{name}"]
            rows = np.zeros((len(mask),) + live.shape[1:], dtype=live.dtype)
            rows[mask] = live
            full[name] = rows
    return full


def load(folder: str, job) -> Checkpoint:
    """Read the checkpoint in `folder` and check it was written for `job`.

    Raises CheckpointError (missing, unreadable, another format, or a job that changed).
    """
    from millsim.job.config import display_path
    from millsim.milling.simulation import Summary

    path = os.path.join(folder, FILE_NAME)
    shown = display_path(path)
    if not os.path.exists(path):
        raise CheckpointError(f"{shown}: no checkpoint to resume from (run without --resume)")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files if name != "meta"}
            meta = json.loads(data["meta"].tobytes().decode("utf-8"))
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{shown}: cannot read the checkpoint ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise CheckpointError(f"{shown}: checkpoint format {found!r}, this millsim reads format "
                              f"{FORMAT}; run without --resume to start again")
    try:
        stored = meta["fingerprint"]
        fields = dict(meta["summary"])
        fields["warnings"] = [(int(line), str(message)) for line, message in fields["warnings"]]
        summary = Summary(**fields)
        checkpoint = Checkpoint(path=path, summary=summary, tools_used=[int(t) for t in meta["tools_used"]],
                                extra=meta["extra"], arrays=arrays, scalars=meta["workpiece"])
    except (KeyError, TypeError, ValueError) as exc:  # written by a millsim of another shape
        raise CheckpointError(f"{shown}: not a checkpoint this millsim can resume ({type(exc).__name__}: "
                              f"{exc}); run without --resume to start again") from None
    changed = [part for part, digest in fingerprint(job).items() if stored.get(part) != digest]
    if changed:
        raise CheckpointError(f"{shown}: the job changed since this checkpoint was written "
                              f"({', '.join(changed)}); run without --resume to start again")
    return checkpoint


def restore(sim, checkpoint: Checkpoint) -> None:
    """Put the checkpoint's workpiece and tools into `sim`, a fresh Simulation of the same job;
    then `sim.run(on_cut, resume=checkpoint.summary)` carries on after cut `checkpoint.cuts`."""
    from millsim.job.config import display_path
    from millsim.milling.growable import _Grow

    wp = sim.workpiece
    vectors, scalars = _split_state(wp)
    stored_arrays = {key[len("array_"):] for key in checkpoint.arrays if key.startswith("array_")}
    if set(vectors) != stored_arrays or set(scalars) != set(checkpoint.scalars):
        raise CheckpointError(f"{display_path(checkpoint.path)}: written by a millsim whose workpiece "
                              "holds other state; run without --resume to start again")
    for name, rows in _full_rows(checkpoint.arrays).items():
        setattr(wp, name, _Grow(rows))
    for name, value in vectors.items():
        stored = checkpoint.arrays[f"array_{name}"]
        setattr(wp, name, _Grow(stored) if isinstance(getattr(wp, name), _Grow) else stored.copy())
    for name, (kind, value) in checkpoint.scalars.items():
        setattr(wp, name, _SCALAR_TYPES[kind](value))
    wp._rebuild_grid()
    for tool in checkpoint.tools_used:
        sim.tool_plan(tool)
