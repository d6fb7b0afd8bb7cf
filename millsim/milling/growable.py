"""Growable arrays with amortised O(1) append: the workpiece keeps its vertices, faces and
their boxes in them (doubling capacity; millsim.milling.limits guards the next doubling)."""
from __future__ import annotations

import numpy as np


class _Grow:
    """A growable array with amortised O(1) append."""

    def __init__(self, data: np.ndarray):
        self.n = len(data)
        self.data = np.empty((max(16, 2 * len(data)),) + data.shape[1:], dtype=data.dtype)
        self.data[:self.n] = data

    def extend(self, rows) -> int:
        """Append rows; returns the index of the first."""
        k = len(rows)
        self._room(k)
        self.data[self.n:self.n + k] = rows
        self.n += k
        return self.n - k

    def extend_with(self, k: int, value) -> None:
        """Append k rows equal to `value`."""
        self._room(k)
        self.data[self.n:self.n + k] = value
        self.n += k

    def _room(self, k: int) -> None:
        """Grow the storage (doubling) so that k more rows fit."""
        if self.n + k > len(self.data):
            grown = np.empty((max(2 * len(self.data), self.n + k),) + self.data.shape[1:], dtype=self.data.dtype)
            grown[:self.n] = self.data[:self.n]
            self.data = grown

    @property
    def view(self) -> np.ndarray:
        return self.data[:self.n]
