"""Running mean and standard deviation of a data stream (Welford's algorithm)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


class RunningNormalizer:
    """Tracks per-component mean and standard deviation of the vectors it has seen."""

    def __init__(self, size: int, min_std: float = 1e-3) -> None:
        self.size = size
        self.min_std = min_std
        self.count = 0
        self.mean = np.zeros(size)
        self.m2 = np.zeros(size)

    def observe(self, batch: NDArray[np.float64]) -> None:
        """Fold the rows of `batch` (n x size) into the statistics."""
        batch = np.atleast_2d(batch)
        n = batch.shape[0]
        if n == 0:
            return
        if n == 1:  # Welford's one-sample step, the online case
            self.count += 1
            delta = batch[0] - self.mean
            self.mean = self.mean + delta / self.count
            self.m2 = self.m2 + delta * (batch[0] - self.mean)
            return
        batch_mean = batch.mean(axis=0)
        batch_m2 = ((batch - batch_mean) ** 2).sum(axis=0)
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean = self.mean + delta * n / total
        self.m2 = self.m2 + batch_m2 + delta**2 * self.count * n / total
        self.count = total

    def copy(self) -> RunningNormalizer:
        """An independent copy of the statistics."""
        twin = RunningNormalizer(self.size, self.min_std)
        twin.count, twin.mean, twin.m2 = self.count, self.mean.copy(), self.m2.copy()
        return twin

    @property
    def finite(self) -> bool:
        """Whether the mean and m2 are finite numbers (a huge input can overflow them)."""
        return bool(np.isfinite(self.mean).all() and np.isfinite(self.m2).all())

    @property
    def std(self) -> NDArray[np.float64]:
        """Standard deviation, floored at `min_std` (1 before any data)."""
        if self.count < 2:
            return np.ones(self.size)
        return np.maximum(np.sqrt(self.m2 / self.count), self.min_std)

    def state_dict(self) -> dict[str, NDArray[np.float64]]:
        """Everything needed to restore the statistics exactly."""
        return {"count": np.array(self.count), "mean": self.mean.copy(), "m2": self.m2.copy()}

    def load_state_dict(self, state: dict[str, NDArray[np.float64]]) -> None:
        """Restore statistics saved by `state_dict`."""
        self.count = int(state["count"])
        self.mean = np.array(state["mean"], dtype=np.float64)
        self.m2 = np.array(state["m2"], dtype=np.float64)
