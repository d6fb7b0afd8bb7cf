"""The one place numba options are set: every kernel in millsim is decorated with `njit` from here.

fastmath stays off everywhere: the exact predicates rely on IEEE-754 rounding of every operation.
"""
import functools
import hashlib
import itertools
import platform
from pathlib import Path

import numba
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

try:  # POSIX file locks; elsewhere the cache is written as numba writes it, and no warm-up runs
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

# forceinline is set (off) on every kernel: numba would otherwise pass a caller's `inlined` on to
# the callees it compiles for it
NUMBA_OPTIONS = dict(cache=True, nogil=True, fastmath=False, error_model="numpy", boundscheck=False, _nrt=True,
                     forceinline=False)


def njit(*args, literal=False, **kwargs):
    """`numba.njit` with millsim's options; keyword arguments override them.

    literal : compile a separate overload for each constant a calling kernel passes (numba's own
              behaviour), for the few hot helpers whose branches fold on such a constant.
    """
    options = {**NUMBA_OPTIONS, **kwargs}
    if args and callable(args[0]):
        return _prepared(numba.njit(**options)(args[0]), literal)
    decorate = numba.njit(*args, **options)
    return lambda function: _prepared(decorate(function), literal)


def inner(function=None, *, literal=False, **options):
    """`njit` for helpers that only other kernels call: numba then builds no wrapper that would
    let Python call them, about a third of their compile time."""
    if function is None:
        return lambda f: inner(f, literal=literal, **options)
    return njit(function, no_cpython_wrapper=True, no_cfunc_wrapper=True, literal=literal, **options)


def leaf(function=None, *, literal=False, inlined=False):
    """`inner` with numba's reference counting off, for helpers that take arrays but neither
    allocate nor return one (they may call kernels that do). Every array argument of a call
    otherwise costs an atomic increment and decrement of its reference count, which numba's
    pruning cannot remove once the helper is inlined into a loop: in the predicate-heavy loops
    (the exact checks, the crossings) that was ten times the arithmetic.

    inlined : always inline the helper into its callers (LLVM's alwaysinline), for small helpers
              called in hot loops. A call that is not inlined passes every array as its whole
              structure on the stack (about eight words each): the crossings' loop spent more on
              pushing a plane test's arguments than on the test. Keep such a helper small, its
              rare paths in helpers of their own, since each call site gets a copy."""
    if function is None:
        return lambda f: leaf(f, literal=literal, inlined=inlined)
    return inner(function, literal=literal, _nrt=False, forceinline=inlined)


@intrinsic
def stack_doubles(typingctx, count):
    """A (count,) float64 scratch array on the calling kernel's stack (an alloca in its entry
    block, one per call however often the code runs), for the exact predicates' expansions: no
    allocation and no reference count, so leaves may take it. count must be a constant (a
    literal or a module-level int); the contents start undefined."""
    if not isinstance(count, types.IntegerLiteral):
        return None
    size = count.literal_value
    array = types.Array(types.float64, 1, "C")

    def codegen(context, builder, signature, args):
        intp = context.get_value_type(types.intp)
        data = cgutils.alloca_once(builder, context.get_value_type(types.float64), size=ir.Constant(intp, size))
        out = context.make_array(array)(context, builder)
        context.populate_array(out, data=data, shape=[ir.Constant(intp, size)], strides=[ir.Constant(intp, 8)],
                               itemsize=ir.Constant(intp, 8), meminfo=None)
        return out._getvalue()

    return array(count), codegen


@intrinsic
def load_acquire(typingctx, array, index):
    """array[index] read with acquire ordering, for an int64 1-D array another thread writes: the
    read is never hoisted out of a loop, and what the writer stored before its release store is
    seen after it (a flag between two threads' kernels, millsim.checker)."""
    if not (isinstance(array, types.Array) and array.dtype == types.int64 and array.ndim == 1):
        return None

    def codegen(context, builder, signature, args):
        pointer = _item_pointer(context, builder, signature, args)
        return builder.load_atomic(pointer, ordering="acquire", align=8)

    return types.int64(array, index), codegen


@intrinsic
def store_release(typingctx, array, index, value):
    """array[index] = value with release ordering (see `load_acquire`), for an int64 1-D array."""
    if not (isinstance(array, types.Array) and array.dtype == types.int64 and array.ndim == 1):
        return None

    def codegen(context, builder, signature, args):
        pointer = _item_pointer(context, builder, signature, args)
        item = context.cast(builder, args[2], signature.args[2], types.int64)
        builder.store_atomic(item, pointer, ordering="release", align=8)
        return context.get_dummy_value()

    return types.none(array, index, value), codegen


def _item_pointer(context, builder, signature, args):
    array = context.make_array(signature.args[0])(context, builder, args[0])
    index = context.cast(builder, args[1], signature.args[1], types.intp)
    return cgutils.get_item_pointer(context, builder, signature.args[0], array, [index])


_PAUSES = platform.machine().lower() in ("x86_64", "amd64", "i686", "x86")


@intrinsic
def spin_pause(typingctx):
    """The processor's spin-wait hint (x86 `pause`; nothing elsewhere), for busy-wait loops."""

    def codegen(context, builder, signature, args):
        if _PAUSES:
            pause = builder.module.declare_intrinsic("llvm.x86.sse2.pause", fnty=ir.FunctionType(ir.VoidType(), []))
            builder.call(pause, [])
        return context.get_dummy_value()

    return types.none(), codegen


def _prepared(dispatcher, literal):
    return _package_stamped(_locked_saves(dispatcher if literal else _no_literal_specialization(dispatcher)))


@functools.lru_cache(maxsize=None)
def package_stamp() -> str:
    """A hash of every module of the millsim package, names and contents."""
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def _package_stamped(dispatcher):
    """Make the dispatcher's cached code stale whenever any module of the package changes.

    numba checks a cached overload against its own source file only, yet a kernel's machine code
    holds its callees' code, and those are mostly in other modules: a changed callee left every
    caller in an unchanged file running the old code from the cache (and the callee's own index
    stale, so that the warm-up found it missing). The stamp numba stores and compares is made
    (the file's own, the package's)."""
    cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
    if isinstance(cache_file, numba.core.caching.IndexDataCacheFile):
        cache_file._source_stamp = (cache_file._source_stamp, package_stamp())
    return dispatcher


def _no_literal_specialization(dispatcher):
    """Compile one overload per argument types, not one per constant a caller passes.

    numba types a constant argument in a kernel (`helper(a, 0, True)`) as a literal, and a helper
    called with 0 in one place and 2 in another is compiled twice; the predicates' and the
    simplifier's helpers were compiled up to five times, a fifth of the cold start. Calls from
    other kernels now resolve against the argument types without their literal values.
    """
    resolve = dispatcher.get_call_template

    def get_call_template(args, kws):
        return resolve(tuple(types.unliteral(a) for a in args),
                       {k: types.unliteral(v) for k, v in kws.items()})

    dispatcher.get_call_template = get_call_template
    return dispatcher


def _locked_saves(dispatcher):
    """Make the dispatcher's cache writes safe when two processes compile at once.

    numba saves an overload by reading the function's index file, adding the signature with the
    first free data-file number and writing both back, with no lock: two processes saving two
    signatures of one function can lose one entry or, worse, write each other's code under one
    data-file number; and it writes the index before the data, so a reader can briefly find an
    entry whose data file is another's, left from an older version of the source. millsim's
    warm-up (millsim.warmup) compiles in a second process on a cold cache, so every save here
    holds an exclusive lock on the function's index and writes the data first.
    """
    cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
    if fcntl is not None and type(cache_file) is numba.core.caching.IndexDataCacheFile:
        cache_file.__class__ = _LockedIndexDataCacheFile
    return dispatcher


class _LockedIndexDataCacheFile(numba.core.caching.IndexDataCacheFile):
    """numba's index and data files, saved under a lock, data first: a process that reads the
    new index entry always finds its data (numba writes the index first)."""

    def save(self, key, data):
        with open(self._index_path + ".lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                overloads = self._load_index()
                data_name = overloads.get(key)
                if data_name is None:
                    taken = set(overloads.values())
                    data_name = next(name for name in map(self._data_name, itertools.count(1))
                                     if name not in taken)
                self._save_data(data_name, data)
                overloads[key] = data_name
                self._save_index(overloads)
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)
