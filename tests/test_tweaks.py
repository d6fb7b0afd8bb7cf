"""numba stays numba outside millsim's compiles (millsim.compile.tweaks): importing millsim changes
nothing in numba; the tweaks are in force only while a millsim compile or cache load runs; each
one whose internals differ stays off; MILLSIM_NUMBA_TWEAKS=0 turns them all off and gives the
same meshes, byte for byte."""
import json
import os
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(code, tmp_path, **env):
    full = {**os.environ, **env}
    full["PYTHONPATH"] = os.pathsep.join(p for p in (ROOT, os.environ.get("PYTHONPATH")) if p)
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=full, cwd=tmp_path,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


NUMBA_AS_NUMBA = '''
    import json
    import numba.core.targetconfig as targetconfig
    import numba.core.types.functions as functions
    import numba.core.codegen as codegen
    import numba.np.linalg as linalg
    numba_defines = (targetconfig.TargetConfig.values, functions.BaseFunction.get_call_type,
                     codegen.CPUCodeLibrary._optimize_functions, codegen.JITCodeLibrary._finalize_specific,
                     linalg.ensure_blas, functions._termcolor)

    def as_numba():
        now = (targetconfig.TargetConfig.values, functions.BaseFunction.get_call_type,
               codegen.CPUCodeLibrary._optimize_functions, codegen.JITCodeLibrary._finalize_specific,
               linalg.ensure_blas, functions._termcolor)
        return [a is b for a, b in zip(now, numba_defines)]

    import millsim
    import millsim.boolean as mb
    from millsim.compile import tweaks
    after_import = as_numba()
    seen = []
    original = tweaks.compiling

    a = millsim.Mesh.box((0, 0, 0), (2, 2, 2))
    b = millsim.Mesh.box((1, 1, 1), (3, 3, 3))
    result = mb.difference(a, b)
    print(json.dumps({"after_import": after_import, "after_boolean": as_numba(),
                      "volume": float(result.volume), "faces": len(result.faces),
                      "valid": millsim.check(result).is_valid,
                      "usable": [t.name for t in tweaks.ALL if t.usable()],
                      "in_force_after": tweaks.in_force()}))
'''


@pytest.mark.parametrize("switch", ["0", "1"])
def test_import_and_a_boolean_leave_numba_as_numba_defines_it(tmp_path, switch):
    result = _run(NUMBA_AS_NUMBA, tmp_path, MILLSIM_NUMBA_TWEAKS=switch)
    assert all(result["after_import"]), result
    assert all(result["after_boolean"]), result
    assert result["in_force_after"] == []
    assert result["volume"] == 7.0 and result["faces"] > 0 and result["valid"]
    if switch == "1":  # this numba is the one the tweaks were written for: all of them hold
        assert set(result["usable"]) >= {"target-config values", "typing memo", "module passes only",
                                         "quiet LLVM lock", "BLAS probe", "plain error messages"}


def test_tweaks_are_in_force_only_inside_a_millsim_compile():
    import numba.core.types.functions as functions

    from millsim.compile import tweaks

    numba_defines = functions.BaseFunction.get_call_type
    assert tweaks.in_force() == [] and not tweaks.compiling_millsim()
    with tweaks.compiling():
        inside = tweaks.in_force()
        with tweaks.compiling():  # nested: the same, taken back only after the outer one
            assert tweaks.in_force() == inside
        assert tweaks.compiling_millsim()
        if tweaks.enabled() and tweaks.TYPING_MEMO.usable():
            assert functions.BaseFunction.get_call_type is not numba_defines
    assert tweaks.in_force() == [] and not tweaks.compiling_millsim()
    assert functions.BaseFunction.get_call_type is numba_defines


def test_a_tweak_whose_numba_differs_stays_off(caplog):
    """A check that fails at first use leaves the change off, with a debug line saying why."""
    import logging

    from millsim.compile import tweaks

    class Holder:
        @staticmethod
        def function(a, b, c):  # numba's function as the tweak does not expect it
            return a

    tweak = tweaks.Replacement("test tweak", lambda: Holder, "function", lambda t: (lambda a: a),
                               lambda holder, original: tweaks.parameters_differ(original, ("a",)))
    with caplog.at_level(logging.DEBUG, logger="millsim.compile"):
        assert not tweak.usable()
    assert "test tweak" in caplog.text and "differs" in caplog.text
    missing = tweaks.Replacement("missing", lambda: Holder, "no_such_function", lambda t: None)
    assert not missing.usable()


JOB = '''
    import hashlib, json, os
    import numpy as np
    import millsim
    import millsim.boolean as mb
    from millsim import Simulation, load_job
    import dataclasses

    def digest(mesh):
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
        return h.hexdigest()

    a = millsim.Mesh.box((0, 0, 0), (2, 2, 2))
    c, s = np.cos(0.3), np.sin(0.3)
    b = millsim.Mesh(millsim.Mesh.box((0.5, 0.5, 0.5), (2.5, 2.5, 2.5)).vertices @ np.array(
        [[c, -s, 0], [s, c, 0], [0, 0, 1]]).T, millsim.Mesh.box((0, 0, 0), (1, 1, 1)).faces)
    boolean = digest(mb.difference(a, b))
    job = load_job(os.path.join({root!r}, "configs", "demo.yaml"))
    job = dataclasses.replace(job, simulation=dataclasses.replace(job.simulation, max_cuts=12))
    sim = Simulation(job)
    sim.run()
    print(json.dumps({{"boolean": boolean, "job": digest(sim.workpiece.mesh())}}))
'''


def test_the_same_meshes_with_and_without_the_tweaks(tmp_path):
    """A Boolean and a short milling job, with the tweaks (the suite's cache, compiled with them)
    and without them (a fresh process on an empty cache of its own, so that it loads none of the
    other's code and compiles every kernel as stock numba does): byte for byte the same meshes."""
    code = JOB.format(root=ROOT)
    with_tweaks = _run(code, tmp_path, MILLSIM_NUMBA_TWEAKS="1")
    cache = tmp_path / "cache"
    cache.mkdir()
    without = _run(code, tmp_path, MILLSIM_NUMBA_TWEAKS="0", NUMBA_CACHE_DIR=str(cache))
    assert without == with_tweaks
