"""Stage 7's compiled cleanup against its Python reference: the same faces in the same order and
the same appended vertices, on meshes with injected needles, caps and folds and on the patches
the milling fast path cleans."""
import dataclasses
import os

import numpy as np
import pytest
import trimesh

from millsim.engine import cleanup as stage
from millsim.engine import cleanup_kernels
from millsim.geometry.mesh import Mesh

# well inside the cleanup's slack (2**-40 times the coordinate scale) and far above rounding
TINY = 1e-14


def assert_same(mesh, **options):
    """cleanup and cleanup_reference agree exactly on `mesh`, and the sources cleanup_sources gives
    name the input rows it kept; returns the result."""
    want = stage.cleanup_reference(mesh, **options)
    got, source = stage.cleanup_sources(mesh, **options)
    assert (got is mesh) == (want is mesh)
    assert got.faces.dtype == want.faces.dtype == np.int64
    assert np.array_equal(got.faces, want.faces)
    assert np.array_equal(got.vertices, want.vertices)
    if source is not None:
        # the faces it names are the input's rows, untouched, in order; the others are new
        kept = np.flatnonzero(source >= 0)
        assert np.all(np.diff(source[kept]) > 0)
        assert np.array_equal(got.vertices[got.faces[kept]], mesh.vertices[mesh.faces[source[kept]]])
        made = np.flatnonzero(source < 0)
        assert np.all(made > (kept.max() if len(kept) else -1))
    return want


# ---------------------------------------------------------------- meshes with injected degeneracies

def _neighbour(F, f, a, b):
    """The face other than f with directed edge b -> a, and its corner off that edge."""
    for g, t in enumerate(F):
        for k in range(3):
            if g != f and t[k] == b and t[(k + 1) % 3] == a:
                return g, t[(k + 2) % 3]
    raise AssertionError("open edge")


def _cap(V, F, f, rng):
    """Put a point a rounding error inside edge a-b of face f = (a, b, c), splitting f into two
    faces and a cap (a, b, m)."""
    k = rng.integers(3)
    a, b, c = F[f][k], F[f][(k + 1) % 3], F[f][(k + 2) % 3]
    middle = V[a] + rng.uniform(0.2, 0.8) * (V[b] - V[a])
    V.append(middle + rng.uniform(0.1, 1.0) * TINY * (V[c] - middle))
    m = len(V) - 1
    F[f] = [a, m, c]
    F.extend([[m, b, c], [a, b, m]])


def _needle(V, F, f, rng):
    """Split edge a-b of face f at a point a rounding error from a: two needles."""
    k = rng.integers(3)
    a, b, c = F[f][k], F[f][(k + 1) % 3], F[f][(k + 2) % 3]
    g, d = _neighbour(F, f, a, b)
    V.append(V[a] + TINY * rng.uniform(-1, 1, 3))
    m = len(V) - 1
    F[f] = [a, m, c]
    F[g] = [b, m, d]
    F.extend([[m, b, c], [m, a, d]])


def _fold(V, F, f, rng):
    """Move the far corner of f's neighbour across one edge onto f's far corner: a flap folded
    back onto itself."""
    k = rng.integers(3)
    a, b, c = F[f][k], F[f][(k + 1) % 3], F[f][(k + 2) % 3]
    _, d = _neighbour(F, f, a, b)
    V[d] = V[c] + TINY * rng.uniform(-1, 1, 3)


def damaged(seed, base):
    """`base` with needles, caps and folds injected at random faces (some of them on faces an
    earlier injection made); returns the mesh and its count of original vertices."""
    rng = np.random.default_rng(seed)
    V = [p.copy() for p in base.vertices]
    F = [list(t) for t in base.faces.tolist()]
    n_input = len(V)
    for _ in range(rng.integers(4, 16)):
        inject = (_cap, _cap, _needle, _needle, _fold)[rng.integers(5)]
        inject(V, F, int(rng.integers(len(F))), rng)
    return Mesh(np.array(V), np.array(F, dtype=np.int64)), n_input


def _bases():
    return [Mesh.from_trimesh(trimesh.creation.icosphere(2, 1.0)),
            Mesh.from_trimesh(trimesh.creation.icosphere(1, 30.0)).transformed(translation=(5.0, -3.0, 2.0)),
            Mesh.box((0, 0, -20), (60, 40, 0))]


def _cases(seed):
    """A damaged mesh and the cleanup options to try on it."""
    mesh, n_input = damaged(seed, _bases()[seed % 3])
    frozen = np.random.default_rng(1000 + seed).choice(n_input, n_input // 8, replace=False)
    return mesh, [{}, dict(first_new_vertex=n_input), dict(frozen=frozen, first_new_vertex=n_input),
                  dict(frozen=set(frozen.tolist())), dict(resolve_pinches=False)]


@pytest.mark.parametrize("seed", range(24))
def test_random_damage(seed):
    mesh, options = _cases(seed)
    for option in options:
        assert_same(mesh, **option)


def test_random_damage_makes_every_kind_of_edit(monkeypatch):
    """The cases above exercise collapses, flips and unfolds, counted in the reference."""
    done = {"_try_collapse": 0, "_try_flip": 0, "_try_unfold": 0}
    for name in done:
        def counted(*args, _edit=getattr(stage, name), _name=name):
            changed = _edit(*args)
            done[_name] += bool(changed)
            return changed

        monkeypatch.setattr(stage, name, counted)
    for seed in range(24):
        mesh, options = _cases(seed)
        stage.cleanup_reference(mesh, **options[1])
    assert done["_try_collapse"] > 20 and done["_try_flip"] > 20 and done["_try_unfold"] > 0, done


def test_open_patch_with_frozen_boundary():
    """A patch cut out of a damaged sphere, its open boundary frozen (as the milling fast path
    passes it): the ids stay, nothing on the boundary moves."""
    for seed in range(6):
        mesh, n_input = damaged(100 + seed, _bases()[0])
        faces = mesh.faces[mesh.vertices[mesh.faces].mean(axis=1)[:, 2] > -0.3]
        directed = {(int(t[k]), int(t[(k + 1) % 3])) for t in faces for k in range(3)}
        boundary = sorted({v for a, b in directed if (b, a) not in directed for v in (a, b)})
        patch = Mesh(mesh.vertices, faces)
        result = assert_same(patch, frozen=np.array(boundary, dtype=np.int64), first_new_vertex=n_input)
        assert np.array_equal(result.vertices[:len(mesh.vertices)], mesh.vertices)


def test_clean_input_is_returned_as_is():
    mesh = _bases()[0]
    assert stage.cleanup(mesh) is mesh and stage.cleanup_reference(mesh) is mesh
    assert stage.cleanup(Mesh.empty()).faces.shape == (0, 3)


def test_a_cap_is_flipped_and_a_needle_collapsed():
    base = _bases()[0]
    rng = np.random.default_rng(5)
    for inject in (_cap, _needle):
        V = [p.copy() for p in base.vertices]
        F = [list(t) for t in base.faces.tolist()]
        inject(V, F, 7, rng)
        mesh = Mesh(np.array(V), np.array(F, dtype=np.int64))
        result = assert_same(mesh, first_new_vertex=len(base.vertices))
        slack = stage.slack_of(result.vertices)
        assert not stage.degenerate_mask(result.vertices, result.faces, slack).any()
        assert result.volume == pytest.approx(base.volume, rel=1e-12)


def test_repeated_corner_falls_back_to_the_reference():
    mesh = _bases()[0]
    faces = mesh.faces.copy()
    faces[3, 1] = faces[3, 0]
    broken = Mesh(mesh.vertices, faces)
    assert_same(broken)


def test_kernel_reports_overflow_and_cleanup_retries(monkeypatch):
    mesh, _ = damaged(3, _bases()[0])
    V, F = mesh.vertices, mesh.faces
    args = (V, F, np.int64(0), np.zeros(len(V), dtype=np.bool_), stage.slack_of(V), np.int64(stage.MAX_ROUNDS))
    status, faces, _ = cleanup_kernels.cleanup_kernel(*args, np.int64(len(F)))
    assert status == cleanup_kernels.OVERFLOW and len(faces) == 0
    assert cleanup_kernels.cleanup_kernel(*args, np.int64(4 * len(F)))[0] == cleanup_kernels.CLEANED
    # cleanup_with_room retries with four times the room: one overflow, then the result with room
    want = cleanup_kernels.cleanup_kernel(*args, np.int64(4 * len(F)))
    got = stage.cleanup_with_room(*args, np.int64(len(F)))
    assert got[0] == want[0] and np.array_equal(got[1], want[1]) and got[2] == want[2]
    assert stage.cleanup_room(F) > len(F)
    assert_same(mesh)


# ---------------------------------------------------------------- patches of the milling fast path

@pytest.fixture(scope="module")
def milling_inputs():
    """The arguments of every cleanup call in the first 40 cuts of finish_1200."""
    import millsim.milling.workpiece as workpiece
    from millsim.job.config import load_job
    from millsim.milling.simulation import Simulation

    job = load_job(os.path.join(os.path.dirname(__file__), "..", "configs", "finish_1200.yaml"))
    job = dataclasses.replace(job, simulation=dataclasses.replace(job.simulation, max_cuts=40))
    seen = []
    compiled = workpiece.cleanup_stage.cleanup_sources

    def recording(mesh, resolve_pinches=True, frozen=None, first_new_vertex=0):
        seen.append((Mesh(mesh.vertices.copy(), mesh.faces.copy()), resolve_pinches,
                     None if frozen is None else np.array(sorted(int(v) for v in frozen), dtype=np.int64),
                     first_new_vertex))
        return compiled(mesh, resolve_pinches, frozen, first_new_vertex)

    from millsim.compile import warmup

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(workpiece.cleanup_stage, "cleanup_sources", recording)
        patch.setattr(warmup, "_fusing", False)  # the stages one by one: each cleanup call from Python
        Simulation(job).run()
    return seen


def test_milling_patches_as_the_fast_path_passes_them(milling_inputs):
    assert len(milling_inputs) >= 40
    changed = 0
    for mesh, resolve_pinches, frozen, first_new_vertex in milling_inputs:
        result = assert_same(mesh, resolve_pinches=resolve_pinches, frozen=frozen, first_new_vertex=first_new_vertex)
        changed += result is not mesh
    assert changed > len(milling_inputs) // 2


def test_milling_patches_without_frozen_vertices_or_first_new_vertex(milling_inputs):
    for mesh, _, frozen, first_new_vertex in milling_inputs[::3]:
        assert_same(mesh, first_new_vertex=first_new_vertex)
        assert_same(mesh, frozen=frozen)


def test_boolean_results():
    """What the general engine passes: compacted results of Booleans with coplanar faces."""
    import millsim.boolean as boolean
    from millsim.engine import pipeline as engine

    seen = []
    compiled = engine.cleanup_stage.cleanup_sources

    def recording(mesh, resolve_pinches=True, frozen=None, first_new_vertex=0):
        seen.append((Mesh(mesh.vertices.copy(), mesh.faces.copy()), first_new_vertex))
        return compiled(mesh, resolve_pinches, frozen, first_new_vertex)

    a = Mesh.box((0, 0, 0), (2, 2, 2))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(engine.cleanup_stage, "cleanup_sources", recording)
        for b in (Mesh.box((1, 1, 0), (3, 3, 2)), Mesh.box((0.5, 0.5, 1), (1.5, 1.5, 3)),
                  Mesh.from_trimesh(trimesh.creation.icosphere(2, 1.0)).transformed(translation=(2.0, 1.0, 1.0))):
            for op in (boolean.union, boolean.difference, boolean.intersection):
                op(a, b)
    assert len(seen) >= 9
    for mesh, first_new_vertex in seen:
        assert_same(mesh, first_new_vertex=first_new_vertex)
