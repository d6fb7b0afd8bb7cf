"""Changes to numba's own behaviour that make millsim's compiles faster, in force only while a
millsim compile or cache load runs.

numba is left as numba defines it: importing millsim changes nothing in it. Each change here is
put in place when the first millsim compile or cache load of the moment begins (`compiling`, which
millsim.compile.jit wraps around every compile of its kernels) and taken back when the last one
ends; the replaced functions act only for the thread that is compiling millsim's kernels and pass
every other call to numba's own. Before its first use each change checks the running numba's
internals against what it relies on; where they differ it stays off (numba's own behaviour) and
says why in a debug-level log line (logger "millsim.compile"). `MILLSIM_NUMBA_TWEAKS=0` in the
environment turns them all off. None changes a result: the kernels compute the same, bit for
bit, with or without them (tests/test_tweaks.py).

The changes, each measured on a cold milling start (the demo job):

- target-config values: `TargetConfig.values` from the class's defaults, not through every
  option's property (typing calls it about 700,000 times: the compiler flags key each
  overload's cached implementation);
- typing memo: a call of a builtin or numpy function typed once per (function, context, target,
  argument types, keywords, flags) and the answer given again with the implementation key it
  left (26,541 typings for 682 distinct questions);
- module passes only: numba's per-function -O3 pass left out, the module pass doing that work
  with more in view (a cold compile 88 s against 102 s, the same machine code speed);
- quiet LLVM lock: numba's "numba:llvm_lock" event callbacks off llvmlite's lock (a warm start's
  cache loads make some 22,000 LLVM calls, each an event through numba's listeners);
- BLAS probe: numba's import-time BLAS check answered by whether scipy's cython_blas module is
  installed, without importing scipy.linalg (0.3 to 0.5 s of a warm start);
- plain error messages: typing's rejected-overload messages formatted without colorama's
  terminal set-up and tear-down (some 68,000 times in a cold start).

Beside them, millsim's shared kernels need their slots registered before LLVM loads code that
reads them (`SLOT_REGISTRATION`, installed by millsim.compile.jit): scoped the same way and
checked the same way, but not switched off by MILLSIM_NUMBA_TWEAKS, since code compiled with
shared calls cannot load without it (the shared kernels are millsim's own mechanism; a numba
whose internals differ gets every call linked as numba links it).
"""
from __future__ import annotations

import contextlib
import importlib
import importlib.machinery
import importlib.util
import inspect
import logging
import os
import sys
import threading
from collections.abc import Mapping
from pathlib import Path

log = logging.getLogger("millsim.compile")

SWITCH_ENV = "MILLSIM_NUMBA_TWEAKS"


def enabled() -> bool:
    """Whether the tweaks may be used in this process (MILLSIM_NUMBA_TWEAKS, read once)."""
    global _enabled
    if _enabled is None:
        _enabled = os.environ.get(SWITCH_ENV, "1").strip().lower() not in ("0", "false", "no", "off")
    return _enabled


_enabled = None

# ----------------------------------------------------------------------------- the scope

#: Per thread: how many millsim compiles or cache loads are in progress (nested: a kernel's
#: compile compiles its callees inside it).
_thread = threading.local()
_scope = {"depth": 0, "installed": []}
_scope_lock = threading.RLock()


def compiling_millsim() -> bool:
    """Whether this thread is inside a millsim compile or cache load."""
    return getattr(_thread, "depth", 0) > 0


@contextlib.contextmanager
def compiling():
    """Mark a millsim compile or cache load in this thread, with the tweaks in force while any
    such compile runs in the process."""
    _thread.depth = getattr(_thread, "depth", 0) + 1
    with _scope_lock:
        _scope["depth"] += 1
        if _scope["depth"] == 1:
            _scope["installed"] = [t for t in _active() if t.install()]
    try:
        yield
    finally:
        with _scope_lock:
            _scope["depth"] -= 1
            if _scope["depth"] == 0:
                for tweak in reversed(_scope["installed"]):
                    tweak.remove()
                _scope["installed"] = []
        _thread.depth -= 1


def _active():
    return [t for t in ALL if (enabled() or not t.switchable) and t.usable()]


def in_force() -> list[str]:
    """The names of the tweaks in force now (none outside millsim's compiles)."""
    with _scope_lock:
        return [t.name for t in _scope["installed"]]


# ----------------------------------------------------------------------------- one change

class Tweak:
    """One change to numba: `install` puts it in place (True if it did), `remove` takes it back.

    name       : what it is called in the log
    switchable : off with MILLSIM_NUMBA_TWEAKS=0
    check      : () -> None when numba's internals are as the change expects, else the reason
    """

    def __init__(self, name, check, switchable=True):
        self.name, self._check, self.switchable = name, check, switchable
        self._usable = None

    def usable(self) -> bool:
        """Checked once, at first use; a failed check leaves the change off for the process."""
        if self._usable is None:
            try:
                reason = self._check()
            except Exception as exc:  # numba without what the check reads
                reason = f"{type(exc).__name__}: {exc}"
            if reason is not None:
                log.debug("numba tweak %r off: numba %s differs: %s", self.name, _numba_version(), reason)
            self._usable = reason is None
        return self._usable

    def install(self) -> bool:
        raise NotImplementedError

    def remove(self) -> None:
        raise NotImplementedError


class Replacement(Tweak):
    """A function of numba's (`attribute` of the object `holder()` gives) replaced while in force.

    make : (tweak) -> the replacement; it calls numba's function as `tweak.original`, which a
           test may wrap (`numba` keeps what numba defines, and `remove` puts that back)
    """

    def __init__(self, name, holder, attribute, make, check=None, switchable=True):
        super().__init__(name, self._checked, switchable)
        self._holder, self.attribute, self._make, self._extra_check = holder, attribute, make, check
        self.holder = self.numba = self.original = self.replacement = None

    def _checked(self):
        holder = self._holder()
        if holder is None:
            return "not found"
        original = getattr(holder, self.attribute, None)
        if original is None:
            return f"{getattr(holder, '__name__', holder)}.{self.attribute} not found"
        self.holder, self.numba, self.original = holder, original, original
        # a class's inherited function is replaced on the class and then deleted from it again
        self.own = not isinstance(holder, type) or self.attribute in holder.__dict__
        reason = self._extra_check(holder, original) if self._extra_check is not None else None
        if reason is None:
            self.replacement = self._make(self)
        return reason

    def install(self) -> bool:
        setattr(self.holder, self.attribute, self.replacement)
        return True

    def remove(self) -> None:
        if self.own:
            setattr(self.holder, self.attribute, self.numba)
        else:
            delattr(self.holder, self.attribute)


def _numba_version() -> str:
    numba = sys.modules.get("numba")
    return getattr(numba, "__version__", "?")


def parameters_differ(function, expected):
    """None when `function` takes exactly the parameters `expected`, else the reason."""
    names = list(inspect.signature(function).parameters)
    if names != list(expected):
        return f"{function.__qualname__} takes ({', '.join(names)}), not ({', '.join(expected)})"
    return None


def _attribute(dotted):
    """The object at a dotted path (a module, then attributes), or None."""
    module, _, name = dotted.rpartition(".")
    try:
        return getattr(importlib.import_module(module), name, None)
    except ImportError:
        return None


# ----------------------------------------------------------------------------- target-config values

def _fast_values(tweak):
    defaults = {}
    numba_values = tweak.original

    def values(self):
        if not compiling_millsim():
            return numba_values(self)
        kind = type(self)
        base = defaults.get(kind)
        if base is None:
            base = defaults[kind] = {name: option.default for name, option in kind.options.items()}
        out = dict(base)
        out.update(self._values)
        return out

    return values


def _check_values(holder, original):
    from numba.core.compiler import Flags

    flags = Flags()
    flags.nrt = True
    flags.boundscheck = not flags.boundscheck
    if not isinstance(getattr(Flags, "options", None), Mapping) or not isinstance(getattr(flags, "_values", None), dict):
        return "TargetConfig keeps no options dict and _values"
    if any(not hasattr(option, "default") for option in Flags.options.values()):
        return "an option has no default"
    expected = original(flags)
    base = {name: option.default for name, option in Flags.options.items()}
    base.update(flags._values)
    if list(base.items()) != list(expected.items()):
        return "values() is not the defaults updated with the options set"
    return None


TARGET_CONFIG_VALUES = Replacement("target-config values", lambda: _attribute("numba.core.targetconfig.TargetConfig"),
                                   "values", _fast_values, _check_values)


# ----------------------------------------------------------------------------- typing memo

_call_types = {}


def _remembered(tweak):
    from numba.core.target_extension import get_local_target
    from numba.core.targetconfig import ConfigStack

    def get_call_type(self, context, args, kws):
        if not compiling_millsim():
            return tweak.original(self, context, args, kws)
        try:
            key = (self, context, get_local_target(context), tuple(args), tuple(sorted(kws.items())),
                   ConfigStack.top_or_none())
            answer = _call_types.get(key)
        except TypeError:  # an unhashable argument type
            return tweak.original(self, context, args, kws)
        if answer is not None:
            signature, impl_key = answer
            self._impl_keys[signature.args] = impl_key
            return signature
        signature = tweak.original(self, context, args, kws)
        if signature is not None:
            _call_types[key] = signature, self._impl_keys[signature.args]
        return signature

    return get_call_type


def _check_call_type(holder, original):
    from numba.core import targetconfig
    from numba.core.target_extension import get_local_target  # noqa: F401 (must exist)

    if not hasattr(targetconfig.ConfigStack, "top_or_none"):
        return "no ConfigStack.top_or_none"
    reason = parameters_differ(original, ("self", "context", "args", "kws"))
    if reason is not None:
        return reason
    try:
        source = inspect.getsource(original)
    except (OSError, TypeError):
        return "its source cannot be read to see where it keeps implementation keys"
    if "_impl_keys[" not in source:
        return "it keeps no implementation keys in self._impl_keys"
    return None


TYPING_MEMO = Replacement("typing memo", lambda: _attribute("numba.core.types.functions.BaseFunction"),
                          "get_call_type", _remembered, _check_call_type)


# ----------------------------------------------------------------------------- module passes only

def _module_passes(tweak):
    def _optimize_functions(self, ll_module):
        if not compiling_millsim():
            tweak.original(self, ll_module)

    return _optimize_functions


MODULE_PASSES = Replacement("module passes only", lambda: _attribute("numba.core.codegen.CPUCodeLibrary"),
                            "_optimize_functions", _module_passes,
                            lambda holder, original: parameters_differ(original, ("self", "ll_module")))


# ----------------------------------------------------------------------------- quiet LLVM lock

class _QuietLock(Tweak):
    """numba's callbacks taken off llvmlite's lock (its `_cblist`) while in force, put back after
    in the same order. The compile metadata's llvm_lock time of millsim's kernels reads 0."""

    def __init__(self):
        super().__init__("quiet LLVM lock", self._check_lock)
        self.saved = []

    @staticmethod
    def lock():
        from llvmlite import binding

        return getattr(getattr(getattr(binding, "ffi", None), "lib", None), "_lock", None)

    def _check_lock(self):
        if not isinstance(getattr(self.lock(), "_cblist", None), list):
            return "llvmlite's lock keeps no callback list"
        return None

    def install(self) -> bool:
        callbacks = self.lock()._cblist
        self.saved = list(callbacks)
        callbacks.clear()
        return True

    def remove(self) -> None:
        self.lock()._cblist[:0] = self.saved
        self.saved = []


QUIET_LLVM_LOCK = _QuietLock()


# ----------------------------------------------------------------------------- BLAS probe

def _blas_probe(tweak):
    def ensure_blas():
        arraymath = sys.modules.get("numba.np.arraymath")
        if arraymath is None or hasattr(arraymath, "_HAVE_BLAS"):
            return tweak.original()
        if not cython_blas_installed():  # arraymath's check at its import
            raise ImportError("scipy 0.16+ is required for linear algebra")

    return ensure_blas


def cython_blas_installed() -> bool:
    """Whether scipy.linalg.cython_blas is installed, found without importing scipy.linalg."""
    if "scipy.linalg.cython_blas" in sys.modules:
        return True
    try:
        spec = importlib.util.find_spec("scipy")  # a top-level package: found, not imported
    except (ImportError, ValueError):
        return False
    for folder in (spec.submodule_search_locations or ()) if spec is not None else ():
        if any((Path(folder) / "linalg" / f"cython_blas{suffix}").is_file()
               for suffix in importlib.machinery.EXTENSION_SUFFIXES):
            return True
    return False


def _check_blas(holder, original):
    return parameters_differ(original, ())


BLAS_PROBE = Replacement("BLAS probe", lambda: importlib.import_module("numba.np.linalg"), "ensure_blas",
                         _blas_probe, _check_blas)


# ----------------------------------------------------------------------------- plain error messages

class _Plain:
    """numba's colour scheme with no colour: each method gives its message back."""

    def code(self, msg):
        return msg

    errmsg = filename = indicate = highlight = reset = code


_SCHEMES = ("numba.core.types.functions", "numba.core.typeinfer")


class _PlainMessages(Tweak):
    """The colour schemes typing formats its messages with (`_termcolor` of the modules in
    _SCHEMES) replaced by a plain one while in force."""

    def __init__(self):
        super().__init__("plain error messages", self._check_schemes)
        self.saved = {}

    def _check_schemes(self):
        for name in _SCHEMES:
            scheme = getattr(importlib.import_module(name), "_termcolor", None)
            missing = [m for m in ("code", "errmsg", "filename", "indicate", "highlight", "reset")
                       if not callable(getattr(scheme, m, None))]
            if missing:
                return f"{name}._termcolor has no {', '.join(missing)}"
        return None

    def install(self) -> bool:
        plain = _Plain()
        for name in _SCHEMES:
            module = sys.modules[name]
            self.saved[name] = module._termcolor
            module._termcolor = plain
        return True

    def remove(self) -> None:
        for name, scheme in self.saved.items():
            sys.modules[name]._termcolor = scheme
        self.saved = {}


PLAIN_MESSAGES = _PlainMessages()

#: Every change, in the order they are put in place (taken back in the reverse order). The shared
#: kernels' slot registration is appended by millsim.compile.jit.
ALL: list[Tweak] = [TARGET_CONFIG_VALUES, TYPING_MEMO, MODULE_PASSES, QUIET_LLVM_LOCK, BLAS_PROBE, PLAIN_MESSAGES]
