import os
import sys

sys.path.insert(0, os.path.dirname(__file__))  # tests/naive.py and friends

import pyvista as pv  # noqa: E402

pv.OFF_SCREEN = True
