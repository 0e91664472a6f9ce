"""First-order optimisers for flat weight vectors (the online learning of section 2.1)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

MAX_GRADIENT = 1e150
"""Gradients at or above this magnitude are refused: their square would overflow."""


class Optimizer:
    """Turns a gradient into a weight step; keeps its own state for exact save and load."""

    def __init__(self, size: int, learning_rate: float) -> None:
        self.learning_rate = learning_rate
        self.size = size

    def step(self, theta: NDArray[np.float64], grad: NDArray[np.float64]) -> bool:
        """Update `theta` in place and return True; a gradient that is not finite, or whose
        square overflows, is refused (False) and changes nothing, so that no overflowing
        loss can leave NaN in the weights or the optimiser's moments."""
        if not np.abs(grad).max(initial=0.0) < MAX_GRADIENT:  # NaN fails the comparison too
            return False
        self._apply(theta, grad)
        return True

    def _apply(self, theta: NDArray[np.float64], grad: NDArray[np.float64]) -> None:
        raise NotImplementedError

    def state_dict(self) -> dict[str, NDArray[np.float64]]:
        """The optimiser's internal state."""
        raise NotImplementedError

    def load_state_dict(self, state: dict[str, NDArray[np.float64]]) -> None:
        """Restore a state saved by `state_dict`."""
        raise NotImplementedError


class Momentum(Optimizer):
    """Stochastic gradient descent with (heavy-ball) momentum."""

    def __init__(self, size: int, learning_rate: float, momentum: float = 0.9) -> None:
        super().__init__(size, learning_rate)
        self.momentum = momentum
        self.velocity = np.zeros(size)

    def _apply(self, theta: NDArray[np.float64], grad: NDArray[np.float64]) -> None:
        self.velocity *= self.momentum
        self.velocity -= self.learning_rate * grad
        theta += self.velocity

    def state_dict(self) -> dict[str, NDArray[np.float64]]:
        return {"velocity": self.velocity.copy()}

    def load_state_dict(self, state: dict[str, NDArray[np.float64]]) -> None:
        self.velocity = np.array(state["velocity"], dtype=np.float64)


class Adam(Optimizer):
    """Adam (Kingma and Ba, 2015) with bias correction."""

    def __init__(
        self, size: int, learning_rate: float, beta1: float = 0.9, beta2: float = 0.999
    ) -> None:
        super().__init__(size, learning_rate)
        self.beta1, self.beta2, self.eps = beta1, beta2, 1e-8
        self.m = np.zeros(size)
        self.v = np.zeros(size)
        self.t = 0

    def _apply(self, theta: NDArray[np.float64], grad: NDArray[np.float64]) -> None:
        self.t += 1
        self.m *= self.beta1
        self.m += (1 - self.beta1) * grad
        self.v *= self.beta2
        self.v += (1 - self.beta2) * grad * grad
        step = self.learning_rate / (1 - self.beta1**self.t)
        denominator = np.sqrt(self.v / (1 - self.beta2**self.t))
        denominator += self.eps
        theta -= step * self.m / denominator

    def state_dict(self) -> dict[str, NDArray[np.float64]]:
        return {"m": self.m.copy(), "v": self.v.copy(), "t": np.array(self.t)}

    def load_state_dict(self, state: dict[str, NDArray[np.float64]]) -> None:
        self.m = np.array(state["m"], dtype=np.float64)
        self.v = np.array(state["v"], dtype=np.float64)
        self.t = int(state["t"])


def make_optimizer(name: str, size: int, learning_rate: float) -> Optimizer:
    """Build the optimiser called `name` ("adam" or "momentum")."""
    return Adam(size, learning_rate) if name == "adam" else Momentum(size, learning_rate)
