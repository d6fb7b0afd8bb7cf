"""Shared kernels (millsim.compile.jit, `shared=True`): a kernel calls them through a slot, not a copy of
their code, whether it was compiled in this process or loaded from the cache by a process that
has not loaded its callees yet.

Each check runs in fresh processes with a cache of their own, on a few small kernels written to
a module of the test's own (a slot names its callee by module and qualified name).
"""
import json
import os
import subprocess
import sys
import textwrap

import pytest

KERNELS = textwrap.dedent('''
    import numpy as np

    from millsim.compile.jit import inner, njit


    @njit(shared=True)
    def weighted(a, k):
        s = 0.0
        for x in a:
            s += x * k
        return s, np.arange(3) * k


    @inner(shared=True)
    def _scaled(a, k):
        return a * k


    @njit(shared=True)
    def checked(n):
        if n < 0:
            raise ValueError("negative")
        return n


    @njit
    def caller(a):
        s, r = weighted(a, 2)
        b = _scaled(a, 3.0)
        return s + b.sum() + r.sum()


    @njit
    def calls_checked(n):
        return checked(n) + 1
''')

RUN = textwrap.dedent('''
    import json, sys
    import numpy as np
    import shared_kernels as k
    from millsim.compile import jit

    first = sys.argv[1]
    out = {}
    if first == "caller":  # the caller first: a cached one loads its callees itself
        out["caller"] = k.caller(np.arange(5.0))
        out["checked"] = k.calls_checked(4)
    else:
        out["checked"] = k.calls_checked(4)
        out["caller"] = k.caller(np.arange(5.0))
    try:
        k.calls_checked(-1)
        out["raised"] = None
    except ValueError as error:
        out["raised"] = str(error)
    out["cache_hits"] = sum(k.caller.stats.cache_hits.values())
    cres = next(iter(k.caller.overloads.values()))
    callees = jit.shared_callees(cres.library)
    out["callees"] = sorted(d.py_func.__name__ for d, _ in callees)
    defined = {f.name for f in cres.library._final_module.functions if not f.is_declaration}
    out["copies"] = sorted(d.py_func.__name__ for d, args in callees
                           if d.overloads[args].fndesc.llvm_func_name in defined)
    out["slots"] = sum(1 for slot in jit._slots.values() if slot.value)
    print(json.dumps(out))
''')


def _run(folder, cache, first):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "MILLSIM_WARMUP": "0",
           "PYTHONPATH": os.pathsep.join(filter(None, [str(folder), os.environ.get("PYTHONPATH")]))}
    done = subprocess.run([sys.executable, str(folder / "run.py"), first], env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture
def kernels(tmp_path):
    (tmp_path / "shared_kernels.py").write_text(KERNELS)
    (tmp_path / "run.py").write_text(RUN)
    return tmp_path


def test_shared_calls_compiled_then_loaded(kernels, tmp_path):
    cache = tmp_path / "cache"
    expected = sum(range(5)) * 2 + sum(range(5)) * 3.0 + 3 * 2
    cold = _run(kernels, cache, "caller")
    assert cold["caller"] == expected and cold["checked"] == 5
    assert cold["raised"] == "negative"  # an exception raised in a shared kernel reaches Python
    assert cold["cache_hits"] == 0
    assert cold["callees"] == ["_scaled", "weighted"]
    assert cold["copies"] == []  # the caller's code holds no copy of them
    # a new process loads the caller from the cache before anything else: its slots are filled
    # by loading the callees; then the other way round
    for first in ("caller", "checked"):
        warm = _run(kernels, cache, first)
        assert warm["caller"] == expected and warm["checked"] == 5 and warm["raised"] == "negative"
        assert warm["cache_hits"] == 1
        assert warm["callees"] == ["_scaled", "weighted"]
        assert warm["slots"] >= 3


def test_slot_names_round_trip():
    from numba.core import types

    from millsim.compile import jit
    from millsim.geometry import spatial

    arguments = (types.Array(types.int64, 1, "C"),)
    name = jit.slot_name(spatial.stable_order, arguments)
    assert name.startswith(jit.SLOT_PREFIX)
    assert jit._slot_target(name) == (spatial.stable_order, arguments)
    assert jit.slot_name(spatial.stable_order, (types.pyobject,)) is None  # no JSON form: linked as numba links it
