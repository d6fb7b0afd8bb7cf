"""millsim's tolerances in one object, and the strict switch that turns on in-process invariant checks.

The exact engine needs no tolerance to *decide* anything: every topological decision is the sign of
an exact predicate. The numbers here only say how far millsim may move geometry on purpose
(snapping inputs to a binary grid, linearising arcs, cleaning up slivers) and how closely tests
compare floats. Every one is in millimetres unless its name says otherwise.

    from millsim.tolerance import tol, strict, is_strict
    tol.snap            # spacing of the input snapping grid
    strict(True)        # the Boolean engine now calls check_or_raise after every stage

`MILLSIM_STRICT=1` (also true / yes / on) in the environment turns strict mode on at import.
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field

_TRUE = frozenset({"1", "true", "yes", "on"})
_FALSE = frozenset({"", "0", "false", "no", "off"})


@dataclass
class Tolerance:
    """Tolerances of millsim (mutable: a job or a test may tighten them).

    snap    : spacing of the binary grid inputs are snapped to (stock, cutter vertices, toolpath
              points). A power of two, so that snapped coordinates add and subtract exactly and
              truly coplanar inputs stay exactly coplanar; 2**-16 mm is about 15 nm.
    chord   : largest distance between an arc and its linearisation.
    cleanup : largest distance the cleanup stage may move the surface when it removes slivers,
              needless collinear vertices and coplanar fans.
    volume  : relative volume tolerance when tests compare millsim against manifold3d.
    strict  : call the invariant checker after every Boolean stage or every cut.
    """

    snap: float = 2.0 ** -16
    chord: float = 1e-3
    cleanup: float = 2.0 ** -20
    volume: float = 1e-9
    strict: bool = field(default=False)


def _strict_from_environment() -> bool:
    value = os.environ.get("MILLSIM_STRICT", "").strip().lower()
    if value in _TRUE:
        return True
    if value not in _FALSE:
        warnings.warn(f"MILLSIM_STRICT={value!r} not understood (use 1 or 0); strict mode stays off",
                      stacklevel=2)
    return False


tol = Tolerance(strict=_strict_from_environment())


def strict(on: bool = True) -> bool:
    """Turn strict mode on or off; returns the previous setting (so a test can restore it)."""
    previous = tol.strict
    tol.strict = bool(on)
    return previous


def is_strict() -> bool:
    """True when the engine must check its invariants after every stage."""
    return tol.strict
