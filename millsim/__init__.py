"""millsim: CNC milling simulation with an exact embedded mesh Boolean engine."""
import os as _os

# Before numba is imported: typing formats a message for each overload it tries and rejects, and
# with error highlighting on (numba's default, though its colour scheme is "no_color") wraps each
# one in colorama's terminal set-up and tear-down, some 68,000 times in a cold milling start.
_os.environ.setdefault("NUMBA_DISABLE_ERROR_MESSAGE_HIGHLIGHTING", "1")

from millsim.errors import BooleanError, ConfigError, GCodeError, InputError, MillsimError
from millsim.geometry.mesh import Mesh
from millsim.geometry.check import check, check_or_raise
from millsim.tolerance import is_strict, strict, tol

__all__ = ["Mesh", "check", "check_or_raise", "strict", "is_strict", "tol", "MillsimError",
           "InputError", "BooleanError", "GCodeError", "ConfigError"]
__version__ = "0.1.0"
