"""What a plan should achieve: the reinforcement energy of eq. (3) plus quadratic state terms.

An `Objective` is plain data. The planner turns it into numeric Function inputs, so swapping
it at run time (section 3, "approach from above") changes numbers, not graphs or models.

The reinforcement energy of a unit is eq. (3)'s half square of e = reinf' - reinf, or, with
`reinforcement_loss` "pseudo_huber", sqrt(delta^2 + e^2) - delta: quadratic within delta of
the target and linear, |e| - delta, beyond it. Which one is a number (delta, 0 for the
square), so that it too is swapped without a new graph (`reinforcement_energy`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from worldplan.models import validation as check
from worldplan.models.errors import InvalidArgument

LOSSES = ("squared", "pseudo_huber")


@dataclass(frozen=True, slots=True)
class StateTerm:
    """The energy term weight * base^tau * (coefficients . s(tau) - target)^2 on predictions."""

    coefficients: tuple[float, ...]
    """c: one coefficient per state component."""
    target: float = 0.0
    """Desired value of c . s(tau)."""
    weight: float = 1.0
    """Overall weight w of the term."""
    stage_weight_base: float = 1.0
    """Stage weighting base: stage tau is weighted base^tau."""

    def __post_init__(self) -> None:
        if not isinstance(self.coefficients, tuple) or not self.coefficients:
            raise InvalidArgument("coefficients", self.coefficients, "must be a non-empty tuple")
        for value in self.coefficients:
            check.finite_float("coefficients", value)
        check.finite_float("target", self.target)
        check.finite_float("weight", self.weight, low=0.0)
        check.finite_float("stage_weight_base", self.stage_weight_base, low=0.0, high=100.0)


@dataclass(frozen=True, slots=True)
class Objective:
    """Reinforcement energy, eq. (3), with stage weights g_k(tau) = weight_k * base^tau."""

    reinforcement_target: tuple[float, ...] | float = 1.0
    """reinf'_k: desired reinforcement, one value or one per reinforcement unit."""
    reinforcement_weight: tuple[float, ...] | float = 1.0
    """Weight of each reinforcement unit in g_k(tau)."""
    stage_weight_base: float = 1.0
    """g_k(tau) grows as base^tau; the paper's arm used 1.3 to favour later stages."""
    terms: tuple[StateTerm, ...] = ()
    """Quadratic terms on the predicted states."""
    reinforcement_loss: str = "squared"
    """"squared": eq. (3), 1/2 g e^2 of e = reinf' - reinf. "pseudo_huber": g (sqrt(delta^2
    + e^2) - delta), which keeps a slope of about g where the reinforcement is within a few
    percent of its target and the square has almost none (a reward that is a product of
    tolerances, like cartpole's, is 1 minus a square near its best: the square of that is
    quartic there)."""
    reinforcement_delta: float = 0.01
    """delta of "pseudo_huber": the loss is quadratic within about delta of the target."""

    def __post_init__(self) -> None:
        check.choice("reinforcement_loss", self.reinforcement_loss, LOSSES)
        check.finite_float("reinforcement_delta", self.reinforcement_delta, low=1e-6, high=1e6)
        for name in ("reinforcement_target", "reinforcement_weight"):
            value = getattr(self, name)
            for number in value if isinstance(value, tuple) else (value,):
                check.finite_float(name, number, low=0.0 if name.endswith("weight") else None)
        check.finite_float("stage_weight_base", self.stage_weight_base, low=0.0, high=100.0)
        if not isinstance(self.terms, tuple) or not all(
            isinstance(term, StateTerm) for term in self.terms
        ):
            raise InvalidArgument("terms", self.terms, "must be a tuple of StateTerm")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data."""
        return {
            "reinforcement_target": _listed(self.reinforcement_target),
            "reinforcement_weight": _listed(self.reinforcement_weight),
            "stage_weight_base": self.stage_weight_base,
            "reinforcement_loss": self.reinforcement_loss,
            "reinforcement_delta": self.reinforcement_delta,
            "terms": [
                {
                    "coefficients": list(t.coefficients),
                    "target": t.target,
                    "weight": t.weight,
                    "stage_weight_base": t.stage_weight_base,
                }
                for t in self.terms
            ],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Objective:
        """Inverse of `to_dict`."""
        data = dict(data)
        for name in ("reinforcement_target", "reinforcement_weight"):
            if isinstance(data.get(name), list):
                data[name] = tuple(data[name])
        terms = []
        for term in data.get("terms", ()):
            term = dict(term)
            term["coefficients"] = tuple(term.get("coefficients", ()))
            terms.append(StateTerm(**term))
        data["terms"] = tuple(terms)
        return cls(**data)

    def arrays(
        self, state_dim: int, reinforcement_dim: int, horizon: int, max_terms: int, active: int
    ) -> list[NDArray[np.float64]]:
        """The Function inputs [reinf', G, C, targets, W, delta] for stages 1..active of
        `horizon`.

        G[k, tau] is g_k(tau) of eq. (3); column m of C and row m of W hold state term m.
        Stages past `active` get weight 0 (variable plan lengths, section 2.2). delta holds
        each unit's pseudo-Huber delta, 0 for eq. (3)'s square.
        """
        target = _per_unit("reinforcement_target", self.reinforcement_target, reinforcement_dim)
        weight = _per_unit("reinforcement_weight", self.reinforcement_weight, reinforcement_dim)
        if len(self.terms) > max_terms:
            raise InvalidArgument("terms", len(self.terms), f"at most {max_terms} state terms")
        stages = np.arange(1, horizon + 1, dtype=np.float64)
        mask = (stages <= active).astype(np.float64)
        g = np.outer(weight, self.stage_weight_base**stages * mask)
        coefficients = np.zeros((state_dim, max_terms))
        targets = np.zeros(max_terms)
        w = np.zeros((max_terms, horizon))
        for m, term in enumerate(self.terms):
            if len(term.coefficients) != state_dim:
                raise InvalidArgument(
                    "coefficients", term.coefficients, f"needs {state_dim} entries, one per state"
                )
            coefficients[:, m] = term.coefficients
            targets[m] = term.target
            w[m] = term.weight * term.stage_weight_base**stages * mask
        return [target, g, coefficients, targets, w, self._deltas(reinforcement_dim)]

    def _deltas(self, reinforcement_dim: int) -> NDArray[np.float64]:
        delta = self.reinforcement_delta if self.reinforcement_loss == "pseudo_huber" else 0.0
        return np.full(reinforcement_dim, delta)

    def stage_arrays(
        self, state_dim: int, reinforcement_dim: int, max_terms: int
    ) -> list[NDArray[np.float64]]:
        """[reinf', g, C, targets, w, delta] of one stage, without the stage weighting
        base^tau: the stage energy a cost-to-go sums (`models/value.py: stage_energy`)."""
        target, _, coefficients, targets, _, delta = self.arrays(
            state_dim, reinforcement_dim, 1, max_terms, 1
        )
        g = _per_unit("reinforcement_weight", self.reinforcement_weight, reinforcement_dim)
        w = np.zeros(max_terms)
        w[: len(self.terms)] = [term.weight for term in self.terms]
        return [target, g, coefficients, targets, w, delta]


def reinforcement_energy(target, r, g, delta):
    """sum_k g_k loss(reinf'_k - r_k), elementwise over columns (stages): eq. (3)'s 1/2 e^2
    where delta_k is 0, the pseudo-Huber sqrt(delta^2 + e^2) - delta where it is positive."""
    e = target - r
    safe = ca.if_else(delta > 0, delta, 1)  # no infinite slope of sqrt in the branch not taken
    loss = ca.if_else(delta > 0, ca.sqrt(safe**2 + e**2) - safe, 0.5 * e**2)
    return ca.sum1(g * loss)


def reinforcement_slope(target, r, g, delta):
    """d reinforcement_energy / d r, elementwise: g (r - reinf') for the square and
    g (r - reinf') / sqrt(delta^2 + e^2) for the pseudo-Huber loss."""
    e = target - r
    safe = ca.if_else(delta > 0, delta, 1)
    return -g * e * ca.if_else(delta > 0, 1 / ca.sqrt(safe**2 + e**2), 1)


def _listed(value: tuple[float, ...] | float) -> list[float] | float:
    return list(value) if isinstance(value, tuple) else value


def _per_unit(name: str, value: tuple[float, ...] | float, size: int) -> NDArray[np.float64]:
    if isinstance(value, tuple):
        if len(value) != size:
            raise InvalidArgument(name, value, f"needs {size} entries, one per reinforcement unit")
        return np.array(value, dtype=np.float64)
    return np.full(size, float(value))
