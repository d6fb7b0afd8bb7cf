"""millsim: CNC milling simulation with an exact embedded mesh Boolean engine."""
from millsim.errors import BooleanError, ConfigError, GCodeError, InputError, MillsimError
from millsim.geometry.mesh import Mesh
from millsim.geometry.check import check, check_or_raise
from millsim.tolerance import is_strict, strict, tol

__all__ = ["Mesh", "check", "check_or_raise", "strict", "is_strict", "tol", "MillsimError",
           "InputError", "BooleanError", "GCodeError", "ConfigError"]
__version__ = "0.1.0"
