"""A process's first compile or cache load (millsim.compile.jit) answers numba's import-time BLAS
question without importing scipy.linalg, and numba's linear algebra still works after it;
numba's LLVM-lock events are off only while millsim compiles or loads a kernel."""
import importlib.util
import json
import os
import subprocess
import sys
import textwrap

import pytest

PROBE = textwrap.dedent('''
    import json, sys
    import numpy as np
    import numba
    from millsim.compile import jit, tweaks
    from millsim.geometry.check import volume

    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int64)
    v = volume(vertices, faces)   # a millsim kernel: numba's target is set up by now
    linalg_after_kernel = "scipy.linalg" in sys.modules
    import numba.np.arraymath as arraymath

    @numba.njit
    def dot(a, b):
        return np.dot(a, b)

    print(json.dumps({"volume": v, "linalg_after_kernel": linalg_after_kernel,
                      "have_blas": arraymath._HAVE_BLAS,
                      "dot": dot(np.eye(3) * 2.0, np.ones(3)).tolist()}))
''')


def _run(tmp_path, code):
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    done = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(importlib.util.find_spec("scipy") is None, reason="scipy is not installed: numba imports no BLAS")
def test_first_kernel_leaves_scipy_linalg_unimported_and_blas_working(tmp_path):
    result = _run(tmp_path, PROBE)
    assert abs(result["volume"] - 1.0 / 6.0) < 1e-15
    assert result["linalg_after_kernel"] is False
    assert result["have_blas"] is True
    assert result["dot"] == [2.0, 2.0, 2.0]  # typed after the probe: numba imports BLAS as usual


LOCK = textwrap.dedent('''
    import json
    import numpy as np
    import numba
    from millsim.compile import jit, tweaks
    from millsim.geometry.check import volume

    lock = tweaks.QUIET_LLVM_LOCK.lock()
    before = list(lock._cblist)
    seen = []
    with tweaks.compiling():
        seen.append(len(lock._cblist))
        with tweaks.compiling():  # nested: still off, and back only after the outer
            seen.append(len(lock._cblist))
        seen.append(len(lock._cblist))
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int64)
    v = volume(vertices, faces)   # compiled or loaded under the context
    timed = []

    @numba.njit
    def other(x):  # not millsim's: numba's own compile, with its llvm_lock events
        return x + 1

    from numba.core import event
    with event.install_timer("numba:llvm_lock", timed.append):
        other(1)
    print(json.dumps({"before": len(before), "during": seen, "after": lock._cblist == before,
                      "volume": v, "timed": timed}))
''')


def test_numbas_llvm_lock_events_are_off_only_while_millsim_compiles(tmp_path):
    result = _run(tmp_path, LOCK)
    assert result["before"] >= 1            # numba's own callbacks, registered at its import
    assert result["during"] == [0, 0, 0]
    assert result["after"] is True          # the same callbacks, in the same order
    assert abs(result["volume"] - 1.0 / 6.0) < 1e-15
    assert result["timed"] and result["timed"][0] > 0.0
