"""millsim: CNC milling simulation with an exact embedded mesh Boolean engine."""
from millsim.errors import (
    BooleanError,
    ConfigError,
    GCodeError,
    InputError,
    MillsimError,
)
from millsim.geometry.check import check, check_or_raise
from millsim.geometry.mesh import Mesh
from millsim.tolerance import is_strict, strict, tol
from millsim.version import __version__  # noqa: F401 (the package version)

__all__ = ["Mesh", "check", "check_or_raise", "strict", "is_strict", "tol", "MillsimError",
           "InputError", "BooleanError", "GCodeError", "ConfigError", "Simulation", "load_job"]

#: Names loaded on first use: the simulation's modules import every milling kernel.
_LAZY = {"Simulation": "millsim.milling.simulation", "load_job": "millsim.job.config"}


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'millsim' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
