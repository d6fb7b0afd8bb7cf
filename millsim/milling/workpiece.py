"""The milling fast path: a workpiece that persists across cuts and is cut locally.

DESIGN.md, "The milling fast path". The workpiece is kept as growable vertex and face arrays
(millsim/milling/growable.py) with a uniform grid over face boxes that is updated, not rebuilt
(millsim/milling/facegrid.py). A cut gathers the faces whose closed boxes reach inside the
sweep's 26-DOP (its box and its support planes along the diagonals; millsim/milling/patch.py)
— an open patch that contains every face the sweep can cross, since a crossing lies in the
sweep and in the face's box — runs the Boolean stages on that patch only and tests the result
(millsim/milling/verdict.py), and writes back what changed. A move in air costs a grid lookup.
The cost of one cut depends on the faces near it, not on the size of the workpiece. The stock's
long edges are split before the first cut (millsim/milling/refine.py).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from millsim import arrays
from millsim.compile import warmup
from millsim.compile.jit import njit
from millsim.engine import classify as classify_stage
from millsim.engine import cleanup as cleanup_stage
from millsim.engine import simplify as simplify_stage
from millsim.engine.candidates import face_boxes
from millsim.engine.pipeline import boolean_faces, perturbation_centre
from millsim.errors import BooleanError
from millsim.geometry.check import _signed_volumes
from millsim.geometry.mesh import Mesh
from millsim.geometry.spatial import _face_boxes
from millsim.milling.cutter import GRID, snap_to_grid
from millsim.milling.facegrid import FaceGrid
from millsim.milling.growable import _Grow
from millsim.milling.patch import (
    _DOP_HIGH,
    _DOP_LOW,
    DOP,
    DOP_ROUNDING,
    _box_meets,
    _boxes_within,
    _escaping,
    _meeting_any,
    _merged_boxes,
    _Patch,
    _patch_rows,
    _sweep_bounds,
    _with_outside,
)
from millsim.milling.refine import LONG_EDGE_CELLS, _two_sum_error, split_long_edges
from millsim.milling.verdict import (
    _NO_FLAGS,
    _candidates_and_mask,
    _cut_options,
    _made_rows,
    _Option,
    _simplified_rows,
    _verdict,
    _verdict_arguments,
)

MILLING_GROWTH = -1
#: Sweep offsets (in grid steps of GRID mm) tried in turn when a cut's exact result cannot be
#: rounded to a valid patch with either perturbation sign; None is the sweep as given.
NUDGES = (None, (0, 0, 1), (1, 0, 0), (0, 1, 0), (0, 0, -1), (1, 1, 1))
#: When no nudge helps either, the sweep is shrunk about its centre by an exact homothety (its
#: faces stay exactly planar and convex) that moves no vertex by more than this many grid steps:
#: the cut then keeps off earlier cut surfaces that lie within rounding of its own (a repeated
#: pass along a surface earlier nudges or growth control moved by a nanometre).
SHRINK_STEPS = (8, 64)
#: The sweep's moves a cut tries in turn: the nudges, then the shrinks.
_SHIFTS = NUDGES + tuple(("shrink", k) for k in SHRINK_STEPS)
#: mm, the farthest a nudged or shrunk sweep's surface lies from the sweep (6.1e-5 mm)
MAX_NUDGE = max(float(np.sqrt(3.0)), float(max(SHRINK_STEPS))) * GRID
#: Dead rows tolerated beyond the live ones before the arrays are compacted.
COMPACT_SLACK = 1 << 16


class Workpiece:
    """A closed mesh cut by consecutive differences.

    mesh      : the stock, a closed outward-oriented Mesh; its edges longer than LONG_EDGE_CELLS
                cells are split first (`split_long_edges`, the same solid exactly), those of the
                faces that meet `reach` when it is given (the box the program's tools reach)
    cell_size : edge of the grid cells (mm), about the cutter's radius
    simplify_tolerance : how far growth control may move the surface (mm); 0 turns it off
    reach     : (lo, hi) or None
    """

    def __init__(self, mesh: Mesh, cell_size: float, simplify_tolerance: float = 0.0, reach=None):
        mesh = split_long_edges(mesh, LONG_EDGE_CELLS * float(cell_size), reach)
        self.V = _Grow(mesh.vertices.astype(np.float64))
        self.F = _Grow(mesh.faces.astype(np.int64))
        self.alive = _Grow(np.ones(len(mesh.faces), dtype=np.bool_))
        t = mesh.vertices[mesh.faces]
        self.lo = _Grow(t.min(axis=1))
        self.hi = _Grow(t.max(axis=1))
        self.origin = mesh.vertices.min(axis=0) if len(mesh.vertices) else np.zeros(3)
        self.box_lo = self.origin.copy()
        self.box_hi = mesh.vertices.max(axis=0) if len(mesh.vertices) else np.zeros(3)
        self.cell = float(cell_size)
        self.simplify_tolerance = float(simplify_tolerance)
        self.n_faces = len(mesh.faces)
        self.nudged = 0  # cuts made with the sweep moved by a few grid steps (see NUDGES)
        self.compactions = 0  # times the dead rows were dropped (_compact_if_mostly_dead)
        self.volume = mesh.volume
        self.refs = _Grow(np.bincount(mesh.faces.reshape(-1), minlength=len(mesh.vertices)).astype(np.int64))
        self.n_live_vertices = int(np.count_nonzero(self.refs.view))
        self._pending = None  # the pipelined cut whose check runs (`finish`)
        self._generation = 0  # counts undone cuts: a cut prepared before one is stale
        self.overlapped = 0  # cuts committed with their check on the worker thread (`finish`)
        self._rebuild_grid()

    # ------------------------------------------------------------------ grid
    def _rebuild_grid(self):
        """A fresh grid holding the live faces (construction, and a checkpoint's restore), and
        the scratch marks `_local_rows` uses (-1 for every vertex row)."""
        self.grid = FaceGrid(self.origin, self.box_hi, self.cell)
        self._insert(np.flatnonzero(self.alive.view))
        self.scratch = np.full(len(self.V.data), -1, dtype=np.int64)

    def _marks(self) -> np.ndarray:
        """The scratch marks `_local_rows` takes (-1 for every vertex row), grown with V."""
        if len(self.scratch) < self.V.n:
            self.scratch = np.full(len(self.V.data), -1, dtype=np.int64)
        return self.scratch

    def _insert(self, ids):
        ids = np.asarray(ids, dtype=np.int64)
        self.grid.insert(ids, self.lo.view[ids], self.hi.view[ids])

    def faces_near(self, lo, hi) -> np.ndarray:
        """Ids of the live faces whose closed boxes meet the closed box [lo, hi]."""
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        if not _box_meets(lo, hi, self.box_lo, self.box_hi):
            return np.zeros(0, dtype=np.int64)  # every face lies in the stock's box
        ids = self.grid.query(lo, hi, self.alive.data, self.lo.data, self.hi.data)
        ids.sort()
        return ids

    # ------------------------------------------------------------------ cutting
    def _signed_volume(self, faces: np.ndarray, vertices=None) -> float:
        """The signed volume under `faces`, of the workpiece's vertices or of `vertices`."""
        V = self.V.view if vertices is None else np.ascontiguousarray(vertices, dtype=np.float64)
        return _volume_of(_signed_volumes(V, np.ascontiguousarray(faces, dtype=np.int64), self.origin))

    def contains(self, p, centre, s) -> bool:
        """Is point p of the (perturbed) tool inside the workpiece? Exact ray parity along +x,
        against only the faces whose boxes meet the ray's (a face off that box cannot cross it)."""
        p = np.asarray(p, dtype=np.float64)
        if np.any(p < self.box_lo) or np.any(p > self.box_hi):
            return False  # material only shrinks: outside the stock's box is outside
        end = np.array([self.box_hi[0] + 1.0, p[1], p[2]])
        ids = self.faces_near(p, end)
        if len(ids) == 0:
            return False
        faces = self.F.view[ids]
        used, local = np.unique(faces, return_inverse=True)
        return bool(classify_stage._ray_parity(p, end, True, self.V.view[used],
                                                local.reshape(-1, 3).astype(np.int64), centre, s))

    def subtract(self, tool: Mesh) -> float:
        """Remove the closed convex solid `tool` from the workpiece; returns the volume removed."""
        if self._pending is not None:
            raise RuntimeError("a pipelined cut is pending: settle it first")
        patch = self._gather(tool)
        if patch is None:
            return self._subtract_unpatched(tool)
        failures = []
        result = None
        finned = None  # a valid patch that leaves a zero-thickness fin: taken only if nothing better
        for shift in _SHIFTS:
            # The exact result of a cut is sometimes not representable: where the sweep meets
            # earlier cut surfaces or stock edges in a degenerate way, rounding the constructed
            # points folds the patch. Either perturbation sign is a valid rule with the same
            # limit; when both fail, the sweep is moved by a few grid steps (at most
            # MAX_NUDGE mm), which breaks the coincidence, and the move is counted.
            # A shrunk tool whose face lies on the workpiece's surface from the material side
            # (a flank exactly on a stock face) leaves an infinitesimal skin there, a fin of two
            # nearly coincident faces back to back; the grown tool cuts it away. A finned result
            # is taken only when no sign and no nudge gives a clean one.
            for growth in (MILLING_GROWTH, -MILLING_GROWTH):
                try:
                    options = self._options(patch, shift, growth)
                except BooleanError as exc:
                    failures.append((shift, growth, str(exc)))
                    continue
                problem = None
                for option in options:
                    problem, fins = _verdict(patch, option, self._outside_faces(patch, option))
                    if problem is not None:
                        continue
                    if fins == 0:
                        result = option
                    elif finned is None:
                        finned = option
                    break
                if result is not None:
                    break
                failures.append((shift, growth, problem or "a zero-thickness fin"))
            if result is not None:
                break
        if result is None:
            result = finned
        if result is None:
            raise BooleanError("; ".join(
                f"with the tool {'shrunk' if g < 0 else 'grown'}{_attempt_text(d)}: {m}"
                for d, g, m in failures[:2]) + f" (and {len(failures) - 2} more attempts)")
        if result.shift is not None:
            self.nudged += 1
        removed = self._commit(patch, result.mesh)
        self._compact_if_mostly_dead()
        return removed

    def removable(self, tool: Mesh) -> float:
        """The volume of material `tool` (a closed convex solid) meets: what `subtract` would
        remove, measured without cutting (its first attempt's result; 0.0 if that attempt
        fails). No cut may be pending."""
        if self._pending is not None:
            raise RuntimeError("a pipelined cut is pending: settle it first")
        patch = self._gather(tool)
        if patch is None:
            return tool.volume if self._wholly_inside(tool) else 0.0
        try:
            result = self._options(patch, None, MILLING_GROWTH)[0].mesh
        except BooleanError:
            return 0.0
        return self._signed_volume(patch.faces) - self._signed_volume(result.faces, result.vertices)

    # ------------------------------------------------------------------ pipelined cutting
    # A cut's check (`_verdict`) takes a fifth of its time and almost always passes. The
    # pipelined cut commits the first option the check would take as soon as it is made and
    # runs the check on a second thread while the next cut is prepared; the next cut commits
    # only after the check settled, and a cut whose check fails is undone and cut again the
    # plain way. Every result is the one `subtract` gives, bit for bit.
    #
    #     prepared = wp.prepare(tool_2)   # on the workpiece as if cut 1 passes
    #     removed_1 = wp.settle()         # cut 1 confirmed (or undone and redone)
    #     result = wp.finish(prepared, tool_2)   # PENDING, or the volume removed

    def prepare(self, tool: Mesh):
        """The first attempt at cutting `tool` (its patch and first option) on the workpiece as
        it stands, or None when the cut needs `subtract`'s full path: for `finish`."""
        patch = self._gather(tool)
        if patch is None:
            return None
        try:
            options = self._options(patch, None, MILLING_GROWTH)
        except BooleanError:
            return None
        if len(options[0].mesh.faces) == 0:
            return None
        return _Prepared(tool, patch, options[0], self._generation)

    def settle(self):
        """Wait for the pending cut's check (`finish`); keep the cut when it passes as
        `subtract` would take it, else undo it and cut it again with `subtract`. Returns the
        volume the cut removed, or None when no cut is pending."""
        pending = self._pending
        if pending is None:
            return None
        self._pending = None
        try:
            status, fins = pending.check.result()
        except BaseException:
            self._undo(pending)
            raise
        if status == 0 and fins == 0:  # `_verdict_counts` passed, no fin: `subtract` takes it
            return pending.removed
        self._undo(pending)
        return self.subtract(pending.tool)

    def finish(self, prepared, tool: Mesh):
        """Cut `tool`, with no cut pending (`settle` first). When `prepared` (from `prepare`)
        still holds, its option is committed now and checked on the check thread: returns
        PENDING, and `settle` confirms it. Otherwise cuts with `subtract` and returns the
        volume removed."""
        if self._pending is not None:
            raise RuntimeError("a pipelined cut is pending: settle it first")
        if prepared is None or prepared.generation != self._generation:
            return self.subtract(tool)
        from millsim.milling.checker import checker

        check = checker()
        patch, option = prepared.patch, prepared.option
        k = len(option.mesh.faces)
        if self._compaction_due(k, k - len(patch.ids)) or check.in_flight:
            # a compaction follows this cut (renumbering is not undone), or another workpiece's
            # cut is being checked
            return self.subtract(tool)
        outside = self._outside_faces(patch, option)
        undo = (self.V.n, self.F.n, self.n_faces, self.n_live_vertices, self.volume,
                self.refs.data[patch.used].copy())
        removed = self._commit(patch, option.mesh)
        self._pending = _Pending(tool, patch, undo, removed, check)  # first: `cancel` undoes a failed hand-over
        check.submit(*_verdict_arguments(patch, option, outside))
        self.overlapped += 1
        return PENDING

    def cancel(self):
        """Undo the pending cut, if any (after its check has finished)."""
        pending = self._pending
        if pending is None:
            return
        self._pending = None
        try:
            pending.check.result()  # waits; the check's own failure does not matter here
        except Exception:
            pass
        self._undo(pending)

    def rest(self):
        """Let the check thread (millsim.milling.checker), which spins while cuts are pipelined, stop
        once no check is in flight. Simulation.run calls it at its end."""
        from millsim.milling.checker import checker

        checker().stop()

    def _undo(self, pending: "_Pending"):
        """Take back the pending cut's commit: its rows dropped, the patch's faces alive again."""
        n_v, n_f, n_faces, n_live, volume, refs = pending.undo
        patch = pending.patch
        made = np.arange(n_f, self.F.n)
        self.grid.remove(made)
        self.alive.data[made] = False
        for rows in (self.F, self.alive, self.lo, self.hi):
            rows.n = n_f
        self.V.n = self.refs.n = n_v
        self.refs.data[patch.used] = refs
        self.alive.data[patch.ids] = True
        self._insert(patch.ids)  # entries the grid dropped since (dead faces go lazily); repeats are listed once
        self.n_faces, self.n_live_vertices, self.volume = n_faces, n_live, volume
        self._generation += 1

    def _gather(self, tool: Mesh):
        """The patch a cut of `tool` works on (`_Patch`), or None when no face is near the tool."""
        support, gather_lo, gather_hi, centre = _sweep_bounds(tool.vertices, DOP, _DOP_LOW, _DOP_HIGH)
        near = self.faces_near(gather_lo, gather_hi)
        ids, context, faces, used, fa, boundary, frozen = _patch_rows(near, self.lo.data, self.hi.data, DOP,
                                                                      support + DOP_ROUNDING, self.F.data,
                                                                      self._marks())
        if len(ids) == 0:
            return None
        return _Patch(tool, ids, faces, used, self.V.view[used], fa, boundary, frozen, support, centre, context,
                      gather_lo, gather_hi)

    def _wholly_inside(self, tool: Mesh) -> bool:
        """Whether a tool that meets no face (`_gather` found none) lies inside material, not
        in air."""
        vb = tool.vertices
        return bool(self.n_faces and np.all(vb.min(axis=0) >= self.box_lo) and np.all(vb.max(axis=0) <= self.box_hi)
                    and self.contains(vb[0], perturbation_centre(vb), MILLING_GROWTH))

    def _subtract_unpatched(self, tool: Mesh) -> float:
        """A cut whose tool meets no face (no face's box reaches inside the patch's planes): in
        air, or wholly inside material."""
        vb, fb = tool.vertices, tool.faces
        if self._wholly_inside(tool):
            # the tool lies wholly inside material: it leaves a cavity
            first = self.V.extend(vb)
            self.refs.extend_with(len(vb), 0)
            self._add_faces(first + fb[:, ::-1])
            removed = tool.volume
            self.volume -= removed
            return removed
        return 0.0

    def _options(self, patch: "_Patch", shift, growth) -> list:
        """The cut patches one attempt (a sweep `shift`, a perturbation sign `growth`) offers,
        in the order they are tried (`_Option`): growth control's first, then the cleaned
        result. Raises BooleanError when the attempt fails outright."""
        va, fa = patch.va, patch.fa
        vb, fb = patch.tool.vertices, patch.tool.faces
        vt = vb if shift is None else _moved(vb, shift)
        # Shrink the tool (the general difference grows B): in milling the common coincidence is
        # a sweep touching surfaces an earlier sweep cut (repeated passes, collinear pieces,
        # shared wall planes, opposite normals), and a shrunk tool leaves those untouched.
        centre = patch.centre
        points, faces, origin = boolean_faces(va, fa, vt, fb, "difference", growth=growth,
                                              b_inside_a=lambda p: self.contains(p, centre, growth),
                                              centre=centre if shift is None else None)
        if shift is None and len(faces) and warmup.fused_ready(_cut_options):
            # the usual cut: the steps below in one kernel, unless the cleanup needs its Python path
            (stage, cleaned_faces, made, whole_b, simplified, simple_faces, fresh, alike,
             fans) = _cut_options(points, faces, origin, np.int64(len(va) + len(vt)), patch.frozen,
                                  np.float64(self.simplify_tolerance))
            if stage == 0:
                options = [_Option(Mesh(points, cleaned_faces), made, whole_b, None, shift)]
                if simplified:
                    options.insert(0, _Option(Mesh(points, simple_faces), fresh, alike, fans, shift))
                return options
        cleaned, source = cleanup_stage.cleanup_sources(Mesh(points, faces), frozen=patch.frozen,
                                                        first_new_vertex=len(va) + len(vt))
        # new to the workpiece: all but the patch's faces kept whole; the sweep's faces kept
        # whole are valid among themselves (`tool_faces`; a moved sweep is re-tested)
        if source is not None:
            made, whole_b = _made_rows(source, origin)
            tool_faces = whole_b if shift is None else None
        else:
            made, tool_faces = _new_faces(cleaned.faces, fa, len(cleaned.vertices)), None
        options = [_Option(cleaned, made, tool_faces, None, shift)]
        if self.simplify_tolerance > 0:
            simple = self._simplified(cleaned, made, patch.frozen)
            if simple is not None:  # its faces are the cleaned ones that survived, then new ones
                # (the fans growth control made, the only faces that can reach past the patch)
                fresh, alike, fans = _simplified_rows(cleanup_stage.surviving_rows(cleaned.faces, simple.faces), made,
                                                      _NO_FLAGS if tool_faces is None else tool_faces,
                                                      np.int64(len(cleaned.faces)))
                options.insert(0, _Option(simple, fresh, None if tool_faces is None else alike, fans, shift))
        return options

    def _commit(self, patch: "_Patch", mesh: Mesh) -> float:
        """Replace the patch's faces by the cut patch `mesh`; returns the volume removed."""
        points = mesh.vertices  # the cleanup may append vertex copies (pinches)
        cleaned = np.ascontiguousarray(mesh.faces, dtype=np.int64)
        k = len(cleaned)
        # room for every new row first: one kernel (`_commit_rows`) writes them in place
        spare = len(points) - len(patch.va)
        self.V._room(spare)
        self.refs._room(spare)
        for rows in (self.F, self.alive, self.lo, self.hi):
            rows._room(k)
        first = self.F.n
        n_fresh, died, born, gone, made = _commit_rows(points, cleaned, patch.used, patch.ids, self.V.data,
                                                       np.int64(self.V.n), self.refs.data, self.F.data,
                                                       np.int64(first), self.alive.data, self.lo.data, self.hi.data,
                                                       self.origin)
        self.V.n += n_fresh
        self.refs.n += n_fresh
        for rows in (self.F, self.alive, self.lo, self.hi):
            rows.n += k
        self.n_live_vertices += born - died
        self.grid.remove(patch.ids)
        self.n_faces += k - len(patch.ids)
        if k:
            self.grid.insert(np.arange(first, first + k), self.lo.data[first:first + k], self.hi.data[first:first + k])
        removed = _volume_of(gone) - _volume_of(made)  # under the patch's faces, under the new ones
        self.volume -= removed
        return removed

    def _outside_faces(self, patch: "_Patch", option: "_Option"):
        """The faces outside the patch that growth control's fans (`option.fans`) may cross,
        with the fans, as `_outside_problem`'s arguments, or None when no fan reaches past the box the patch was gathered with.

        A removal re-triangulates a fan within the tolerance, and a fan may reach beyond that
        box (a big face), where faces not in the patch may lie within the tolerance of it."""
        mesh, fresh = option.mesh, option.fans
        if fresh is None or len(fresh) == 0:
            return None
        faces = mesh.faces
        # a face whose box lies inside the patch's planes can only touch faces whose boxes reach
        # inside them: patch faces
        fresh, t_lo, t_hi = _escaping(mesh.vertices, faces, np.ascontiguousarray(fresh, dtype=np.int64), DOP,
                                      patch.support - DOP_ROUNDING)
        if len(fresh) == 0:
            return None
        # the faces outside the patch whose boxes meet an escaping fan's: among those gathered
        # around the patch when the fans stay in their box, else from one grid walk for all the
        # fans (their common box would hold many faces none of them is near)
        if _boxes_within(t_lo, t_hi, patch.gather_lo, patch.gather_hi):
            outside = _meeting_any(patch.context, self.lo.data, self.hi.data, t_lo, t_hi)
        else:
            # (fans of one big face have nearly one box: walked once, as their union; the
            # faces the union holds beyond the fans' boxes meet no fan and make no pair)
            m_lo, m_hi = _merged_boxes(t_lo, t_hi, self.cell)
            outside = self.grid.query_many(m_lo, m_hi, self.alive.data, self.lo.data, self.hi.data, patch.ids)
        if len(outside) == 0:
            return None
        # the outside faces' corners are appended as vertices of their own: the exact test
        # takes corners at one position as shared, so contact along the patch boundary is fine
        V, F = _with_outside(mesh.vertices, np.ascontiguousarray(faces, dtype=np.int64), fresh, self.V.data, self.F.data,
                             outside, self._marks())
        return V, F, len(fresh)

    def _simplified(self, mesh: Mesh, fresh: np.ndarray, frozen: np.ndarray):
        """The cut patch with growth control applied to the vertices of the faces the cut made
        (simplify.py), or None when nothing could be removed."""
        faces = mesh.faces
        if len(fresh) == 0:
            return None
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        candidates, mask = _candidates_and_mask(faces, np.ascontiguousarray(fresh, dtype=np.int64), frozen,
                                                np.int64(len(mesh.vertices)))
        simple = simplify_stage.simplify_fast(mesh.vertices, faces, candidates, self.simplify_tolerance, mask)
        return None if len(simple) == len(faces) else Mesh(mesh.vertices, simple)

    def _add_faces(self, faces):
        if len(faces) == 0:
            return
        self.n_live_vertices += _count_references(self.refs.data, np.ascontiguousarray(faces).reshape(-1), 1)
        first = self.F.extend(faces)
        ids = np.arange(first, first + len(faces))
        self.alive.extend_with(len(faces), True)
        lo, hi = face_boxes(self.V.view, faces)
        self.lo.extend(lo)
        self.hi.extend(hi)
        self.n_faces += len(faces)
        self._insert(ids)

    def _compaction_due(self, rows: int = 0, faces: int = 0) -> bool:
        """Do the face rows outnumber twice the live faces by more than COMPACT_SLACK (with
        `rows` more rows and `faces` more live faces: after a commit still to come)?"""
        return self.F.n + rows > 2 * (self.n_faces + faces) + COMPACT_SLACK

    def _compact_if_mostly_dead(self):
        """Drop the rows of dead faces and unreferenced vertices once they outnumber the live
        ones (by COMPACT_SLACK rows at least), renumbering both in order, and rebuild the grid:
        a long program kills and makes faces at every cut, and without this the arrays (and the
        memory) grow with every face ever made instead of with the workpiece. The cost is
        amortized: a compaction follows as many new faces as the workpiece has. The renumbering
        keeps the order of the ids, so every later cut sees its patch in the same order and
        makes the same result; the moment depends only on row counts, which a checkpoint
        restores, so a resumed run compacts at the same cuts."""
        if not self._compaction_due():
            return
        live_faces = np.flatnonzero(self.alive.view)
        live_vertices = np.flatnonzero(self.refs.view)
        renumber = np.full(self.V.n, -1, dtype=np.int64)
        renumber[live_vertices] = np.arange(len(live_vertices))
        self.V = _Grow(self.V.view[live_vertices])
        self.refs = _Grow(self.refs.view[live_vertices])
        self.F = _Grow(renumber[self.F.view[live_faces]])
        self.lo = _Grow(self.lo.view[live_faces])
        self.hi = _Grow(self.hi.view[live_faces])
        self.alive = _Grow(np.ones(len(live_faces), dtype=np.bool_))
        self.compactions += 1
        self._rebuild_grid()

    # ------------------------------------------------------------------ views
    @property
    def n_vertices(self) -> int:
        return self.n_live_vertices

    def mesh(self) -> Mesh:
        return Mesh(self.V.view.copy(), self.F.view[self.alive.view].copy()).compact()


#: `Workpiece.finish`'s answer for a cut committed with its check still running.
PENDING = object()


@dataclasses.dataclass(frozen=True)
class _Prepared:
    """`Workpiece.prepare`'s first attempt at a cut: the patch, the option the check would take
    first, and the workpiece's `_generation` it was made in."""

    tool: Mesh
    patch: "_Patch"
    option: "_Option"
    generation: int


@dataclasses.dataclass(frozen=True)
class _Pending:
    """A cut committed before its check finished (`Workpiece.finish`): what `_undo` restores
    (vertex and face row counts, face count, live vertices, volume, the patch vertices'
    references), the volume it removed and the checker its check is in (millsim.milling.checker)."""

    tool: Mesh
    patch: "_Patch"
    undo: tuple
    removed: float
    check: object


def _moved(vertices: np.ndarray, how) -> np.ndarray:
    """The sweep's vertices translated by `how` grid steps, or for ("shrink", k) scaled about
    its grid-snapped vertex centroid c by 1 - 2**-j, the smallest such factor that moves no
    vertex by more than k grid steps. With every coordinate on the grid the scaled points
    c + (v - c) - (v - c) * 2**-j are exact in float64 whenever their bits fit, which keeps the
    sweep an exact homothetic copy (checked with an exact two-sum; a sweep too far from the
    origin for it is shrunk all the same, only not exactly)."""
    if how[0] != "shrink":
        return vertices + np.asarray(how, dtype=np.float64) * GRID
    centre = snap_to_grid(vertices.mean(axis=0))
    rel = vertices - centre
    reach = float(np.abs(rel).max())
    j = max(1, int(np.ceil(np.log2(max(reach, GRID) / (how[1] * GRID)))))
    step = -np.ldexp(rel, -j)  # exact: a power-of-two scaling
    scaled = rel + step
    out = centre + scaled
    if np.any(_two_sum_error(rel, step, scaled) != 0) or np.any(_two_sum_error(centre, scaled, out) != 0):
        out = centre + rel * (1.0 - 2.0 ** -j)
    return out


def _attempt_text(how) -> str:
    if how is None:
        return ""
    if how[0] == "shrink":
        return f" and shrunk by up to {how[1]} grid steps"
    return f" and moved by {how} grid steps"


def _volume_of(six_times) -> float:
    """The signed volume under faces from their `_signed_volumes` (six times each tetrahedron's)."""
    return float(six_times.sum() / 6.0)


@njit
def _commit_rows(points, cleaned, used, killed, V, n_v, refs, F, n_f, alive, lo, hi, origin):
    """`Workpiece._commit`'s array work in one pass, into the arrays' spare rows (room made
    first): the cut patch's vertices beyond the patch's own (points[len(used):], those its faces
    use, ascending) appended to V from row n_v with zero references; the faces `killed` dead,
    their corners' references dropped; the cut patch's faces (`cleaned`, local ids: the patch's
    vertices are `used`) appended to F from row n_f, alive, with their boxes and references.
    Returns (vertices appended, vertices that died, vertices that came alive, six times the
    signed volume about `origin` under each killed face, the same under each new face): the
    killed faces' references are dropped before the new faces' are added, so a vertex both use
    is counted once in each."""
    gone = _signed_volumes(V, F[killed], origin)
    na = len(used)
    n = points.shape[0]
    global_id = np.full(n, -1, dtype=np.int64)
    for i in range(na):
        global_id[i] = used[i]
    for r in range(cleaned.shape[0]):
        for c in range(3):
            v = cleaned[r, c]
            if v >= na:
                global_id[v] = -2  # a fresh vertex in use
    n_fresh = 0
    for v in range(na, n):
        if global_id[v] == -2:
            row = n_v + n_fresh
            for k in range(3):
                V[row, k] = points[v, k]
            refs[row] = 0
            global_id[v] = row
            n_fresh += 1
    died = 0
    for r in range(len(killed)):
        f = killed[r]
        alive[f] = False
        for c in range(3):
            v = F[f, c]
            refs[v] -= 1
            if refs[v] == 0:
                died += 1
    born = 0
    for r in range(cleaned.shape[0]):
        row = n_f + r
        for c in range(3):
            v = global_id[cleaned[r, c]]
            F[row, c] = v
            if refs[v] == 0:
                born += 1
            refs[v] += 1
        alive[row] = True
    end = n_f + cleaned.shape[0]
    _face_boxes(V, F[n_f:end], lo[n_f:end], hi[n_f:end])
    return n_fresh, died, born, gone, _signed_volumes(V, F[n_f:end], origin)


@njit
def _count_references(refs, corners, delta):
    """Add delta (+1 or -1) to the reference count of every corner; returns how many vertices
    came alive (delta +1: their count left 0) or died (delta -1: it reached 0)."""
    changed = 0
    for i in range(len(corners)):
        v = corners[i]
        if delta > 0 and refs[v] == 0:
            changed += 1
        refs[v] += delta
        if delta < 0 and refs[v] == 0:
            changed += 1
    return changed


def _new_faces(faces: np.ndarray, old_faces: np.ndarray, n: int) -> np.ndarray:
    """Ids of the faces (corner ids below n) that are not among old_faces, in any rotation."""
    return np.flatnonzero(~arrays.member(_face_keys(faces, n), _face_keys(old_faces, n)))


def _face_keys(faces: np.ndarray, n: int) -> np.ndarray:
    """One int64 per face, the same for the three rotations of its corner order."""
    if len(faces) == 0:
        return np.zeros(0, dtype=np.int64)
    r = np.argmin(faces, axis=1)
    rows = np.arange(len(faces))
    a = faces[rows, r]
    b = faces[rows, (r + 1) % 3]
    c = faces[rows, (r + 2) % 3]
    return (a * np.int64(n) + b) * np.int64(n) + c

