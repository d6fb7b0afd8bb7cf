"""The error classes of millsim: one base, one class per kind of failure."""


class MillsimError(Exception):
    """Base class of every error millsim raises on purpose."""


class InputError(MillsimError, ValueError):
    """A mesh or an argument handed to millsim is not what it must be."""


class BooleanError(MillsimError, RuntimeError):
    """The Boolean engine failed internally; no broken mesh is returned."""


class GCodeError(MillsimError):
    """A G-code program cannot be interpreted; carries the file and the line."""

    def __init__(self, message: str, file: str | None = None, line: int | None = None):
        self.message = message
        self.file = file
        self.line = line
        where = f"{file or '<gcode>'}:{line}" if line is not None else (file or "<gcode>")
        super().__init__(f"{where}: {message}")


class ConfigError(MillsimError):
    """A job file is invalid; carries the file and the key path."""

    def __init__(self, message: str, file: str | None = None, key: str | None = None):
        self.message = message
        self.file = file
        self.key = key
        parts = [p for p in (file, key) if p]
        super().__init__(": ".join(parts + [message]))
