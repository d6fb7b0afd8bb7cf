"""The one place numba options are set: every kernel in millsim is decorated with `njit` from here.

fastmath stays off everywhere: the exact predicates rely on IEEE-754 rounding of every operation.
"""
import contextlib
import ctypes
import functools
import hashlib
import importlib
import inspect
import itertools
import json
import os
import platform
import threading
from pathlib import Path

import numba
from llvmlite import binding as llvm_binding
from llvmlite import ir
from numba.core import base as numba_base
from numba.core import cgutils, types
from numba.core import codegen as numba_codegen
from numba.extending import intrinsic

from millsim.compile import tweaks
from millsim.compile.signatures import decode_type, encode_type

try:  # POSIX file locks; elsewhere the cache is written as numba writes it, and no warm-up runs
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

# forceinline is set (off) on every kernel: numba would otherwise pass a caller's `inlined` on to
# the callees it compiles for it
NUMBA_OPTIONS = dict(cache=True, nogil=True, fastmath=False, error_model="numpy", boundscheck=False, _nrt=True,
                     forceinline=False)


#: Marks millsim's compiles and cache loads, with numba's tweaks in force while any runs.
_millsim_compile = tweaks.compiling


def njit(*args, literal=False, shared=False, **kwargs):
    """`numba.njit` with millsim's options; keyword arguments override them.

    literal : compile a separate overload for each constant a calling kernel passes (numba's own
              behaviour), for the few hot helpers whose branches fold on such a constant.
    shared  : other kernels call the one compiled copy of each overload through a pointer
              (`_share`), instead of carrying a copy of its code that LLVM optimises and compiles
              again; for stages and other big functions called a few times per call of their
              callers, never in a hot loop (the call cannot be inlined).
    """
    options = {**NUMBA_OPTIONS, **kwargs}
    if literal and shared:
        raise ValueError("a shared kernel has one overload per argument types: literal=True does not apply")
    if args and callable(args[0]):
        return _prepared(numba.njit(**options)(args[0]), literal, shared)
    decorate = numba.njit(*args, **options)
    return lambda function: _prepared(decorate(function), literal, shared)


def inner(function=None, *, literal=False, shared=False, **options):
    """`njit` for helpers that only other kernels call: numba then builds no wrapper that would
    let Python call them, about a third of their compile time."""
    if function is None:
        return lambda f: inner(f, literal=literal, shared=shared, **options)
    return njit(function, no_cpython_wrapper=True, no_cfunc_wrapper=True, literal=literal, shared=shared,
                **options)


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
    seen after it (a flag between two threads' kernels, millsim.milling.checker)."""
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


@intrinsic
def compare_exchange(typingctx, array, index, expected, value):
    """array[index] = value if it holds `expected`, as one atomic step with acquire-release
    ordering, for an int64 1-D array another thread writes; returns whether it stored. Of two
    threads that try the same exchange, exactly one succeeds (millsim.milling.checker: the thread or the
    main thread takes a posted check)."""
    if not (isinstance(array, types.Array) and array.dtype == types.int64 and array.ndim == 1):
        return None

    def codegen(context, builder, signature, args):
        pointer = _item_pointer(context, builder, signature, args)
        old = context.cast(builder, args[2], signature.args[2], types.int64)
        new = context.cast(builder, args[3], signature.args[3], types.int64)
        outcome = builder.cmpxchg(pointer, old, new, ordering="acq_rel", failordering="acquire")
        return builder.extract_value(outcome, 1)

    return types.boolean(array, index, expected, value), codegen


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


def _prepared(dispatcher, literal, shared=False):
    dispatcher = _package_stamped(_locked_saves(dispatcher if literal else _no_literal_specialization(dispatcher)))
    if shared:
        dispatcher = _shared_calls(dispatcher)
    return _scoped_compiles(_prepared_loads(dispatcher))


def _scoped_compiles(dispatcher):
    """Mark the dispatcher's compiles (and what numba compiles inside them) as millsim's
    (`_module_passes_only`)."""
    compile = dispatcher.compile

    def scoped(signature):
        with _millsim_compile():
            return compile(signature)

    dispatcher.compile = scoped
    return dispatcher


# ----------------------------------------------------------------------------- shared C entries

class _Entry:
    """One function compiled once as a C function and registered under a fixed symbol."""

    def __init__(self, symbol, signature, function):
        self.symbol, self.signature, self.function = symbol, signature, function
        self.compiled = None  # the numba CFunc once built; kept alive, its code is called

    def build(self):
        if self.compiled is not None:
            return
        from numba.core import sigutils
        from numba.core.ccallback import CFunc

        # every option given: built inside another kernel's compile, a CFunc would inherit that
        # kernel's (a leaf's reference counting off, which carray's implementation needs)
        options = {k: v for k, v in NUMBA_OPTIONS.items() if k != "cache"}
        compiled = CFunc(self.function, sigutils.normalize_signature(self.signature), locals={}, options=options)
        compiled.enable_caching()
        _package_stamped(_locked_saves(compiled))
        with _millsim_compile():
            compiled.compile()
        llvm_binding.add_symbol(self.symbol, compiled.address)
        self.compiled = compiled


_entries: list[_Entry] = []
_building = False


def ensure_entries(wait=True) -> bool:
    """Compile (or load from the cache) every `shared_entry` and register its symbol, once per
    process. Kernels whose code calls an entry can only be loaded after that: LLVM resolves the
    symbol when it loads the code, and aborts the process if it is unknown.

    One process at a time builds them, under a lock beside the cache, and the others then load
    them. wait=False returns False at once if another process is building them (the warm-up
    process then compiles other kernels meanwhile); otherwise the result is True."""
    global _building
    if _building or all(entry.compiled is not None for entry in _entries):
        return True  # _building: an entry's own compile loads its callees, which call no entry
    with _entries_lock(wait) as held:
        if not held:
            return False
        _building = True
        try:
            for entry in _entries:
                entry.build()
        finally:
            _building = False
    return True


@contextlib.contextmanager
def _entries_lock(wait):
    if fcntl is None:  # no POSIX locks, and no warm-up process: nobody to wait for
        yield True
        return
    try:
        cache_dir = numba.core.caching.FunctionCache(_entries[0].function)._cache_path
        os.makedirs(cache_dir, exist_ok=True)
        lock = open(os.path.join(cache_dir, "millsim-entries.lock"), "a")
    except OSError:  # nowhere to keep the lock: build them, as if alone
        yield True
        return
    with lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _prepared_loads(dispatcher):
    """Make every load from the cache of this dispatcher's overloads safe to run:

    - before it, `ensure_entries` (only for a load that finds its overload: a kernel compiled
      here builds them when a call to one is typed, so that on a cold cache a process builds
      them only once it reaches one; the warm-up process builds them first, millsim.compile.warmup,
      for the caller to load);
    - after it, the shared kernels the loaded code calls are loaded (or compiled), which fills
      their slots (see "shared kernels" below): a slot still empty would be a call to address 0.
    """
    cache = getattr(dispatcher, "_cache", None)
    load = getattr(cache, "load_overload", None)
    if load is None:
        return dispatcher

    def load_overload(signature, target_context):
        if any(entry.compiled is None for entry in _entries) and _in_cache(cache, signature, target_context):
            ensure_entries()
        cres = load(signature, target_context)
        if cres is not None and _SHARING:
            _fill_slots(dispatcher, cres.library)
        return cres

    cache.load_overload = load_overload
    return dispatcher


def _in_cache(cache, signature, target_context) -> bool:
    try:
        return in_cache(cache, target_context.codegen(), signature)
    except Exception:  # a numba without these internals: assume it is there
        return True


def in_cache(cache, codegen, signature=None) -> bool:
    """Whether numba's cache `cache` (a dispatcher's `_cache`) holds the overload for `signature`
    on this machine, without loading it; with no signature, whether it holds any."""
    index = cache._cache_file._load_index()
    if signature is None:
        return bool(index)
    return cache._index_key(signature, codegen) in index


def shared_entry(symbol, signature):
    """Compile the decorated function once, as the C function `symbol`; return an intrinsic by
    which kernels call it.

    For the exact stages of the predicates: paths of hundreds of instructions that few calls
    take but some forty kernels reach. Called as numba functions, every kernel carries its own
    copy of the whole tree, which LLVM optimises and compiles again: such copies were 82,000 of
    the 387,000 instructions compiled for the milling job, and the cold demo took a fifth less
    without them. A call by symbol is an ordinary call of one compiled copy.

    signature : a numba C signature whose arguments are float64, int64, or CPointer(float64) for
                a (3,) float64 vector: the intrinsic copies the caller's vector (any layout) to
                its stack and passes the copy. The function turns the pointers back into arrays
                (numba.carray).
    """
    def decorate(function):
        entry = _Entry(symbol, signature, function)
        _entries.append(entry)
        c_types = [_c_value_type(t) for t in signature.args]
        c_function = ir.FunctionType(_c_value_type(signature.return_type), c_types)

        def codegen(context, builder, call_signature, args):
            declared = cgutils.get_or_insert_function(builder.module, c_function, symbol)
            values = []
            for want, got, value in zip(signature.args, call_signature.args, args):
                if isinstance(want, types.CPointer):
                    values.append(_vector_copy(context, builder, got, value))
                else:
                    values.append(context.cast(builder, value, got, want))
            return builder.call(declared, values)

        def typer(typingctx, *args):
            if len(args) != len(signature.args):
                return None
            for want, got in zip(signature.args, args):
                if isinstance(want, types.CPointer):
                    if not (isinstance(got, types.Array) and got.ndim == 1 and got.dtype == types.float64):
                        return None
                elif not isinstance(got, (types.Integer, types.Float, types.Boolean)):
                    return None
            ensure_entries()  # the symbols are known before the calling kernel's code is loaded
            if entry.compiled is None:
                raise RuntimeError(f"{symbol}: called from a shared entry's own code, which must call none")
            return numba.core.typing.signature(signature.return_type, *args), codegen

        typer.__name__ = function.__name__
        # numba reads the call's arity from the typer's signature: name each argument
        parameter = functools.partial(inspect.Parameter, kind=inspect.Parameter.POSITIONAL_OR_KEYWORD)
        typer.__signature__ = inspect.Signature([parameter("typingctx")]
                                                + [parameter(f"arg{i}") for i in range(len(signature.args))])
        return intrinsic(typer)

    return decorate


def _c_value_type(t):
    if isinstance(t, types.CPointer):
        return ir.PointerType(ir.DoubleType())
    if t == types.float64:
        return ir.DoubleType()
    if t == types.int64:
        return ir.IntType(64)
    raise TypeError(f"shared_entry: no C form for {t}")


def _vector_copy(context, builder, array_type, value):
    """A pointer to a stack copy of the (3,) vector `value` (any layout)."""
    intp = context.get_value_type(types.intp)
    copy = cgutils.alloca_once(builder, ir.DoubleType(), size=ir.Constant(intp, 3))
    array = context.make_array(array_type)(context, builder, value)
    shape = cgutils.unpack_tuple(builder, array.shape, 1)
    strides = cgutils.unpack_tuple(builder, array.strides, 1)
    for k in range(3):
        index = ir.Constant(intp, k)
        item = cgutils.get_item_pointer2(context, builder, array.data, shape, strides, array_type.layout, [index])
        builder.store(builder.load(item), builder.gep(copy, [index]))
    return copy


# ----------------------------------------------------------------------------- shared kernels
#
# numba compiles a call between kernels by linking the callee's code into the caller's module:
# LLVM optimises and compiles it again there, once per kernel that reaches it. The fused kernels
# (engine._faces_kernel, workpiece._cut_options, the cut check) carried a copy of every stage,
# which are also kernels of their own, and half of the 1.7 MB of machine code a cold start made
# were such copies. A call to a `shared` kernel is instead an indirect call through a slot: a
# pointer-sized global of the process, named after the callee and its argument types
# (`slot_name`), registered with LLVM's symbol table before any code that refers to it is
# loaded (`_register_slots_before_loading`), and filled with the address of the callee's one
# compiled copy when that overload is compiled or loaded (`_share`). A kernel loaded from the
# cache has its callees loaded before it is returned (`_prepared_loads`): its slots are read
# off the code numba loads. Nothing depends on which process compiled which kernel: the names hold no
# per-process numbering, so the two processes of a cold start (millsim.compile.warmup) share them.

SLOT_PREFIX = "millsim.slot."
_slots: dict = {}  # slot name -> its ctypes pointer (kept alive: LLVM code reads it)
_slots_lock = threading.RLock()


def slot_name(dispatcher, argument_types):
    """The slot of `dispatcher`'s overload for these numba argument types, or None when a type
    has no JSON form (that call is then linked as numba links it)."""
    func = dispatcher.py_func
    try:
        key = [func.__module__, func.__qualname__, [encode_type(t) for t in argument_types]]
    except TypeError:
        return None
    return SLOT_PREFIX + json.dumps(key, separators=(",", ":")).encode().hex()


def _slot_target(name):
    """The (dispatcher, argument types) a slot name stands for."""
    module, qualname, arguments = json.loads(bytes.fromhex(name[len(SLOT_PREFIX):]).decode())
    target = importlib.import_module(module)
    for part in qualname.split("."):
        target = getattr(target, part)
    return target, tuple(decode_type(t) for t in arguments)


def _slot(name):
    """The slot named `name`, made (empty) and registered with LLVM on first use."""
    with _slots_lock:
        slot = _slots.get(name)
        if slot is None:
            slot = _slots[name] = ctypes.c_void_p(0)
            llvm_binding.add_symbol(name, ctypes.addressof(slot))
        return slot


def _slot_names(library):
    """The names of the slots a code library's code reads (compiled here or loaded), each once;
    read off its modules when it is finalised, and kept on it."""
    names = getattr(library, "_millsim_slots", None)
    if names is None:
        found = {}
        for module in (getattr(library, "_final_module", None), getattr(library, "_shared_module", None)):
            if module is not None:
                for variable in module.global_variables:
                    name = variable.name
                    if name.startswith(SLOT_PREFIX):
                        found[name] = None
        names = library._millsim_slots = tuple(found)
    return names


def shared_callees(library):
    """The (dispatcher, argument types) of every shared kernel a code library calls."""
    return [_slot_target(name) for name in _slot_names(library)]


def _registering_slots(tweak):
    def _finalize_specific(self):
        for name in _slot_names(self):
            _slot(name)
        tweak.original(self)

    return _finalize_specific


#: The slots a code library's code reads, registered before LLVM loads it (numba's
#: `JITCodeLibrary._finalize_specific`, while a millsim compile or cache load runs), for compiled
#: and cached code alike: LLVM aborts the process on a symbol it cannot resolve.
SLOT_REGISTRATION = tweaks.Replacement(
    "shared-kernel slots", lambda: getattr(numba_codegen, "JITCodeLibrary", None), "_finalize_specific",
    _registering_slots, lambda holder, original: tweaks.parameters_differ(original, ("self",)), switchable=False)
tweaks.ALL.append(SLOT_REGISTRATION)


#: Whether shared calls work with this numba (its internals as millsim knows them); if not,
#: every call is linked as numba links it.
_SHARING = SLOT_REGISTRATION.usable() and hasattr(numba_base, "OverloadSelector")


def _shared_calls(dispatcher):
    """Make the calls other kernels make to this dispatcher go through slots (see above)."""
    if not _SHARING:
        return dispatcher
    add_overload = dispatcher.add_overload

    def add_overload_shared(cres):
        add_overload(cres)
        _share(dispatcher, cres)

    dispatcher.add_overload = add_overload_shared
    return dispatcher


def _share(dispatcher, cres):
    """Fill the overload's slot with its address and make calls from kernels compiled after
    this go through the slot."""
    name = slot_name(dispatcher, cres.signature.args)
    if name is None:
        return
    address = cres.library.get_pointer_to_function(cres.fndesc.llvm_func_name)
    if not address:
        return
    _slot(name).value = address
    implementation = _slot_call(cres.fndesc, name)
    selector = numba_base.OverloadSelector()
    selector.append(implementation, implementation.signature)
    cres.target_context._defns[cres.entry_point] = selector


def _slot_call(fndesc, name):
    """The lowering of a call to the compiled function `fndesc` through the slot `name`: numba's
    own call of a compiled function (numba.core.imputils.user_function), with the callee's
    address read from the slot and no code linked in."""
    from numba.core.imputils import fix_returning_optional, impl_ret_new_ref

    def call(context, builder, signature, args):
        module = builder.module
        try:
            slot = module.get_global(name)
        except KeyError:
            slot = ir.GlobalVariable(module, ir.IntType(8).as_pointer(), name=name)
            slot.linkage = "external"
        function_type = context.call_conv.get_function_type(fndesc.restype, fndesc.argtypes)
        function = builder.bitcast(builder.load(slot), function_type.as_pointer())
        status, value = context.call_conv.call_function(builder, function, fndesc.restype, fndesc.argtypes, args)
        with cgutils.if_unlikely(builder, status.is_error):
            context.call_conv.return_status_propagate(builder, status)
        value = fix_returning_optional(context, builder, signature, status, value)
        return impl_ret_new_ref(context, builder, fndesc.restype, value)

    call.signature = fndesc.argtypes
    call.libs = ()
    return call


def _fill_slots(dispatcher, library):
    """Load (or compile) the shared kernels the code of `library`, an overload of `dispatcher`
    just loaded from the cache, calls through slots still empty."""
    for name in _slot_names(library):
        if not _slot(name).value:
            callee, arguments = _slot_target(name)
            callee.compile(arguments)
            if not _slot(name).value:
                raise RuntimeError(f"{dispatcher.py_func.__qualname__}: its callee "
                                   f"{callee.py_func.__qualname__}{arguments} did not fill its slot")


@functools.lru_cache(maxsize=None)
def package_stamp() -> str:
    """A hash of every module of the millsim package, names and contents."""
    root = Path(__file__).resolve().parents[1]  # the millsim package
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
        # code with shared calls reads slots only a process that shares can register
        cache_file._source_stamp = (cache_file._source_stamp, package_stamp(), "shared" if _SHARING else "linked")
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
    warm-up (millsim.compile.warmup) compiles in a second process on a cold cache, so every save here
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
