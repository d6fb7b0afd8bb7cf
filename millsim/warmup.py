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
(recorded by `python -m millsim.warmup --record` from cold runs: it measures each kernel's own
compile time and what it links in, and searches the order on a simulation of the two
processes). On a cold cache `start(name)` launches `python -m millsim.warmup name`, which
compiles the plan in that order, skipping what is cached already. The calling process does
nothing different; it just finds kernels in the cache. Cache writes are made safe for two
processes by millsim.jit.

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

import numpy as np

from millsim.files import write_atomic

PLAN_FILE = Path(__file__).with_name("compile_plan.json")
CHILD_ENV = "MILLSIM_WARMUP_CHILD"
SWITCH_ENV = "MILLSIM_WARMUP"

_started: set[str] = set()
_processes: list = []  # the warm-up processes started, kept so that they are not collected while running


# ----------------------------------------------------------------------------- signatures as JSON

def encode_type(t) -> object:
    """A numba argument type as JSON: "float64", ["array", "int64", 2, "C", readonly], ["literal", 3], ..."""
    from numba.core import types

    if isinstance(t, types.IntegerLiteral):  # a constant's own overload (jit.njit's literal helpers)
        return ["literal", int(t.literal_value)]
    if isinstance(t, types.BooleanLiteral):
        return ["literal", bool(t.literal_value)]
    if isinstance(t, types.Array):
        return ["array", str(np.dtype(str(t.dtype))), t.ndim, t.layout, not t.mutable]
    if isinstance(t, types.UniTuple):
        return ["unituple", encode_type(t.dtype), t.count]
    if isinstance(t, types.Tuple):
        return ["tuple", [encode_type(x) for x in t.types]]
    if isinstance(t, (types.Integer, types.Float, types.Boolean)) and not isinstance(t, types.Literal):
        return str(np.dtype(str(t)))
    raise TypeError(f"no JSON form for numba type {t!r}")


def decode_type(x):
    """The inverse of encode_type."""
    import numba
    from numba.core import types

    if isinstance(x, str):
        return numba.from_dtype(np.dtype(x))
    kind = x[0]
    if kind == "literal":
        return types.BooleanLiteral(x[1]) if isinstance(x[1], bool) else types.IntegerLiteral(x[1])
    if kind == "array":
        return types.Array(numba.from_dtype(np.dtype(x[1])), x[2], x[3], readonly=x[4])
    if kind == "unituple":
        return types.UniTuple(decode_type(x[1]), x[2])
    if kind == "tuple":
        return types.Tuple([decode_type(y) for y in x[1]])
    raise ValueError(f"unknown type kind {kind!r} in {PLAN_FILE.name}")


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
    from millsim.jit import in_cache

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
        from millsim import jit

        if jit.fcntl is None or numba.config.DISABLE_JIT or cores() < 2:
            return None  # one core: a second compiling process would only take turns with this one
        kernels, order = load_plan(name)
        first = [kernels[k] for k in order[:len(order) // 2]]
        if sum(not is_cached(d, s) for d, s in first) * 2 <= len(first):
            return None  # warm, or mostly: the caller's own compiles are few
        package_parent = str(Path(__file__).resolve().parent.parent)
        env = {**os.environ, CHILD_ENV: "1",
               "PYTHONPATH": os.pathsep.join(filter(None, [package_parent, os.environ.get("PYTHONPATH")]))}
        # -P: not the working directory first on the path, where another copy of millsim (a
        # clone, beside an installed one) would compile into its own cache, not this one's
        process = subprocess.Popen([sys.executable, "-P", "-m", "millsim.warmup", name], env=env,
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
    from millsim.jit import ensure_entries, fcntl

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


# ----------------------------------------------------------------------------- recording the plans

def _workload_boolean():
    from millsim.boolean import difference
    from millsim.geometry.mesh import Mesh

    difference(Mesh.box([0, 0, 0], [1, 1, 1]), Mesh.box([0.5, 0.5, 0.5], [1.5, 1.5, 1.5]))


def _workload_simulate():
    from millsim.config import load_job
    from millsim.sim import Simulation

    job = Path(__file__).resolve().parent.parent / "configs" / "demo.yaml"
    if not job.exists():
        raise SystemExit(f"{job}: the demo job is needed to record the simulate plan (run from a clone)")
    Simulation(load_job(str(job))).run()


WORKLOADS = {"boolean": _workload_boolean, "simulate": _workload_simulate}


def _record_one(name: str) -> dict:
    """Run one workload in this (cold) process; its kernels, their callees and compile times.

    The workload runs twice: with the stages one by one, as a cold caller beside its warm-up
    process runs them (`fused_ready`), then with the kernels that fuse them, which the warm-up
    process compiles ("fused": the caller compiles none of them).

    Returns {"entries": [...], "costs": [...]}: millsim's kernels in the order their compiles
    ended, each with the indices of the overloads it links in (its own first, then every callee,
    transitively, in the order they were compiled) and whether Python calls it ("top": the
    others are compiled inside their callers' compiles, and the warm-up process may compile them
    first); and each overload's own compile seconds (callees excluded).
    """
    from numba.core import event

    from millsim.jit import shared_callees

    compiled = []  # (dispatcher, signature, own seconds, called from Python), as compiles end

    class Listener(event.Listener):
        def __init__(self):
            self.stack = []

        def on_start(self, ev):
            self.stack.append([time.perf_counter(), 0.0])

        def on_end(self, ev):
            started, callees = self.stack.pop()
            seconds = time.perf_counter() - started
            if self.stack:
                self.stack[-1][1] += seconds
            compiled.append((ev.data["dispatcher"], tuple(ev.data["args"]), seconds - callees,
                             not self.stack))

    global _fusing
    event.register("numba:compile", Listener())
    _fusing = False  # first the stages one by one, as a caller beside its warm-up process runs them
    try:
        WORKLOADS[name]()
    finally:
        _fusing = True
    staged = len(compiled)
    WORKLOADS[name]()  # then the fused kernels (`fused_ready`), which the warm-up process compiles

    index = {}  # id of an overload's code library -> its position in `compiled`
    for i, (dispatcher, signature, _, _) in enumerate(compiled):
        cres = dispatcher.overloads.get(signature)
        if cres is not None:
            index[id(cres.library)] = i

    def callees(library):
        # the libraries linked in, and those of the shared kernels it calls (millsim.jit: their
        # code is not linked in, but they are compiled, or loaded, before it)
        out = list(library._linking_libraries)
        for dispatcher, arguments in shared_callees(library):
            cres = dispatcher.overloads.get(arguments)
            if cres is not None:
                out.append(cres.library)
        return out

    def linked(library, found):
        for lib in callees(library):
            i = index.get(id(lib))
            if i is None:
                linked(lib, found)
            elif i not in found:
                found.add(i)
                linked(lib, found)
        return found

    entries = []
    for i, (dispatcher, signature, _, top) in enumerate(compiled):
        func = dispatcher.py_func
        if not func.__module__.startswith("millsim"):
            continue
        try:
            encoded = [encode_type(t) for t in signature]
        except TypeError:  # an argument type no plan needs yet: compiled by its callers
            continue
        closure = linked(dispatcher.overloads[signature].library, set()) - {i}
        entries.append({"function": f"{func.__module__}:{func.__qualname__}", "signature": encoded,
                        "links": [i] + sorted(closure), "top": top and i < staged, "fused": i >= staged})
    return {"entries": entries, "costs": [round(c[2], 3) for c in compiled]}


def simulate_two(entries, costs, child_order, load=0.01) -> tuple[float, float]:
    """Estimated finish times (caller, warm-up) of a cold start with the warm-up order given.

    The caller compiles the entries Python calls (`top`, the default) in order, the warm-up
    process `child_order` (indices into entries); each entry is its overloads, callees first in
    the order they were compiled, and the two processes go on overload by overload (a fused
    kernel compiles dozens of callees, which the other process can take meanwhile). An
    overload costs its own seconds unless the other process has saved it by then (then `load`,
    once per process); both pay when they compile it at once.
    """
    queues = [[node for e in entries if e.get("top", True) for node in e["links"][1:] + e["links"][:1]],
              [node for k in child_order for node in entries[k]["links"][1:] + entries[k]["links"][:1]]]
    done = {}  # overload -> time it is in the cache
    have = (set(), set())  # overloads each process has compiled or loaded
    clock = [0.0, 0.0]
    position = [0, 0]
    while position[0] < len(queues[0]):
        side = 0 if clock[0] <= clock[1] or position[1] >= len(queues[1]) else 1
        node = queues[side][position[side]]
        position[side] += 1
        if node in have[side]:
            continue
        have[side].add(node)
        if done.get(node, float("inf")) <= clock[side]:
            clock[side] += load
        else:
            clock[side] += costs[node]
            done[node] = min(done.get(node, float("inf")), clock[side])
    return clock[0], clock[1]


def best_child_order(entries, costs, rounds=4000, seed=0) -> list[int]:
    """A warm-up order that makes the caller finish early (local search on simulate_two)."""
    import random

    rng = random.Random(seed)
    order = list(range(len(entries)))[::-1]
    best = simulate_two(entries, costs, order)[0]
    for _ in range(rounds):
        trial = order[:]
        i, j = rng.randrange(len(trial)), rng.randrange(len(trial))
        trial.insert(j, trial.pop(i))
        if rng.random() < 0.3 and len(trial) > 1:
            trial.pop(rng.randrange(len(trial)))  # leave one to the caller
        finish = simulate_two(entries, costs, trial)[0]
        if finish <= best:
            order, best = trial, finish
    return order


def record(names=tuple(WORKLOADS)) -> dict:
    """Record every plan, each in a fresh process with an empty cache; writes PLAN_FILE."""
    import tempfile

    import numba

    plans = {}
    for name in names:
        with tempfile.TemporaryDirectory() as tmp:
            env = {**os.environ, "NUMBA_CACHE_DIR": tmp, SWITCH_ENV: "0"}
            out = os.path.join(tmp, "plan.json")
            subprocess.run([sys.executable, "-m", "millsim.warmup", "--record-one", name, out],
                           env=env, check=True)
            with open(out) as f:
                recorded = json.load(f)
        entries, costs = recorded["entries"], recorded["costs"]
        order = best_child_order(entries, costs)
        order += [k for k, e in enumerate(entries) if e["fused"] and k not in order]  # the caller compiles none
        alone = simulate_two(entries, costs, [])[0]
        two = simulate_two(entries, costs, order)
        plans[name] = {"kernels": [{"function": e["function"], "signature": e["signature"], "top": e["top"]}
                                   for e in entries],
                       "warmup_order": order,
                       "estimate_seconds": {"one_process": round(alone, 1), "two_processes": round(two[0], 1)}}
        print(f"{name}: {len(entries)} kernels, {alone:.1f} s compiling alone, "
              f"{two[0]:.1f} s with the warm-up ({two[1]:.1f} s in the warm-up process)", file=sys.stderr)
    document = {"numba": numba.__version__,
                "recorded_by": "python -m millsim.warmup --record", "plans": plans}
    write_atomic(str(PLAN_FILE), lambda f: f.write(plan_text(document)))
    return document


def plan_text(document: dict) -> str:
    """The plan file's text: JSON with one kernel a line, so that a re-recording diffs legibly."""
    lines = ["{", f' "numba": {json.dumps(document["numba"])},',
             f' "recorded_by": {json.dumps(document["recorded_by"])},', ' "plans": {']
    names = list(document["plans"])
    for n, name in enumerate(names):
        plan = document["plans"][name]
        lines.append(f'  {json.dumps(name)}: {{')
        lines.append('   "kernels": [')
        kernels = [json.dumps(k) for k in plan["kernels"]]
        lines += [f"    {k}," for k in kernels[:-1]] + [f"    {k}" for k in kernels[-1:]]
        lines.append('   ],')
        lines.append(f'   "warmup_order": {json.dumps(plan["warmup_order"])},')
        lines.append(f'   "estimate_seconds": {json.dumps(plan["estimate_seconds"])}')
        lines.append('  }' + ("," if n + 1 < len(names) else ""))
    return "\n".join(lines + [" }", "}"]) + "\n"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--record"]:
        record(tuple(argv[1:]) or tuple(WORKLOADS))
        return 0
    if argv[:1] == ["--record-one"]:
        entries = _record_one(argv[1])
        with open(argv[2], "w") as f:
            json.dump(entries, f)
        return 0
    if len(argv) == 1 and argv[0] in WORKLOADS:
        log_path = os.environ.get("MILLSIM_WARMUP_LOG")  # for measuring the warm-up's timeline
        if log_path:
            with open(log_path, "w") as log:
                compile_warmup(argv[0], log)
        else:
            compile_warmup(argv[0])
        return 0
    print("usage: python -m millsim.warmup (boolean | simulate | --record [names])", file=sys.stderr)
    return 2


if __name__ == "__main__":
    # run as millsim.warmup, not as __main__: the kernels' modules import millsim.warmup, whose
    # state (_fusing, while recording) must be this module's
    from millsim.warmup import main as module_main

    sys.exit(module_main())
