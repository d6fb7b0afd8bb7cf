"""Writing a file so that no reader ever finds half of it."""
import os
from typing import Callable, TextIO


def write_atomic(path: str, write: Callable[[TextIO], None]) -> None:
    """Write a text file through `write(handle)` into a temporary name, then rename it into place.

    The temporary name is `.name.tmpPID` beside `path` (millsim.job.cli clears ones a killed run left).
    """
    tmp = os.path.join(os.path.dirname(path), f".{os.path.basename(path)}.tmp{os.getpid()}")
    try:
        with open(tmp, "w", encoding="utf-8", newline="") as handle:
            write(handle)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
