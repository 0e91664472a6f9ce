"""First-order optimisers for flat weight vectors (the online learning of section 2.1).

Each optimiser steps in numpy (`step`) and as a CasADi graph (`graph_step`), operation for
operation alike, so that a compiled kernel that fuses several learning steps computes what
as many numpy steps would, bit for bit. Its state (`STATE`) and settings (`settings`) are
that graph's inputs.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

MAX_GRADIENT = 1e150
"""Gradients at or above this magnitude are refused: their square would overflow."""


class Optimizer:
    """Turns a gradient into a weight step; keeps its own state for exact save and load."""

    STATE: tuple[str, ...] = ()
    """The state's attributes, in `graph_step`'s order (each a vector of `size`, or a scalar)."""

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

    def settings(self) -> NDArray[np.float64]:
        """The step's settings as the vector `graph_step` takes."""
        raise NotImplementedError

    @staticmethod
    def graph_step(theta: ca.MX, grad: ca.MX, state: list[ca.MX], settings: ca.MX):
        """`_apply` as CasADi expressions: (new theta, new state), with the same operations
        in the same order (no step is refused here: `guarded_step` does that)."""
        raise NotImplementedError

    def state_values(self) -> list[NDArray[np.float64]]:
        """The state as `graph_step` takes it."""
        return [np.atleast_1d(np.asarray(getattr(self, name), float)) for name in self.STATE]

    def set_state_values(self, values: list[NDArray[np.float64]]) -> None:
        """Take the state a `graph_step` returned (vectors copied in place)."""
        for name, value in zip(self.STATE, values, strict=True):
            current = getattr(self, name)
            if isinstance(current, np.ndarray):
                current[:] = value.ravel()
            else:
                setattr(self, name, type(current)(value.ravel()[0]))

    def state_dict(self) -> dict[str, NDArray[np.float64]]:
        """The optimiser's internal state."""
        raise NotImplementedError

    def load_state_dict(self, state: dict[str, NDArray[np.float64]]) -> None:
        """Restore a state saved by `state_dict`."""
        raise NotImplementedError


class Momentum(Optimizer):
    """Stochastic gradient descent with (heavy-ball) momentum."""

    STATE = ("velocity",)

    def __init__(self, size: int, learning_rate: float, momentum: float = 0.9) -> None:
        super().__init__(size, learning_rate)
        self.momentum = momentum
        self.velocity = np.zeros(size)

    def _apply(self, theta: NDArray[np.float64], grad: NDArray[np.float64]) -> None:
        self.velocity *= self.momentum
        self.velocity -= self.learning_rate * grad
        theta += self.velocity

    def settings(self) -> NDArray[np.float64]:
        return np.array([self.learning_rate, self.momentum])

    @staticmethod
    def graph_step(theta, grad, state, settings):
        learning_rate, momentum = settings[0], settings[1]
        velocity = state[0] * momentum - learning_rate * grad
        return theta + velocity, [velocity]

    def state_dict(self) -> dict[str, NDArray[np.float64]]:
        return {"velocity": self.velocity.copy()}

    def load_state_dict(self, state: dict[str, NDArray[np.float64]]) -> None:
        self.velocity = np.array(state["velocity"], dtype=np.float64)


class Adam(Optimizer):
    """Adam (Kingma and Ba, 2015) with bias correction."""

    STATE = ("m", "v", "t")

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

    def settings(self) -> NDArray[np.float64]:
        return np.array([self.learning_rate, self.beta1, self.beta2, self.eps])

    @staticmethod
    def graph_step(theta, grad, state, settings):
        learning_rate, beta1, beta2, eps = (settings[k] for k in range(4))
        m, v, t = state
        t = t + 1
        m = m * beta1 + (1 - beta1) * grad
        v = v * beta2 + (1 - beta2) * grad * grad
        step = learning_rate / (1 - beta1**t)
        denominator = ca.sqrt(v / (1 - beta2**t)) + eps
        return theta - step * m / denominator, [m, v, t]

    def state_dict(self) -> dict[str, NDArray[np.float64]]:
        return {"m": self.m.copy(), "v": self.v.copy(), "t": np.array(self.t)}

    def load_state_dict(self, state: dict[str, NDArray[np.float64]]) -> None:
        self.m = np.array(state["m"], dtype=np.float64)
        self.v = np.array(state["v"], dtype=np.float64)
        self.t = int(state["t"])


def guarded_step(optimizer: type[Optimizer], theta, grad, state, settings, active=1):
    """`graph_step` where `Optimizer.step` would take it: every component of the gradient
    below MAX_GRADIENT in magnitude (not NaN), and `active`; elsewhere theta and the state
    stay as they are. Returns (theta, state, taken: 1 or 0)."""
    taken = active * ca.mmin(ca.fabs(grad) < MAX_GRADIENT)
    stepped, moved = optimizer.graph_step(theta, grad, state, settings)
    keep = [ca.if_else(taken, new, old) for new, old in zip(moved, state, strict=True)]
    return ca.if_else(taken, stepped, theta), keep, taken


OPTIMIZERS: dict[str, type[Optimizer]] = {"adam": Adam, "momentum": Momentum}
"""The online learning rules, by name."""


def make_optimizer(name: str, size: int, learning_rate: float) -> Optimizer:
    """Build the optimiser called `name` (one of OPTIMIZERS)."""
    return OPTIMIZERS[name](size, learning_rate)
