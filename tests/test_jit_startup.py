"""A process's first compile or cache load (millsim.jit) answers numba's import-time BLAS
question without importing scipy.linalg, and numba's linear algebra still works after it."""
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
    from millsim import jit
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
