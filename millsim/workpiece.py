"""The milling fast path: a workpiece that persists across cuts and is cut locally.

DESIGN.md, "The milling fast path". The workpiece is kept as growable vertex and face arrays with
a uniform grid over face boxes that is updated, not rebuilt (millsim/facegrid.py). A cut gathers the faces whose
closed boxes reach inside the sweep's 26-DOP (its box and its support planes along the diagonals)
— an open patch that contains every face the sweep can cross, since a crossing lies in the
sweep and in the face's box — runs the Boolean stages on that patch only, and writes back what
changed. A move in air costs a grid lookup. The cost of one cut depends on
the faces near it, not on the size of the workpiece.
"""
from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from millsim import arrays, warmup
from millsim.boolean import classify as classify_stage
from millsim.boolean import cleanup as cleanup_stage
from millsim.boolean import simplify as simplify_stage
from millsim.boolean.candidates import face_boxes
from millsim.boolean.cleanup import cleanup_room, cleanup_with_room, frozen_mask_of, slack_kernel, surviving_rows
from millsim.boolean.cleanup_kernels import CLEANED, NOTHING_TO_DO
from millsim.boolean.engine import MADE, WHOLE_A, WHOLE_B, boolean_faces, perturbation_centre
from millsim.boolean.topology import outgoing_half_edges
from millsim.cutter import GRID, snap_to_grid
from millsim.errors import BooleanError
from millsim.facegrid import FaceGrid
from millsim.geometry.check import _signed_volumes, new_face_counts, new_face_problems
from millsim.geometry.mesh import Mesh
from millsim.geometry.spatial import _face_boxes, stable_order
from millsim.jit import inner, leaf, njit


MILLING_GROWTH = -1
#: The directions of the 26-DOP a cut's patch is gathered with: every sum of the axes times -1, 0
#: or 1 but zero. The sweep lies within its support plane along each, and a face whose box lies
#: beyond one of those planes cannot meet it: the patch is the faces whose boxes meet the sweep's
#: box and reach inside every plane (about three quarters of those the box alone gives: a ball
#: end's sweep is round where its box has corners). The cleanup and growth control keep the
#: patch's open boundary fixed and the faces they make are checked against the workpiece outside
#: the patch, so the patch needs no margin beyond the sweep.
DOP = np.array([d for d in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(d)])
#: The rows of DOP along -x, -y, -z and +x, +y, +z: its planes there are the sweep's box.
_DOP_LOW = np.array([int(np.flatnonzero((DOP == -np.eye(3)[k]).all(axis=1))[0]) for k in range(3)])
_DOP_HIGH = np.array([int(np.flatnonzero((DOP == np.eye(3)[k]).all(axis=1))[0]) for k in range(3)])
#: mm: how far the patch's planes lie beyond the sweep's, for a nudged sweep (NUDGES: one grid
#: step along each axis at most, so 3 steps along a diagonal); and DOP_ROUNDING beyond that for
#: the rounding of the floating-point plane tests (sums of three coordinates).
PATCH_REACH = 3 * GRID
DOP_ROUNDING = 1e-9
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
FIN_COSINE = 1.0 - 1e-12  # back-to-back faces: dihedral angle below about 1.4e-6 rad
#: mm, the farthest a nudged or shrunk sweep's surface lies from the sweep (6.1e-5 mm)
MAX_NUDGE = max(float(np.sqrt(3.0)), float(max(SHRINK_STEPS))) * GRID
#: Dead rows tolerated beyond the live ones before the arrays are compacted.
COMPACT_SLACK = 1 << 16
#: The stock's edges longer than this many grid cells are split before the first cut
#: (`split_long_edges`): a box stock's faces span the workpiece, and the cuts then split them
#: into slivers as long, each in every patch along it and meeting every face around it by box.
LONG_EDGE_CELLS = 4.0


class _Grow:
    """A growable array with amortised O(1) append."""

    def __init__(self, data: np.ndarray):
        self.n = len(data)
        self.data = np.empty((max(16, 2 * len(data)),) + data.shape[1:], dtype=data.dtype)
        self.data[:self.n] = data

    def extend(self, rows) -> int:
        """Append rows; returns the index of the first."""
        k = len(rows)
        self._room(k)
        self.data[self.n:self.n + k] = rows
        self.n += k
        return self.n - k

    def extend_with(self, k: int, value) -> None:
        """Append k rows equal to `value`."""
        self._room(k)
        self.data[self.n:self.n + k] = value
        self.n += k

    def _room(self, k: int) -> None:
        """Grow the storage (doubling) so that k more rows fit."""
        if self.n + k > len(self.data):
            grown = np.empty((max(2 * len(self.data), self.n + k),) + self.data.shape[1:], dtype=self.data.dtype)
            grown[:self.n] = self.data[:self.n]
            self.data = grown

    @property
    def view(self) -> np.ndarray:
        return self.data[:self.n]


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
        from millsim.checker import checker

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
        """Let the check thread (millsim.checker), which spins while cuts are pipelined, stop
        once no check is in flight. Simulation.run calls it at its end."""
        from millsim.checker import checker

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


def split_long_edges(mesh: Mesh, length: float, region=None) -> Mesh:
    """`mesh` with its edges longer than `length` bisected until none is (Rivara's longest-edge
    bisection: an edge is split only when it is a longest edge of both its faces, the faces
    along the path of longer neighbours first, which keeps the triangles' shapes bounded). Each
    split puts the edge's midpoint in both faces on it. The midpoint of two float64 points is
    exact when their sum is (grid-snapped coordinates: the stock's), so each face's halves
    cover it exactly, in its plane, and the solid is the same; an edge whose midpoint is not
    exact is kept whole. region: (lo, hi) or None; given, only the faces whose boxes meet it
    are split for their own edges, and a face beyond it is split only where a neighbour inside
    needs it (not along its own longest edge first): the faces no tool reaches stay large. Returns `mesh` itself when no edge is longer."""
    V, F = mesh.vertices, mesh.faces
    if len(F) == 0:
        return mesh
    t = V[F]
    inside = np.ones(len(F), dtype=bool)
    if region is not None:
        lo, hi = (np.asarray(x, dtype=np.float64) for x in region)
        inside = np.all(t.max(axis=1) >= lo, axis=1) & np.all(t.min(axis=1) <= hi, axis=1)
    if not np.any(np.sum((t - np.roll(t, -1, axis=1)) ** 2, axis=2)[inside] > length * length):
        return mesh
    points = [tuple(p) for p in V.tolist()]
    faces = [list(f) for f in F.tolist()]
    on_edge: dict = {}  # undirected edge -> the faces on it
    for f, (a, b, c) in enumerate(faces):
        for u, v in ((a, b), (b, c), (c, a)):
            on_edge.setdefault((min(u, v), max(u, v)), set()).add(f)

    def squared(edge):
        return sum((x - y) ** 2 for x, y in zip(points[edge[0]], points[edge[1]]))

    def longest(f):
        """(a longest edge of face f, its squared length); the lowest key among equals."""
        c = faces[f]
        edges = sorted((min(c[k], c[(k + 1) % 3]), max(c[k], c[(k + 1) % 3])) for k in range(3))
        return max(((e, squared(e)) for e in edges), key=lambda x: x[1])

    def split(edge, middle):
        u, v = edge
        m = len(points)
        points.append(middle)
        made = []
        for g in sorted(on_edge.pop(edge)):
            k = next(i for i in range(3) if {faces[g][i], faces[g][(i + 1) % 3]} == {u, v})
            p, q, r = faces[g][k], faces[g][(k + 1) % 3], faces[g][(k + 2) % 3]
            # g = p q r with the split edge p -> q: p m r stays g, m q r is new
            h = len(faces)
            faces[g] = [p, m, r]
            faces.append([m, q, r])
            on_edge[(min(q, r), max(q, r))].discard(g)
            on_edge[(min(q, r), max(q, r))].add(h)
            on_edge.setdefault((min(p, m), max(p, m)), set()).add(g)
            on_edge.setdefault((min(m, q), max(m, q)), set()).add(h)
            on_edge.setdefault((min(m, r), max(m, r)), set()).update((g, h))
            made.extend((g, h))
        return made

    def meets(f):
        """Does face f's box meet the region (always, without one)?"""
        return region is None or all(min(points[v][k] for v in faces[f]) <= hi[k]
                                     and max(points[v][k] for v in faces[f]) >= lo[k] for k in range(3))

    kept = set()  # edges whose midpoint is not exact
    pending = np.flatnonzero(inside).tolist()
    while pending:
        path = [pending.pop()]
        while path:
            f = path[-1]
            edge, d = longest(f)
            if d <= length * length or edge in kept:
                path.pop()
                continue
            # the longest-edge propagation path: a neighbour with a longer edge goes first
            # (a neighbour no tool reaches is split wherever its region neighbour needs it)
            longer = [g for g in on_edge[edge] if g != f and longest(g)[1] > d and meets(g)]
            if longer:
                if longest(longer[0])[0] in kept:  # that neighbour cannot be split first
                    kept.add(edge)
                    path.pop()
                else:
                    path.append(longer[0])
                continue
            middle = _exact_midpoint(points[edge[0]], points[edge[1]])
            if middle is None:
                kept.add(edge)
                path.pop()
                continue
            pending.extend(g for g in split(edge, middle) if meets(g))
    return Mesh(np.array(points, dtype=np.float64), np.array(faces, dtype=np.int64))


def _exact_midpoint(a, b):
    """(a + b) / 2 as a tuple when it is exact in float64 for every coordinate, else None."""
    out = []
    for x, y in zip(a, b):
        total = x + y
        if not np.isfinite(total) or _two_sum_error(x, y, total) != 0.0:
            return None
        half = total / 2.0
        if half + half != total or (total != 0.0 and half == 0.0):
            return None
        out.append(half)
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class _Patch:
    """The part of the workpiece a cut works on: the live faces `ids` whose boxes reach inside
    the planes x . DOP[k] <= support[k] (the sweep's 26-DOP, PATCH_REACH beyond it), as rows
    `faces` of workpiece vertex ids `used`, and locally (`va` the vertices, `fa` the faces);
    `boundary` and `frozen` its open edges and their vertices (`_patch_boundary`); `centre` the
    tool's perturbation centre; `context` the live faces whose boxes meet the DOP's box
    [gather_lo, gather_hi] and are not in the patch, ascending: growth control's fans that stay in
    that box are checked against those without another grid walk. (A margin around the box
    gathered no fan in bear.nc's cuts: their fans reach up to dozens of cells past the sweep
    along the patch's long faces, and the margin doubled the faces the gathering walk met.)"""

    tool: Mesh
    ids: np.ndarray
    faces: np.ndarray
    used: np.ndarray
    va: np.ndarray
    fa: np.ndarray
    boundary: np.ndarray
    frozen: np.ndarray
    support: np.ndarray
    centre: np.ndarray
    context: np.ndarray
    gather_lo: np.ndarray
    gather_hi: np.ndarray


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
    references), the volume it removed and the checker its check is in (millsim.checker)."""

    tool: Mesh
    patch: "_Patch"
    undo: tuple
    removed: float
    check: object


@dataclasses.dataclass(frozen=True)
class _Option:
    """A cut patch on offer: `mesh` in the patch's local ids, `fresh` the faces new to the
    workpiece, `alike` those valid among themselves (the sweep's faces kept whole) or None,
    `fans` the faces growth control made or None, `shift` the sweep's move (NUDGES)."""

    mesh: Mesh
    fresh: np.ndarray
    alike: np.ndarray | None
    fans: np.ndarray | None
    shift: object


_NO_POINTS = np.zeros((0, 3))
_NO_FACES = np.zeros((0, 3), dtype=np.int64)
_NO_FLAGS = np.zeros(0, dtype=np.bool_)


def _verdict(patch: _Patch, option: _Option, outside):
    """(why `option` is not a valid replacement of the patch or None, its fin count); `outside`
    holds the faces outside the patch that growth control's fans may meet
    (`Workpiece._outside_faces`). One kernel decides; only a failure is explained, by
    `_verdict_reference`."""
    if len(option.mesh.faces) == 0:
        return _verdict_reference(patch, option, outside)
    passed, fins = _verdict_counts(patch, option, outside)
    if not passed:
        return _verdict_reference(patch, option, outside)
    return None, fins


def _verdict_reference(patch: _Patch, option: _Option, outside):
    """`_verdict` as the Python steps it fuses, with the reasons spelled out."""
    problem = _patch_problem(option.mesh, patch.boundary, len(patch.va), option.fresh, option.alike)
    if problem is None and outside is not None:
        problem = _outside_problem(*outside)
    if problem is not None:
        return problem, 0
    return None, _fin_count(option.mesh, option.fresh)


def _verdict_counts(patch: _Patch, option: _Option, outside):
    """(whether the non-empty cut patch passes every check of `_verdict_reference`, its fin
    count when it does), from `_verdict_kernel`."""
    status, fins = _verdict_kernel(*_verdict_arguments(patch, option, outside))
    return status == 0, int(fins)


def _verdict_arguments(patch: _Patch, option: _Option, outside) -> tuple:
    """`_verdict_kernel`'s arguments for the cut patch `option` (`_verdict_counts`)."""
    mesh = option.mesh
    ov, of, k = outside if outside is not None else (_NO_POINTS, _NO_FACES, 0)
    alike = _NO_FLAGS if option.alike is None else np.ascontiguousarray(option.alike, dtype=np.bool_)
    c = np.ascontiguousarray
    return (c(mesh.vertices, dtype=np.float64), c(mesh.faces, dtype=np.int64), patch.boundary,
            np.int64(max(len(patch.va), 1)), np.int64(len(patch.va)), c(option.fresh, dtype=np.int64), alike, ov, of,
            np.int64(k), FIN_COSINE)


@njit
def _verdict_kernel(V, F, boundary, n_patch, n_local, fresh, alike, OV, OF, k, fin_cosine):
    """`_verdict_reference` as one kernel on a non-empty cut patch (V, F): (0 when the patch
    passes every check, else 1, its fin count)."""
    n = max(n_local, np.int64(F.max()) + 1)
    start, slot = outgoing_half_edges(F, n)  # shared by the edge and the fin tests
    ends = _half_edge_ends(F, slot)
    if _patch_edges_of(F, n, boundary, n_patch, start, ends) != 0:
        return 1, 0
    # empty arrays made here, not the module's: numba freezes a global array as a read-only
    # constant, and new_face_counts (the whole exact check) would be compiled once more for it
    zero, bad = new_face_counts(V, F, fresh, np.zeros(0, dtype=np.int64), alike)
    if zero != 0 or bad != 0:
        return 1, 0
    if k > 0:
        zero, bad = new_face_counts(OV, OF, np.arange(k), np.arange(k, OF.shape[0]), np.zeros(0, dtype=np.bool_))
        if bad != 0:
            return 1, 0
    return 0, _fins_of(V, F, fresh, fin_cosine, start, slot, ends) if len(fresh) else 0


def _outside_problem(V, F, k):
    """Do the first k faces of (V, F), growth control's fans, cross any of the others, the
    workpiece's faces outside the patch (`Workpiece._outside_faces`)? The fans were tested
    against the patch and each other already: here only against the outside."""
    zero, bad = new_face_problems(V, F, np.arange(k), others=np.arange(k, len(F)))
    if len(bad) == 0:
        return None
    return f"growth control crosses {len(bad)} faces outside the patch"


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


def _two_sum_error(a, b, s):
    """a + b - s exactly, for s = fl(a + b) (Knuth's two-sum)."""
    b_virtual = s - a
    a_virtual = s - b_virtual
    return (a - a_virtual) + (b - b_virtual)


def _attempt_text(how) -> str:
    if how is None:
        return ""
    if how[0] == "shrink":
        return f" and shrunk by up to {how[1]} grid steps"
    return f" and moved by {how} grid steps"


@njit
def _local_rows(F, ids, marks):
    """Faces `ids` locally (`_patch_rows`, `_with_outside`): (F[ids], the distinct vertices of
    those rows ascending, the rows as positions among them), what np.unique(F[ids],
    return_inverse=True) gives. marks: (n,) int64 over the vertex rows, -1 everywhere on entry
    and again on return; only the rows' vertices are touched, so the cost follows the patch,
    not the workpiece."""
    k = len(ids)
    rows = np.empty((k, 3), dtype=np.int64)
    found = np.empty(3 * k, dtype=np.int64)
    n = 0
    for r in range(k):
        for c in range(3):
            v = F[ids[r], c]
            rows[r, c] = v
            if marks[v] < 0:
                marks[v] = 0
                found[n] = v
                n += 1
    found = found[:n]
    order = stable_order(found)
    used = np.empty(n, dtype=np.int64)
    for i in range(n):
        used[i] = found[order[i]]
        marks[used[i]] = i
    local = np.empty((k, 3), dtype=np.int64)
    for r in range(k):
        for c in range(3):
            local[r, c] = marks[rows[r, c]]
    for i in range(n):
        marks[used[i]] = -1
    return rows, used, local


@njit
def _patch_rows(near, face_lo, face_hi, directions, support, F, marks):
    """`Workpiece._gather`'s steps on the faces `near` the sweep in one kernel: the patch's faces
    and the context (`_split_by_dop`), the patch as rows, distinct vertices and local rows
    (`_local_rows`), and its open boundary and the vertices on it (`_patch_boundary`: no edit of
    the cleanup may move them)."""
    ids, context = _split_by_dop(near, face_lo, face_hi, directions, support)
    faces, used, fa = _local_rows(F, ids, marks)
    boundary, frozen = _patch_boundary(fa, np.int64(len(used)))
    return ids, context, faces, used, fa, boundary, frozen


@njit
def _box_meets(lo, hi, box_lo, box_hi):
    """Do the closed boxes [lo, hi] and [box_lo, box_hi] ((3,) each) meet?"""
    for k in range(3):
        if lo[k] > box_hi[k] or hi[k] < box_lo[k]:
            return False
    return True


@njit
def _boxes_within(lo, hi, box_lo, box_hi):
    """Do all the boxes [lo[i], hi[i]] lie in the closed box [box_lo, box_hi]?"""
    for i in range(lo.shape[0]):
        for k in range(3):
            if lo[i, k] < box_lo[k] or hi[i, k] > box_hi[k]:
                return False
    return True


@njit
def _with_outside(V, F, fans, WV, WF, outside, marks):
    """(vertices, faces): the faces `fans` of the cut patch (V, F), then the workpiece's faces
    `outside` (WV, WF) on vertices of their own appended after V's (their distinct vertices
    ascending, `_local_rows`)."""
    _, used, local = _local_rows(WF, outside, marks)
    n = V.shape[0]
    out_v = np.empty((n + len(used), 3))
    for i in range(n):
        for k in range(3):
            out_v[i, k] = V[i, k]
    for i in range(len(used)):
        for k in range(3):
            out_v[n + i, k] = WV[used[i], k]
    out_f = np.empty((len(fans) + len(outside), 3), dtype=np.int64)
    for r in range(len(fans)):
        for k in range(3):
            out_f[r, k] = F[fans[r], k]
    for r in range(len(outside)):
        for k in range(3):
            out_f[len(fans) + r, k] = local[r, k] + n
    return out_v, out_f


@njit
def _cut_options(points, faces, origin, first_new, frozen, tol):
    """`Workpiece._options`' steps after the Boolean of an unmoved sweep in one kernel, each the
    kernel its Python path calls: the cleanup (`cleanup_stage.cleanup_sources` with the patch's
    frozen vertices), the rows new to the workpiece (`_made_rows`) and growth control
    (`Workpiece._simplified`, `_simplified_rows`) when tol > 0. Returns (0, the cleaned faces,
    their rows new to the workpiece, which are the sweep's kept whole, whether growth control
    removed anything, its faces, their fresh, alike and fans rows), or (1, ...) with nothing
    else set when the cleanup needs its Python path (faces it could not clean, which may be
    pinches to split, or a face repeating a corner)."""
    n = points.shape[0]
    no_rows = np.zeros(0, dtype=np.int64)
    no_flags = np.zeros(0, dtype=np.bool_)
    status, out, n_left = cleanup_with_room(points, faces, first_new, frozen_mask_of(frozen, np.int64(n)),
                                            slack_kernel(points), np.int64(cleanup_stage.MAX_ROUNDS),
                                            cleanup_room(faces))
    if status == NOTHING_TO_DO:
        cleaned, source = faces, np.arange(len(faces))
    elif status == CLEANED and n_left == 0:
        cleaned, source = out, surviving_rows(faces, out)
    else:
        return 1, faces, no_rows, no_flags, False, faces, no_rows, no_flags, no_rows
    made, whole_b = _made_rows(source, origin)
    if tol > 0 and len(made) > 0:
        candidates, mask = _candidates_and_mask(cleaned, made, frozen, np.int64(n))
        simple = simplify_stage._simplify_kernel(points, cleaned, candidates, mask.copy(), tol)
        if len(simple) != len(cleaned):
            fresh, alike, fans = _simplified_rows(surviving_rows(cleaned, simple), made, whole_b,
                                                  np.int64(len(cleaned)))
            return 0, cleaned, made, whole_b, True, simple, fresh, alike, fans
    return 0, cleaned, made, whole_b, False, cleaned, no_rows, no_flags, no_rows


@njit(shared=True)
def _made_rows(source, origin):
    """The cleaned cut patch's faces new to the workpiece (all but the patch's faces kept whole:
    source -1 is a face the cleanup made) and which are the sweep's kept whole, from each
    face's source row and the rows' origins (engine.WHOLE_A / WHOLE_B / MADE)."""
    made = np.empty(len(source), dtype=np.int64)
    whole_b = np.zeros(len(source), dtype=np.bool_)
    n = 0
    for r in range(len(source)):
        came = MADE if source[r] < 0 else origin[source[r]]
        if came != WHOLE_A:
            made[n] = r
            n += 1
        whole_b[r] = came == WHOLE_B
    return made[:n].copy(), whole_b


@njit(shared=True)
def _simplified_rows(kept, made, tool_faces, n_before):
    """Growth control's result as `_Option` rows, from each face's row before it (`kept`, -1
    for a face it made): (the faces new to the workpiece: made by it or from a new face; those
    that are the sweep's kept whole, when `tool_faces` (n_before,) is given, else empty; the
    faces it made)."""
    is_made = np.zeros(n_before, dtype=np.bool_)
    for f in made:
        is_made[f] = True
    fresh = np.empty(len(kept), dtype=np.int64)
    fans = np.empty(len(kept), dtype=np.int64)
    alike = np.zeros(len(kept) if len(tool_faces) > 0 else 0, dtype=np.bool_)
    n_fresh = 0
    n_fans = 0
    for r in range(len(kept)):
        k = kept[r]
        if k < 0:
            fans[n_fans] = r
            n_fans += 1
        if k < 0 or is_made[k]:
            fresh[n_fresh] = r
            n_fresh += 1
        if len(tool_faces) > 0:
            alike[r] = k >= 0 and tool_faces[k]
    return fresh[:n_fresh].copy(), alike, fans[:n_fans].copy()


@njit(shared=True)
def _candidates_and_mask(faces, fresh, frozen, n):
    """Growth control's inputs: the distinct corners of the faces `fresh` (ascending, `_corners`)
    and the mask of the `frozen` vertices, (n,) bool."""
    mask = np.zeros(n, dtype=np.bool_)
    for v in frozen:
        mask[v] = True
    return _corners(faces, fresh, n), mask


@njit
def _corners(faces, rows, n):
    """The distinct corners of faces[rows] (ids below n), ascending: a mark per id."""
    seen = np.zeros(n, dtype=np.bool_)
    for r in range(len(rows)):
        for c in range(3):
            seen[faces[rows[r], c]] = True
    return np.flatnonzero(seen)


@njit
def _sweep_bounds(V, directions, low, high):
    """A sweep's (support planes of its 26-DOP, PATCH_REACH beyond it; the box the patch is
    gathered from: the DOP's box and DOP_ROUNDING beyond; its perturbation centre,
    perturbation_centre's vertex centroid to the bit). low, high: the rows of `directions`
    along -x, -y, -z and +x, +y, +z."""
    support = _dop_support(V, directions)
    for d in range(len(support)):
        support[d] += PATCH_REACH
    gather_lo = np.empty(3)
    gather_hi = np.empty(3)
    centre = np.zeros(3)
    for k in range(3):
        gather_lo[k] = -support[low[k]] - DOP_ROUNDING
        gather_hi[k] = support[high[k]] + DOP_ROUNDING
    for i in range(V.shape[0]):  # summed row by row and divided, as numpy's mean along axis 0
        for k in range(3):
            centre[k] += V[i, k]
    for k in range(3):
        centre[k] /= V.shape[0]
    return support, gather_lo, gather_hi, centre


@njit
def _dop_support(V, directions):
    """(k,) the largest of V's points along each direction (the support planes of their hull)."""
    out = np.full(directions.shape[0], -np.inf)
    for i in range(V.shape[0]):
        for d in range(directions.shape[0]):
            out[d] = max(out[d], directions[d, 0] * V[i, 0] + directions[d, 1] * V[i, 1] + directions[d, 2] * V[i, 2])
    return out


@leaf(inlined=True)
def _beyond_a_plane(lo, hi, f, directions, support, nearest):
    """Does box f lie beyond one of the planes x . directions[d] <= support[d]: its nearest
    corner along some direction (nearest True: the box misses the planes' region), or its
    farthest (nearest False: the box reaches out of it)?"""
    for d in range(directions.shape[0]):
        total = 0.0
        for k in range(3):
            a = directions[d, k] * lo[f, k]
            b = directions[d, k] * hi[f, k]
            total += min(a, b) if nearest else max(a, b)
        if total > support[d]:
            return True
    return False


@njit
def _split_by_dop(ids, face_lo, face_hi, directions, support):
    """(the faces among `ids` whose closed boxes reach inside every plane x . directions[d] <=
    support[d], the others), both in the order of `ids`."""
    inner = np.empty(len(ids), dtype=np.int64)
    outer = np.empty(len(ids), dtype=np.int64)
    n_in = 0
    n_out = 0
    for r in range(len(ids)):
        f = ids[r]
        if not _beyond_a_plane(face_lo, face_hi, f, directions, support, True):
            inner[n_in] = f
            n_in += 1
        else:
            outer[n_out] = f
            n_out += 1
    return inner[:n_in], outer[:n_out]


@njit
def _meeting_any(ids, face_lo, face_hi, q_lo, q_hi):
    """The faces among `ids` whose closed boxes meet at least one box [q_lo[i], q_hi[i]], in
    the order of `ids`."""
    out = np.empty(len(ids), dtype=np.int64)
    n = 0
    for r in range(len(ids)):
        f = ids[r]
        for q in range(q_lo.shape[0]):
            if (face_lo[f, 0] <= q_hi[q, 0] and face_lo[f, 1] <= q_hi[q, 1] and face_lo[f, 2] <= q_hi[q, 2]
                    and face_hi[f, 0] >= q_lo[q, 0] and face_hi[f, 1] >= q_lo[q, 1] and face_hi[f, 2] >= q_lo[q, 2]):
                out[n] = f
                n += 1
                break
    return out[:n]


@njit
def _patch_boundary(faces, n):
    """The keys u * n + v of the directed edges u -> v of a patch whose twin is not in the
    patch, ascending, and the vertices on them, ascending (`_open_half_edges` and its ends in
    numpy are the reference)."""
    start, slot = outgoing_half_edges(faces, n)
    on = np.zeros(n, dtype=np.bool_)
    return _open_keys(n, start, _half_edge_ends(faces, slot), on), np.flatnonzero(on)


@inner(shared=True)
def _half_edge_ends(faces, slot):
    """The end vertex of each half-edge in the order of `slot` (`outgoing_half_edges`): the
    loops over a vertex's half-edges then compare vertex ids, with no division."""
    ends = np.empty(len(slot), dtype=np.int64)
    for j in range(len(slot)):
        f = slot[j] // 3
        k = slot[j] - 3 * f
        ends[j] = faces[f, 0 if k == 2 else k + 1]
    return ends


@inner
def _open_keys(n, start, ends, on):
    """The keys of the patch's directed edges without a twin, ascending, given its outgoing
    half-edges (`outgoing_half_edges`) and their ends (`_half_edge_ends`); marks their ends in
    `on` ((n,) bool)."""
    keys = np.empty(len(ends), dtype=np.int64)
    count = 0
    for u in range(n):
        first = count
        for j in range(start[u], start[u + 1]):
            v = ends[j]
            twin = False
            for i in range(start[v], start[v + 1]):
                if ends[i] == u:
                    twin = True
                    break
            if twin:
                continue
            key = u * n + v
            i = count  # insertion among u's keys, kept ascending
            while i > first and keys[i - 1] > key:
                keys[i] = keys[i - 1]
                i -= 1
            keys[i] = key
            count += 1
            on[u] = True
            on[v] = True
    return keys[:count].copy()


def _open_half_edges(faces: np.ndarray, n: int) -> np.ndarray:
    """Sorted keys of the directed edges of a patch whose twin is not in the patch."""
    start = faces.reshape(-1)
    end = np.roll(faces, -1, axis=1).reshape(-1)
    key = start * np.int64(n) + end
    twin = end * np.int64(n) + start
    return np.sort(key[~arrays.member(twin, key)])


def _patch_problem(mesh: Mesh, boundary: np.ndarray, n_patch: int, fresh: np.ndarray, alike=None):
    """Why the cut patch is not a valid replacement, or None: it must keep the patch's open
    boundary exactly, repeat no directed edge, and the faces the cut made must have no zero
    area and cross no face of the patch (checked exactly). Faces the cut kept as they were were
    valid before and are not re-tested against each other."""
    faces = mesh.faces
    if len(faces) == 0:
        return None if len(boundary) == 0 else "the cut left the patch boundary open"
    status = _patch_edges(faces, np.int64(max(int(faces.max()) + 1, n_patch)), boundary, np.int64(max(n_patch, 1)))
    if status == 1:
        return "a directed edge repeats"
    if status == 2:
        return "the patch boundary changed"
    zero, bad = new_face_problems(mesh.vertices, faces, fresh, alike=alike)
    if zero == 0 and len(bad) == 0:
        return None
    shown = ", ".join(f"{a}-{b}" for a, b in bad[:3]) + (", ..." if len(bad) > 3 else "")
    return (f"{zero} zero-area faces and {len(bad)} self-intersecting face pairs among the "
            f"{len(fresh)} faces the cut made" + (f" ({shown})" if len(bad) else ""))


@njit
def _patch_edges(faces, n, boundary, n_patch):
    """0 when no directed edge of the cut patch repeats and its open directed edges are the
    patch's `boundary` (keys u * n_patch + v, ascending) exactly; 1 when an edge repeats; 2 when
    the boundary changed. `_patch_edges_reference` is the numpy version."""
    start, slot = outgoing_half_edges(faces, n)
    return _patch_edges_of(faces, n, boundary, n_patch, start, _half_edge_ends(faces, slot))


@inner(shared=True)
def _patch_edges_of(faces, n, boundary, n_patch, start, ends):
    """_patch_edges given the patch's outgoing half-edges (`outgoing_half_edges(faces, n)`)
    and their ends (`_half_edge_ends`)."""
    last = np.full(n, -1, dtype=np.int64)  # the last vertex with a half-edge to each vertex
    for u in range(n):
        for j in range(start[u], start[u + 1]):
            if last[ends[j]] == u:  # the same directed edge again
                return 1
            last[ends[j]] = u
    open_keys = _open_keys(n, start, ends, np.zeros(n, dtype=np.bool_))
    if len(open_keys) != len(boundary):
        return 2
    for i in range(len(open_keys)):
        if open_keys[i] != (boundary[i] // n_patch) * n + boundary[i] % n_patch:
            return 2
    return 0


def _patch_edges_reference(faces, n, boundary, n_patch):
    """_patch_edges in numpy."""
    start = faces.reshape(-1)
    end = np.roll(faces, -1, axis=1).reshape(-1)
    if len(arrays.unique(start * np.int64(n) + end)) != len(start):
        return 1
    old = (boundary // n_patch) * np.int64(n) + boundary % n_patch
    return 0 if np.array_equal(_open_half_edges(faces, n), np.sort(old)) else 2


def _fin_count(mesh: Mesh, fresh: np.ndarray) -> int:
    """Edges of the faces a cut made whose two faces lie back to back (unit normals opposite to
    within FIN_COSINE): the two sides of an infinitesimal skin or slit. A milled surface has no
    such dihedral angle (a fraction of a microradian) otherwise."""
    if len(mesh.faces) == 0 or len(fresh) == 0:
        return 0
    return int(_fins(mesh.vertices, mesh.faces, np.ascontiguousarray(fresh, dtype=np.int64), FIN_COSINE))


@njit
def _escaping(V, F, fresh, directions, support):
    """The faces `fresh` whose boxes reach beyond one of the planes x . directions[d] <=
    support[d]: (their ids, their boxes' lower and upper corners (k, 3))."""
    ids = np.empty(len(fresh), dtype=np.int64)
    t_lo = np.empty((len(fresh), 3))
    t_hi = np.empty((len(fresh), 3))
    n = 0
    for r in range(len(fresh)):
        f = fresh[r]
        for k in range(3):
            a, b, c = V[F[f, 0], k], V[F[f, 1], k], V[F[f, 2], k]
            t_lo[n, k] = min(a, b, c)
            t_hi[n, k] = max(a, b, c)
        if _beyond_a_plane(t_lo, t_hi, n, directions, support, False):
            ids[n] = f
            n += 1
    return ids[:n], t_lo[:n], t_hi[:n]


@njit
def _merged_boxes(lo, hi, pad):
    """Boxes covering the boxes [lo[i], hi[i]] ((k, 3) each), fewer of them: two are replaced
    by their union while its volume, every box grown by `pad` on each axis, is at most the
    two volumes together (greedy, in order). Returns (lo, hi) of the boxes kept."""
    m_lo = lo.copy()
    m_hi = hi.copy()
    n = lo.shape[0]
    alive = np.ones(n, dtype=np.bool_)
    merged = True
    while merged:
        merged = False
        for i in range(n):
            if not alive[i]:
                continue
            for j in range(i + 1, n):
                if not alive[j]:
                    continue
                own = 1.0
                other = 1.0
                union = 1.0
                for k in range(3):
                    own *= m_hi[i, k] - m_lo[i, k] + pad
                    other *= m_hi[j, k] - m_lo[j, k] + pad
                    union *= max(m_hi[i, k], m_hi[j, k]) - min(m_lo[i, k], m_lo[j, k]) + pad
                if union <= own + other:
                    for k in range(3):
                        m_lo[i, k] = min(m_lo[i, k], m_lo[j, k])
                        m_hi[i, k] = max(m_hi[i, k], m_hi[j, k])
                    alive[j] = False
                    merged = True
    keep = np.flatnonzero(alive)
    out_lo = np.empty((len(keep), 3))
    out_hi = np.empty((len(keep), 3))
    for r in range(len(keep)):
        for k in range(3):
            out_lo[r, k] = m_lo[keep[r], k]
            out_hi[r, k] = m_hi[keep[r], k]
    return out_lo, out_hi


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


@leaf
def _unit_normal(V, F, f, out):
    a, b, c = F[f, 0], F[f, 1], F[f, 2]
    ux, uy, uz = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
    wx, wy, wz = V[c, 0] - V[a, 0], V[c, 1] - V[a, 1], V[c, 2] - V[a, 2]
    out[0] = uy * wz - uz * wy
    out[1] = uz * wx - ux * wz
    out[2] = ux * wy - uy * wx
    length = np.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    if length > 0.0:
        out[0] /= length
        out[1] /= length
        out[2] /= length


@njit
def _fins(V, F, fresh, fin_cosine):
    """_fin_count's kernel: the edges of the fresh faces whose twin's face has the opposite unit
    normal (cosine below -fin_cosine). Twins are found among the half-edges leaving the edge's
    end vertex."""
    start, slot = outgoing_half_edges(F, V.shape[0])
    return _fins_of(V, F, fresh, fin_cosine, start, slot, _half_edge_ends(F, slot))


@inner(shared=True)
def _fins_of(V, F, fresh, fin_cosine, start, slot, ends):
    """_fins given the outgoing half-edges of F (over any vertex count above F's ids) and their
    ends (`_half_edge_ends`)."""
    p = np.empty(3)
    q = np.empty(3)
    count = 0
    for r in range(len(fresh)):
        f = fresh[r]
        _unit_normal(V, F, f, p)
        for k in range(3):
            u = F[f, k]
            v = F[f, (k + 1) % 3]
            for j in range(start[v], start[v + 1]):
                if ends[j] == u:
                    _unit_normal(V, F, slot[j] // 3, q)
                    if p[0] * q[0] + p[1] * q[1] + p[2] * q[2] < -fin_cosine:
                        count += 1
                    break
    return count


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
