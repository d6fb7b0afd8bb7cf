"""The error classes of millsim: one base, one class per kind of failure."""


class MillsimError(Exception):
    """Base class of every error millsim raises on purpose."""


class InputError(MillsimError, ValueError):
    """A mesh or an argument handed to millsim is not what it must be."""


class BooleanError(MillsimError, RuntimeError):
    """The Boolean engine failed internally; no broken mesh is returned."""


class FinalCheckError(BooleanError):
    """A run's final workpiece failed its exact check, or the check itself failed, after cut `cut`
    (the last). The workpiece is that of a complete run, fit for a checkpoint."""

    def __init__(self, message: str, cut: int):
        super().__init__(f"the final check of the workpiece (after cut {cut}, the last): {message}")
        self.message = message
        self.cut = cut
        self.line = None


class LimitError(MillsimError):
    """A run stopped at a resource limit (simulation.max_triangles, the machine's memory) after a
    complete cut; carries the cut and the program line. Not bad input and not a bug: the run can
    carry on from its checkpoint with a higher limit or on a bigger machine."""

    def __init__(self, message: str, cut: int, line: int):
        super().__init__(f"cut {cut} (line {line}): {message}")
        self.message = message
        self.cut = cut
        self.line = line


class CheckpointError(MillsimError):
    """A checkpoint cannot be resumed: missing, unreadable, or written for a different job."""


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
