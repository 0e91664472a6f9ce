"""Feed-forward networks as CasADi expressions whose weights are one flat symbolic vector.

A `Network` only knows its layer sizes, activations and where each weight sits in the flat
vector. `forward` builds the activations for any input expression and, given input tangents,
propagates the gradients xi of eq. (2) alongside them (section 2.2).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from worldplan.models.errors import InvalidArgument

Expr = ca.SX | ca.MX


TANH_SATURATION = 20.0
"""tanh(x) rounds to +-1 for |x| >= 20 (the gap is below half an ulp of 1)."""


def tanh(x: Expr) -> Expr:
    """tanh as 1 - 2 / (exp(2x) + 1), in the graph itself.

    CasADi's interpreter would call the C library's tanh and the generated C could call
    something else (glibc's tanh is ~3x slower than its exp): written with exp, both compute
    the same operations and agree bit for bit. Within 4e-16 of tanh everywhere; exactly +-1
    from |x| >= 20 on. The exponent is capped at 2 x 20, so that exp never overflows and
    reverse mode never multiplies 0 by inf: the slope there is exactly 0. (The cap maps NaN
    to 1, where the C library's tanh keeps NaN; no NaN reaches a network: the inputs are
    checked finite, and a step whose gradient is not finite is refused.)
    """
    return 1 - 2 / (ca.exp(ca.fmin(2 * x, 2 * TANH_SATURATION)) + 1)


def logistic(x: Expr) -> Expr:
    """The logistic function 1 / (1 + exp(-x))."""
    return 1 / (1 + ca.exp(-x))


@dataclass(frozen=True, slots=True)
class Activation:
    """A unit nonlinearity and its derivative with respect to the net input."""

    function: Callable[[Expr], Expr]
    """The activation as a function of the net input."""
    derivative: Callable[[Expr], Expr]
    """Its derivative, as a function of the net input (the logistic'(net_j) of eq. (2))."""


ACTIVATIONS: dict[str, Activation] = {
    "tanh": Activation(tanh, lambda z: 1 - tanh(z) ** 2),
    "logistic": Activation(logistic, lambda z: logistic(z) * (1 - logistic(z))),
    "softplus": Activation(lambda z: ca.log1p(ca.exp(z)), logistic),
    "linear": Activation(lambda z: z, lambda z: ca.DM.ones(z.shape)),
    "square": Activation(lambda z: z**2, lambda z: 2 * z),
}
"""Hidden-unit nonlinearities. "square" lets a value network hold a quadratic form exactly
(the cost-to-go of a linear system with quadratic costs)."""


class Network:
    """A multilayer perceptron whose weights and biases are packed into one flat vector.

    Weight matrices are stored column-major (CasADi's order), each followed by its bias.
    """

    def __init__(self, sizes: Sequence[int], activations: Sequence[str]) -> None:
        if len(activations) != len(sizes) - 1:
            raise InvalidArgument("activations", activations, "needs one entry per layer")
        for name in activations:
            if name not in ACTIVATIONS:
                raise InvalidArgument("activation", name, f"must be one of {sorted(ACTIVATIONS)}")
        self.sizes = tuple(int(n) for n in sizes)
        self.activations = tuple(activations)
        self.offsets: list[int] = [0]
        for n_in, n_out in zip(self.sizes[:-1], self.sizes[1:], strict=True):
            self.offsets.append(self.offsets[-1] + n_out * n_in + n_out)

    @property
    def n_weights(self) -> int:
        """Length of the flat weight vector."""
        return self.offsets[-1]

    def layers(self, theta: Expr) -> list[tuple[Expr, Expr]]:
        """Split the flat weight vector into (W, b) per layer."""
        result = []
        for k, (n_in, n_out) in enumerate(zip(self.sizes[:-1], self.sizes[1:], strict=True)):
            start = self.offsets[k]
            weights = ca.reshape(theta[start : start + n_out * n_in], n_out, n_in)
            bias = theta[start + n_out * n_in : self.offsets[k + 1]]
            result.append((weights, bias))
        return result

    def forward(
        self, theta: Expr, x: Expr, tangent: Expr | None = None
    ) -> tuple[list[Expr], list[Expr] | None]:
        """Activations of every layer for input `x`, and their tangents if `tangent` is given.

        `tangent` holds d x / d action, one column per action component and stage; each layer
        maps it by eq. (2): xi_j = act'(net_j) * sum_l weight_jl * xi_l.
        """
        activations = [x]
        tangents = None if tangent is None else [tangent]
        for (weights, bias), name in zip(self.layers(theta), self.activations, strict=True):
            net = ca.mtimes(weights, activations[-1]) + bias
            activations.append(ACTIVATIONS[name].function(net))
            if tangents is not None:
                slope = ACTIVATIONS[name].derivative(net)
                weighted = ca.mtimes(weights, tangents[-1])  # eq. (2), sum over pred(j)
                tangents.append(ca.repmat(slope, 1, weighted.shape[1]) * weighted)
        return activations, tangents

    def initial_weights(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """Draw Glorot-uniform weights and zero biases."""
        theta = np.zeros(self.n_weights)
        for k, (n_in, n_out) in enumerate(zip(self.sizes[:-1], self.sizes[1:], strict=True)):
            bound = np.sqrt(6.0 / (n_in + n_out))
            start = self.offsets[k]
            theta[start : start + n_out * n_in] = rng.uniform(-bound, bound, n_out * n_in)
        return theta
