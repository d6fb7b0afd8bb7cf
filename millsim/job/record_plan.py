"""Recording the compile plans (millsim/compile/compile_plan.json) that the cold-start warm-up
follows (millsim.compile.warmup): `python -m millsim.job.record_plan [boolean | simulate]`.

Each plan is recorded in a fresh process with an empty numba cache, by running its workload (one
Boolean of two boxes; the demo job) and listening to numba's compile events: which kernels are
compiled, what each links in, and each one's own compile time. An order for the warm-up process
is then searched on a simulation of the two processes. Recording runs Booleans and jobs, so it
lives in the layer that runs them, not beside the warm-up.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from millsim.compile import warmup
from millsim.compile.signatures import encode_type
from millsim.files import write_atomic

PLAN_FILE = warmup.PLAN_FILE


def _workload_boolean():
    from millsim.boolean import difference
    from millsim.geometry.mesh import Mesh

    difference(Mesh.box([0, 0, 0], [1, 1, 1]), Mesh.box([0.5, 0.5, 0.5], [1.5, 1.5, 1.5]))


def _workload_simulate():
    from millsim.job.config import load_job
    from millsim.milling.simulation import Simulation

    job = Path(__file__).resolve().parents[2] / "configs" / "demo.yaml"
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

    from millsim.compile.jit import shared_callees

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

    event.register("numba:compile", Listener())
    warmup._fusing = False  # first the stages one by one, as a caller beside its warm-up process runs them
    try:
        WORKLOADS[name]()
    finally:
        warmup._fusing = True
    staged = len(compiled)
    WORKLOADS[name]()  # then the fused kernels (`fused_ready`), which the warm-up process compiles

    index = {}  # id of an overload's code library -> its position in `compiled`
    for i, (dispatcher, signature, _, _) in enumerate(compiled):
        cres = dispatcher.overloads.get(signature)
        if cres is not None:
            index[id(cres.library)] = i

    def callees(library):
        # the libraries linked in, and those of the shared kernels it calls (millsim.compile.jit: their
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
            env = {**os.environ, "NUMBA_CACHE_DIR": tmp, warmup.SWITCH_ENV: "0"}
            out = os.path.join(tmp, "plan.json")
            subprocess.run([sys.executable, "-m", "millsim.job.record_plan", "--record-one", name, out],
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
                "recorded_by": "python -m millsim.job.record_plan", "plans": plans}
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
    if argv[:1] == ["--record-one"]:
        entries = _record_one(argv[1])
        with open(argv[2], "w") as f:
            json.dump(entries, f)
        return 0
    unknown = [name for name in argv if name not in WORKLOADS]
    if unknown:
        print(f"usage: python -m millsim.job.record_plan [{' | '.join(WORKLOADS)}]...", file=sys.stderr)
        return 2
    record(tuple(argv) or tuple(WORKLOADS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
