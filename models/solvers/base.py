"""The solver seam: a solver turns (initial plan, planning problem) into an `Outcome`.

Every solver minimises the same energy over the same chain of models (section 2.2) under the
same box bounds, starting from the same warm start. They differ only in how they search.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from worldplan.models.kernel import Kernel

if TYPE_CHECKING:
    from worldplan.models.chain import ModelChain

Predictions = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


TIME_LIMIT = "time_limit"
"""The status of a plan stopped by its deadline, with the best plan found so far."""


class Deadline:
    """When a plan must stop: `seconds` from now."""

    def __init__(self, seconds: float) -> None:
        self.at = time.perf_counter() + seconds

    @property
    def passed(self) -> bool:
        """Whether the time is up."""
        return time.perf_counter() > self.at


class Rounds:
    """The iterations 0 .. count-1 of a sampler, stopping early (after the first) once
    `time_limit` seconds have passed; `status` then says "time_limit"."""

    def __init__(self, count: int, time_limit: float) -> None:
        self.count, self.time_limit, self.status = count, time_limit, "max_iterations"

    def __iter__(self) -> Iterator[int]:
        deadline = Deadline(self.time_limit)
        for k in range(self.count):
            if k > 0 and deadline.passed:
                self.status = TIME_LIMIT
                return
            yield k


class Outcome(NamedTuple):
    """What one solver returns: `PlanResult`'s facts under the same names, the plans in the
    chain's column layout (action_dim x N; `PlanResult` holds them as N x action_dim)."""

    actions: NDArray[np.float64]
    """The optimised plan."""
    energies: list[float]
    """Energy of the initial plan and after each iteration."""
    iterations: int
    status: str
    plans: list[NDArray[np.float64]]
    energy: float = math.nan
    """Energy of `plan`."""
    predictions: Predictions | None = None
    """(S, R, contexts) of `plan` under the model's own weights, when already computed."""


@dataclass(slots=True)
class PlanningProblem:
    """One plan's numbers: every chain input but the plan U, bound by name."""

    values: dict[str, NDArray[np.float64]]
    """What changes from plan to plan: x0, c0, theta (the gradient weights), norm and, with a
    cost-to-go, phi and value_scale."""
    fixed: dict[str, NDArray[np.float64]]
    """What changes only with `version`: the objective arrays (reinf_target, G, C, ...)."""
    low: NDArray[np.float64]
    """Lower bound of each action component."""
    high: NDArray[np.float64]
    """Upper bound of each action component."""
    theta_predict: NDArray[np.float64]
    """The model's own weights: predictions of the chosen plan come from these."""
    version: tuple[int, int, bool]
    """Changes whenever the objective arrays do: objective, active horizon, value readiness
    (kernels rebind the `fixed` arrays then)."""

    def inputs(self, chain: ModelChain) -> list[NDArray[np.float64]]:
        """Every chain input but U, in the chain's order (for solvers that call its
        Functions positionally)."""
        named = {**self.values, **self.fixed}
        return [named[name] for name in chain.input_names if name != "U"]


class PlanningKernel(Kernel):
    """A Kernel that plans: each call binds a problem's per-plan values, and its fixed arrays
    (with `constants`, such as a descent's eta) only when their version changed."""

    def __init__(self, function, jit: bool, constants: dict[str, NDArray] | None = None):
        super().__init__(function, jit)
        self.constants = constants or {}
        self._loaded: tuple | None = None

    def bind(self, problem: PlanningProblem, plan: NDArray[np.float64]) -> None:
        """Bind `problem` and the plan(s) U, swapping in the compiled Function if ready."""
        if self.refresh():  # the compiled Function came in: its buffers are new
            self._loaded = None
        self.set(self.index["U"], plan)
        self.set_named(problem.values)
        if self._loaded != problem.version:
            self.set_named(problem.fixed)
            self.set_named({"low": problem.low, "high": problem.high, **self.constants})
            self._loaded = problem.version


class Solver:
    """Minimises the chain's energy over the plan; one instance per planner."""

    def __init__(self, chain: ModelChain, settings: Any) -> None:
        self.chain, self.config = chain, settings
        """Its own settings (`models/solvers/settings.py`)."""

    @property
    def kernels(self) -> tuple:
        """The solver's `Kernel`s (the planner reports and waits on their compilation)."""
        return ()

    def solve(self, initial: NDArray[np.float64], problem: PlanningProblem) -> Outcome:
        """Optimise from `initial` (action_dim x N, Fortran-ordered)."""
        raise NotImplementedError


def best_index(trace: list[float], status: str) -> tuple[int, str]:
    """Index of the lowest-energy plan (the first of equals; NaN and inf never win); a
    non-finite or rising final energy means divergence."""
    if math.isfinite(sum(trace)):  # every energy finite, the usual case: C-speed min
        index = trace.index(min(trace))
    else:
        finite = [k for k, energy in enumerate(trace) if math.isfinite(energy)]
        index = min(finite, key=trace.__getitem__) if finite else 0
    if not math.isfinite(trace[-1]) or trace[-1] > trace[0]:
        status = "diverged"
    return index, status
