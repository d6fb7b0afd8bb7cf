"""The one place numba options are set: every kernel in millsim is decorated with `njit` from here.

fastmath stays off everywhere: the exact predicates rely on IEEE-754 rounding of every operation.
"""
import numba

NUMBA_OPTIONS = dict(cache=True, nogil=True, fastmath=False, error_model="numpy", boundscheck=False)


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
