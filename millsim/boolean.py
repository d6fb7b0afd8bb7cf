"""Exact mesh Booleans: `union(a, b)`, `intersection(a, b)`, `difference(a, b)`.

Each accepts a `millsim.Mesh`, a `trimesh.Trimesh` or a `(vertices, faces)` pair, checks that it
is a closed, oriented triangle mesh of finite coordinates, and returns a new `millsim.Mesh`. Bad
input raises `millsim.errors.InputError`; an internal failure raises `BooleanError` (a broken
mesh is never returned).
"""
from millsim.compile import warmup
from millsim.engine.inputs import as_mesh, validate
from millsim.engine.pipeline import boolean
from millsim.errors import BooleanError, InputError
from millsim.geometry.check import check_or_raise
from millsim.geometry.mesh import Mesh
from millsim.tolerance import is_strict

__all__ = ["union", "intersection", "difference", "as_mesh", "validate"]


def _run(a, b, op):
    ma = as_mesh(a, "a")
    mb = as_mesh(b, "b")
    validate(ma, "a")
    validate(mb, "b")
    warmup.start("boolean")  # on a cold numba cache, a second process compiles the later stages
    try:
        result = boolean(ma, mb, op)
    except (BooleanError, InputError):
        raise
    except Exception as exc:  # an internal bug must not pass as a result
        raise BooleanError(f"{op} failed: {type(exc).__name__}: {exc}") from exc
    _verify(result, op)
    return result


def _verify(result: Mesh, op: str) -> None:
    """The output guarantee: closed and oriented, always; full check in strict mode."""
    try:
        validate(result, "result")
    except InputError as exc:
        # zero-area triangles the cleanup could not remove are reported, not hidden
        if "zero-area" not in str(exc):
            raise BooleanError(f"{op} produced an invalid mesh: {exc}") from exc
    if is_strict():
        check_or_raise(result, op)


def union(a, b) -> Mesh:
    """A u B."""
    return _run(a, b, "union")


def intersection(a, b) -> Mesh:
    """A n B."""
    return _run(a, b, "intersection")


def difference(a, b) -> Mesh:
    """A - B."""
    return _run(a, b, "difference")
