import os
import sys

sys.path.insert(0, os.path.dirname(__file__))  # tests/naive.py and friends

import pyvista as pv  # noqa: E402

pv.OFF_SCREEN = True

from hypothesis import settings  # noqa: E402

# Property tests run the same examples on every run and machine (no example database): a CI
# failure is reproducible, and `HYPOTHESIS_PROFILE=random pytest` explores new examples.
settings.register_profile("deterministic", derandomize=True, database=None)
settings.register_profile("random", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))
