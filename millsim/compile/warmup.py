"""Cold-start warm-up: on an empty numba cache, a second process compiles half of the kernels.

A fresh install has to compile every kernel the first Boolean (or the first milling job) calls,
about a minute on one core. The kernels are independent units of numba's cache, so a second
process can compile some of them while the first compiles the others, and each loads from the
cache what the other has saved. `compile_plan.json` lists, per entry point, the kernels it
compiles with their signatures (those it calls from Python, in the order it first calls them,
marked `top`, and the kernels those call: a kernel that fuses many stages, such as
`engine._faces_kernel`, compiles them inside its own compile, and the warm-up process can
compile them beside it), and an
order for the warm-up process, chosen so that the caller finds in the cache what it needs late
(recorded by `python -m millsim.job.record_plan` from cold runs: it measures each kernel's own
compile time and what it links in, and searches the order on a simulation of the two
processes). On a cold cache `start(name)` launches `python -m millsim.compile.warmup name`, which
compiles the plan in that order, skipping what is cached already. The calling process does
nothing different; it just finds kernels in the cache. Cache writes are made safe for two
processes by millsim.compile.jit.

MILLSIM_WARMUP=0 turns it off. Nothing here changes a result: at worst a kernel is compiled twice.
"""
from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from millsim.compile.signatures import decode_type

PLAN_FILE = Path(__file__).with_name("compile_plan.json")
CHILD_ENV = "MILLSIM_WARMUP_CHILD"
SWITCH_ENV = "MILLSIM_WARMUP"

_started: set[str] = set()
_processes: list = []  # the warm-up processes started, kept so that they are not collected while running


def load_plan(name: str) -> tuple[list[tuple[object, tuple]], list[int]]:
    """(dispatcher, signature) for each kernel of the plan `name`, in the entry point's order,
    and the order the warm-up process compiles them in (indices into the first)."""
    with open(PLAN_FILE) as f:
        plan = json.load(f)["plans"][name]
    out = []
    for entry in plan["kernels"]:
        module, _, qualname = entry["function"].partition(":")
        dispatcher = getattr(importlib.import_module(module), qualname)
        out.append((dispatcher, tuple(decode_type(x) for x in entry["signature"])))
    return out, plan["warmup_order"]


def is_cached(dispatcher, signature=None) -> bool:
    """Whether numba's cache holds this overload for this machine (without loading it); with no
    signature, whether it holds any of the dispatcher's."""
    from millsim.compile.jit import in_cache

    return in_cache(dispatcher._cache, dispatcher.targetctx.codegen(), signature)


# ----------------------------------------------------------------------------- the two sides

#: The kernels that fuse stages (`fused_ready`) are looked for in the cache this often (s) at most.
FUSED_CHECK_SECONDS = 1.0
_fusing = True  # False while a plan's recording runs the stages one by one
_next_check: dict[int, float] = {}  # per fused kernel held back, when the cache is looked at next


def fused_ready(dispatcher) -> bool:
    """Whether a caller takes `dispatcher`, a kernel fusing stages it could run one by one with
    the same result (engine._faces_kernel, workpiece._cut_options), now: yes once it is compiled
    in this process or cached; not while this process's warm-up process runs and has not cached
    it yet. Compiling it here would hold the caller up on its callees in a row (some 80 for the
    Boolean's), while the stages compile as separate kernels that the two processes share; the
    warm-up process compiles the fused kernel too, after them, and the caller takes it then."""
    if not _fusing:
        return False
    if dispatcher.overloads or not any(p.poll() is None for p in _processes):
        return True
    now = time.monotonic()
    if now < _next_check.get(id(dispatcher), 0.0):
        return False
    _next_check[id(dispatcher)] = now + FUSED_CHECK_SECONDS
    try:
        return is_cached(dispatcher)
    except Exception:  # a numba without these internals: compile it here
        return True


def start(name: str) -> subprocess.Popen | None:
    """Launch the warm-up process for the entry point `name` if the cache is cold; else nothing.

    Called by the entry points (millsim.boolean's operations, Simulation) after their input is
    validated, once per process and name. Never raises: warm-up is an optimisation only.
    """
    if name in _started or os.environ.get(CHILD_ENV) or os.environ.get(SWITCH_ENV, "1") == "0":
        return None
    _started.add(name)
    try:
        import numba

        from millsim.compile import jit

        if jit.fcntl is None or numba.config.DISABLE_JIT or cores() < 2:
            return None  # one core: a second compiling process would only take turns with this one
        kernels, order = load_plan(name)
        first = [kernels[k] for k in order[:len(order) // 2]]
        if sum(not is_cached(d, s) for d, s in first) * 2 <= len(first):
            return None  # warm, or mostly: the caller's own compiles are few
        package_parent = str(Path(__file__).resolve().parents[2])  # the folder holding millsim
        env = {**os.environ, CHILD_ENV: "1",
               "PYTHONPATH": os.pathsep.join(filter(None, [package_parent, os.environ.get("PYTHONPATH")]))}
        # -P: not the working directory first on the path, where another copy of millsim (a
        # clone, beside an installed one) would compile into its own cache, not this one's
        process = subprocess.Popen([sys.executable, "-P", "-m", "millsim.compile.warmup", name], env=env,
                                   stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL, start_new_session=True)
        _processes.append(process)
        return process
    except Exception:  # a missing or stale plan, a numba without these internals: no warm-up
        return None


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def compile_warmup(name: str, log=None) -> int:
    """The warm-up process's work: compile the plan's kernels in its warm-up order, skipping
    those already cached (the caller got there first). Returns the number compiled.

    One warm-up per cache and plan at a time: when several processes start cold together (a
    parallel test run), the warm-ups after the first return at once.
    """
    from millsim.compile.jit import ensure_entries, fcntl

    compiled = 0
    t0 = time.perf_counter()
    kernels, order = load_plan(name)
    with open(lock_path(name, kernels), "a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return 0  # another warm-up of this plan is running
        # first, unless the caller is building them: it loads no kernel that calls one before
        ensure_entries(wait=False)
        for k in order:
            compiled += _compile_one(*kernels[k], log, t0)
    return compiled


def lock_path(name: str, kernels) -> str:
    """The file whose lock a warm-up of plan `name` holds while it runs, beside the cache of the
    plan's kernels (`load_plan(name)[0]`); its folder is made if missing."""
    cache_dir = kernels[0][0]._cache._cache_path
    os.makedirs(cache_dir, exist_ok=True)
    return os.path.join(cache_dir, f"millsim-warmup-{name}.lock")


def _compile_one(dispatcher, signature, log, t0) -> int:
    if is_cached(dispatcher, signature):
        return 0
    t = time.perf_counter()
    dispatcher.compile(signature)
    if log is not None:
        print(f"{time.perf_counter() - t0:7.2f} {time.perf_counter() - t:6.2f} "
              f"{dispatcher.py_func.__module__}.{dispatcher.py_func.__qualname__}", file=log, flush=True)
    return 1


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) == 1 and not argv[0].startswith("-"):
        log_path = os.environ.get("MILLSIM_WARMUP_LOG")  # for measuring the warm-up's timeline
        if log_path:
            with open(log_path, "w") as log:
                compile_warmup(argv[0], log)
        else:
            compile_warmup(argv[0])
        return 0
    print("usage: python -m millsim.compile.warmup PLAN   (boolean | simulate; "
          "python -m millsim.job.record_plan records the plans)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    # run as millsim.compile.warmup, not as __main__: the kernels' modules import
    # millsim.compile.warmup, whose state must be this module's
    from millsim.compile.warmup import main as module_main

    sys.exit(module_main())
