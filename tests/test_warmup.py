"""The cold-start warm-up (millsim.compile.warmup) and the locked cache saves it relies on (millsim.compile.jit)."""
import contextlib
import json
import os
import subprocess
import sys
import textwrap
import time
import types as pytypes
from pathlib import Path

import numpy as np
import pytest
from numba.core import types

from millsim.compile import jit, signatures, tweaks, warmup
from millsim.job import record_plan

pytestmark = pytest.mark.skipif(jit.fcntl is None, reason="no POSIX file locks: no warm-up")

ROOT = Path(__file__).resolve().parent.parent


def _env(**extra):
    path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    return {**os.environ, "PYTHONPATH": path, **extra}


def test_type_codec_round_trip():
    samples = [types.int64, types.float64, types.boolean, types.uint64,
               types.Array(types.float64, 2, "C"), types.Array(types.int64, 1, "A", readonly=True),
               types.Array(types.boolean, 1, "C"), types.Array(types.int32, 3, "F"),
               types.UniTuple(types.int64, 3), types.Tuple([types.int64, types.float64]),
               types.IntegerLiteral(3), types.BooleanLiteral(True)]
    for t in samples:
        assert signatures.decode_type(json.loads(json.dumps(signatures.encode_type(t)))) == t
    with pytest.raises(TypeError):
        signatures.encode_type(types.unicode_type)


@pytest.mark.parametrize("name", sorted(record_plan.WORKLOADS))
def test_plan_is_current(name):
    """Every kernel of the plan exists and the workload still compiles it with that signature
    (a renamed kernel or a changed signature would make the warm-up compile the wrong thing):
    re-record with `python -m millsim.job.record_plan`."""
    kernels, order = warmup.load_plan(name)
    assert kernels
    assert len(set(order)) == len(order) and all(0 <= k < len(kernels) for k in order)
    with open(warmup.PLAN_FILE) as f:
        top = [entry["top"] for entry in json.load(f)["plans"][name]["kernels"]]
    assert any(top)
    record_plan.WORKLOADS[name]()
    for process in warmup._processes:  # on a cold cache, the fused kernels are the warm-up process's
        process.wait(timeout=600)
    # loaded or compiled in this process, or cached by a compile of its caller (a kernel only
    # kernels call; in a warm process the stages the fused kernels call)
    stale = [f"{d.py_func.__module__}.{d.py_func.__qualname__}{s}" for d, s in kernels
             if s not in d.overloads and not warmup.is_cached(d, s)]
    assert not stale


def test_simulation_of_two_processes():
    # four independent kernels of 1 s: alone 4 s; the warm-up taking the last two halves it
    entries = [{"links": [i]} for i in range(4)]
    costs = [1.0] * 4
    assert record_plan.simulate_two(entries, costs, []) == (4.0, 0.0)
    caller, other = record_plan.simulate_two(entries, costs, [3, 2], load=0.0)
    assert (caller, other) == (2.0, 2.0)
    # a helper (node 0, 2 s) both kernels link in: both processes compile it at once, so the
    # warm-up saves the caller only the second kernel's own second
    entries = [{"links": [1, 0]}, {"links": [2, 0]}]
    costs = [2.0, 1.0, 1.0]
    assert record_plan.simulate_two(entries, costs, [], load=0.0)[0] == 4.0
    assert record_plan.simulate_two(entries, costs, [1], load=0.0)[0] == 3.0
    order = record_plan.best_child_order([{"links": [i]} for i in range(10)], [1.0] * 10, rounds=2000)
    assert record_plan.simulate_two([{"links": [i]} for i in range(10)], [1.0] * 10, order)[0] <= 5.2


def test_cache_saves_wait_for_the_lock(tmp_path):
    """A save holds the function's index lock: while another process holds it, a compile in a
    fresh process cannot finish; once released, both signatures are in the index and load."""
    (tmp_path / "locked_kernel.py").write_text(textwrap.dedent("""
        import sys
        from millsim.compile.jit import njit

        @njit
        def twice(x):
            return 2 * x

        if __name__ == "__main__":
            print(twice._cache._cache_file._index_path, flush=True)
            print(twice(float(sys.argv[1])) if "." in sys.argv[1] else twice(int(sys.argv[1])), flush=True)
            print(len(twice.stats.cache_misses), flush=True)
    """))
    env = _env(NUMBA_CACHE_DIR=str(tmp_path / "cache"), MILLSIM_WARMUP="0")
    env["PYTHONPATH"] = str(tmp_path) + os.pathsep + env["PYTHONPATH"]
    run = [sys.executable, str(tmp_path / "locked_kernel.py")]
    first = subprocess.run(run + ["3"], env=env, capture_output=True, text=True, check=True).stdout.split()
    index, value = first[0], first[1]
    assert value == "6"
    with open(index + ".lock", "a") as lock:
        jit.fcntl.flock(lock, jit.fcntl.LOCK_EX)
        blocked = subprocess.Popen(run + ["1.5"], env=env, stdout=subprocess.PIPE, text=True)
        assert blocked.stdout.readline().strip() == index  # imported and running
        time.sleep(3.0)  # a scalar kernel compiles in well under a second
        assert blocked.poll() is None, "the save did not wait for the lock"
        jit.fcntl.flock(lock, jit.fcntl.LOCK_UN)
    out, _ = blocked.communicate(timeout=60)
    assert out.split()[0] == "3.0"
    for arg, expected in (("3", "6"), ("1.5", "3.0")):  # both overloads load, none compiles
        _, value, misses = subprocess.run(run + [arg], env=env, capture_output=True, text=True,
                                          check=True).stdout.split()
        assert (value, misses) == (expected, "0")


def test_cached_code_goes_stale_with_any_module(tmp_path):
    """A kernel's cache entries carry the hash of the whole package: its machine code holds its
    callees' code, often from other modules, so a change anywhere must recompile it."""
    import shutil

    shutil.copytree(ROOT / "millsim", tmp_path / "millsim", ignore=shutil.ignore_patterns("__pycache__"))
    script = ("from millsim.compile.jit import package_stamp\n"
              "from millsim.engine import triangulate\n"
              "print(package_stamp(), triangulate.side_registry._cache._cache_file._source_stamp[1])")
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def stamps():
        return subprocess.run([sys.executable, "-c", script], env=env, cwd=tmp_path, capture_output=True,
                              text=True, check=True).stdout.split()

    before = stamps()
    assert before[0] == before[1]
    with open(tmp_path / "millsim" / "geometry" / "predicates.py", "a") as f:
        f.write("# a change in a callee's module\n")
    after = stamps()
    assert after[0] == after[1] and after[0] != before[0]


def test_cold_start_with_warmup(tmp_path):
    """From an empty cache the first Boolean (with the warm-up process beside it) gives the same
    mesh as always, and the next process loads every kernel from the cache."""
    script = textwrap.dedent("""
        import sys
        from numba.core import event
        compiled = []
        class Listener(event.Listener):
            def on_start(self, ev): pass
            def on_end(self, ev):
                if ev.data["dispatcher"].py_func.__module__.startswith("millsim"):
                    compiled.append(ev.data["dispatcher"].py_func.__qualname__)
        event.register("numba:compile", Listener())
        from millsim.compile import warmup
        from millsim.boolean import difference
        from millsim.geometry.mesh import Mesh
        import millsim
        r = difference(Mesh.box([0, 0, 0], [1, 1, 1]), Mesh.box([0.5, 0.5, 0.5], [1.5, 1.5, 1.5]))
        child = warmup.start("boolean")  # already started by the difference: None
        print(len(r.faces), repr(r.volume), millsim.check(r).is_valid, len(compiled), child)
    """)
    env = _env(NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    cold = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                          check=True, timeout=600).stdout.split()
    assert cold[:3] == ["24", "0.875", "True"] and int(cold[3]) > 0 and cold[4] == "None"
    # the warm-up process may still be compiling the kernels the caller did not need
    deadline = time.time() + 300
    while time.time() < deadline and subprocess.run(["pgrep", "-f", "millsim.compile.warmup boolean"],
                                                    capture_output=True).returncode == 0:
        time.sleep(0.5)
    warm = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                          check=True, timeout=600).stdout.split()
    assert warm[:3] == cold[:3]
    assert warm[3] == "0", "a kernel was compiled again in a warm process"


@contextlib.contextmanager
def _a_warmup_running(name):
    """Hold the lock a running warm-up of plan `name` holds."""
    with open(warmup.lock_path(name, warmup.load_plan(name)[0]), "a") as lock:
        jit.fcntl.flock(lock, jit.fcntl.LOCK_EX)
        try:
            yield
        finally:
            jit.fcntl.flock(lock, jit.fcntl.LOCK_UN)


def _as_if_cold(monkeypatch, cores):
    """`warmup.start` as on a cold cache with `cores` cores, in a process that has started none."""
    monkeypatch.setattr(warmup, "cores", lambda: cores)
    monkeypatch.setattr(warmup, "_started", set())
    monkeypatch.setattr(warmup, "is_cached", lambda *args: False)
    monkeypatch.delenv(warmup.SWITCH_ENV, raising=False)
    monkeypatch.delenv(warmup.CHILD_ENV, raising=False)


def test_one_warmup_per_cache_at_a_time(monkeypatch):
    """While a warm-up of a plan holds its lock, another returns at once without compiling."""
    def no_compile(*args):
        raise AssertionError("a second warm-up went on")

    monkeypatch.setattr(warmup, "is_cached", no_compile)
    with _a_warmup_running("boolean"):
        assert warmup.compile_warmup("boolean") == 0
    with pytest.raises(AssertionError, match="went on"):  # free again: it would compile
        warmup.compile_warmup("boolean")


def test_no_warmup_on_one_core(monkeypatch):
    """With one core the two processes would only take turns: no second process."""
    _as_if_cold(monkeypatch, cores=1)

    def no_process(*args, **kwargs):
        raise AssertionError("a warm-up process was started")

    monkeypatch.setattr(warmup.subprocess, "Popen", no_process)
    assert warmup.start("boolean") is None
    # and with two it would start one (Popen replaced: its call is the proof)
    monkeypatch.setattr(warmup, "cores", lambda: 2)
    started = []
    monkeypatch.setattr(warmup.subprocess, "Popen", lambda *a, **k: started.append(a) or "process")
    assert warmup.start("simulate") == "process" and started


def test_the_warmup_process_imports_this_millsim(monkeypatch, tmp_path):
    """The warm-up process compiles into this package's cache even when the working directory
    holds another copy of millsim (a clone beside an installed one): `python -m` would put it
    first on the path."""
    _as_if_cold(monkeypatch, cores=2)
    launched = []
    monkeypatch.setattr(warmup, "subprocess", pytypes.SimpleNamespace(
        DEVNULL=subprocess.DEVNULL, Popen=lambda args, **kw: launched.append((args, kw)) or "process"))
    assert warmup.start("boolean") == "process"
    (args, options), = launched
    decoy = tmp_path / "millsim"
    decoy.mkdir()
    marker = tmp_path / "decoy-ran"
    (decoy / "__init__.py").write_text("")
    (decoy / "warmup.py").write_text(f"open({str(marker)!r}, 'w').close()\n")
    with _a_warmup_running("boolean"):  # the real warm-up then returns at once
        run = subprocess.run(args, env=options["env"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert not marker.exists()


def test_plan_file_is_in_its_written_form():
    """The plan file reads as JSON and is exactly what `--record` writes (one kernel a line)."""
    text = warmup.PLAN_FILE.read_text()
    document = json.loads(text)
    assert record_plan.plan_text(document) == text
    assert json.loads(record_plan.plan_text(document)) == document


def test_target_config_values_as_numba_builds_them():
    """jit's faster `TargetConfig.values` gives numba's dict, the same items in the same order,
    for flags with options set and left at their defaults, and keeps equality and hashing."""
    from numba.core.compiler import Flags

    flags = Flags()
    flags.nrt = True
    flags.fastmath = False
    flags.error_model = "numpy"
    other = Flags(flags)
    for f in (Flags(), flags, other):
        want = {name: getattr(f, name) for name in f.options}
        assert list(f.values().items()) == list(want.items())
    assert flags == other and hash(flags) == hash(other) and flags != Flags()
    other.boundscheck = True
    assert flags != other


def test_call_types_are_asked_once_per_key_inside_millsim_compiles(monkeypatch):
    """Inside a millsim compile numba's templates type each (function, argument types, flags)
    once and the answer is given again, with its implementation key; the kernel types and
    computes as numba's own compile of the same function, which never meets the memo; a call that
    fails to type is asked again (and fails again)."""
    import numba
    from numba.core.errors import TypingError
    from numba.core.targetconfig import ConfigStack

    jit.njit(lambda x: x + 1, cache=False)(1)  # the process's first compile sets up more
    asked = []

    def counting(self, context, args, kws):
        asked.append((self, tuple(args), tuple(sorted(kws.items())), ConfigStack.top_or_none()))
        return numba_get_call_type(self, context, args, kws)

    numba_get_call_type = tweaks.TYPING_MEMO.original
    monkeypatch.setattr(tweaks.TYPING_MEMO, "original", counting)
    monkeypatch.setattr(tweaks, "_call_types", {})

    def body(a, i):
        return a[i] + a[i + 1] + a[i] * a[i + 1] + a[i] - a[i + 1] + np.empty(3).size

    ours = jit.njit(body, cache=False)
    theirs = numba.njit(cache=False)(body)
    a = np.array([3.0, 1.0, 2.5, -4.0])
    assert ours(a, 1) == body(a, 1)
    mine = list(asked)
    assert mine and len(set(mine)) == len(mine)  # each key asked once in our compile
    assert theirs(a, 1) == body(a, 1)
    (ours_sig, ours_cres), = ours.overloads.items()
    (theirs_sig, theirs_cres), = theirs.overloads.items()
    assert ours_sig == theirs_sig
    assert ({k: v for k, v in ours_cres.type_annotation.typemap.items()}
            == {k: v for k, v in theirs_cres.type_annotation.typemap.items()})
    # numba's own compile types through numba's function: the memo is not even in place then
    assert len(asked) == len(mine)
    assert not tweaks.compiling_millsim()

    def wrong(a):
        return a + "text"

    for _ in range(2):
        before = len(asked)
        with pytest.raises(TypingError):
            jit.njit(wrong, cache=False)(a)
        assert len(asked) > before  # asked again: failures are not kept


def test_millsim_kernels_skip_numbas_per_function_passes(monkeypatch):
    """A kernel compiled through millsim.compile.jit, with what numba compiles inside its compile, goes
    without numba's per-function -O3 pass (the module pass optimises it); other numba code in the
    process keeps it (the replacement is not in place then); both compute the same."""
    import numba

    ran = []

    def counting(library, module):
        ran.append(library.name)

    assert tweaks.MODULE_PASSES.usable()  # checked now: the check sets `original` at first use
    monkeypatch.setattr(tweaks.MODULE_PASSES, "original", counting)

    def body(a):
        return np.sort(a)[::-1].sum() * 2.0 + a.max()

    ours = jit.njit(body, cache=False)
    theirs = numba.njit(cache=False)(body)
    a = np.array([3.0, 1.0, 2.5, -4.0])
    assert ours(a) == body(a)
    assert ran == [] and not tweaks.compiling_millsim()
    # outside millsim's compiles numba's own pass is in place, and the replacement defers to it
    assert numba.core.codegen.CPUCodeLibrary._optimize_functions is tweaks.MODULE_PASSES.numba
    tweaks.MODULE_PASSES.replacement(pytypes.SimpleNamespace(name="other"), None)
    assert ran == ["other"]
    assert theirs(a) == body(a)


def test_one_process_builds_the_shared_entries_at_a_time(tmp_path):
    """While another process holds the entries' lock, `ensure_entries(wait=False)` returns False
    at once (the warm-up process then compiles other kernels); `ensure_entries()` waits for it
    and then builds (or loads) them."""
    holder = textwrap.dedent("""
        import fcntl, os, sys, time, numba.core.caching
        from millsim.compile import jit, tweaks
        from millsim.geometry import predicates
        cache_dir = numba.core.caching.FunctionCache(jit._entries[0].function)._cache_path
        os.makedirs(cache_dir, exist_ok=True)
        with open(os.path.join(cache_dir, "millsim-entries.lock"), "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            print("held", flush=True)
            time.sleep(3)
        """)
    waiter = textwrap.dedent("""
        import time
        from millsim.compile import jit, tweaks
        from millsim.geometry import predicates
        t = time.monotonic()
        free = jit.ensure_entries(wait=False)
        quick = time.monotonic() - t
        built = jit.ensure_entries()
        print(free, quick < 1.0, built, all(e.compiled is not None for e in jit._entries))
        """)
    env = _env(NUMBA_CACHE_DIR=str(tmp_path))
    first = subprocess.Popen([sys.executable, "-c", holder], env=env, stdout=subprocess.PIPE, text=True)
    assert first.stdout.readline().strip() == "held"
    second = subprocess.run([sys.executable, "-c", waiter], env=env, capture_output=True, text=True, timeout=600)
    first.wait(timeout=60)
    assert second.returncode == 0, second.stderr[-2000:]
    assert second.stdout.split() == ["False", "True", "True", "True"]
