"""The one place numba options are set: every kernel in millsim is decorated with `njit` from here.

fastmath stays off everywhere: the exact predicates rely on IEEE-754 rounding of every operation.
"""
import numba

NUMBA_OPTIONS = dict(cache=True, nogil=True, fastmath=False, error_model="numpy", boundscheck=False, _nrt=True)


def njit(*args, **kwargs):
    """`numba.njit` with millsim's options; keyword arguments override them."""
    options = {**NUMBA_OPTIONS, **kwargs}
    if args and callable(args[0]):
        return numba.njit(**options)(args[0])
    return numba.njit(*args, **options)


def inner(function):
    """`njit` for helpers that only other kernels call: numba then builds no wrapper that would
    let Python call them, about a third of their compile time."""
    return njit(function, no_cpython_wrapper=True, no_cfunc_wrapper=True)


def leaf(function):
    """`inner` with numba's reference counting off, for helpers that take arrays but neither
    allocate nor return one (they may call kernels that do). Every array argument of a call
    otherwise costs an atomic increment and decrement of its reference count, which numba's
    pruning cannot remove once the helper is inlined into a loop: in the predicate-heavy loops
    (the exact checks, the crossings) that was ten times the arithmetic."""
    return njit(function, no_cpython_wrapper=True, no_cfunc_wrapper=True, _nrt=False)
