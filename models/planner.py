"""Plan optimisation (section 2.2): gradient descent, or IPOPT, through the chain of models.

`Planner.plan` turns (state, context, initial plan) into an optimised plan of N actions.
The initial plan is the caller's, else the experience network's (section 2.3), else the
action nearest zero. Gradients come from the model's smoothed twin when it has one
(section 4); predictions always come from the model itself.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models import validation as check
from models.chain import MODES, model_chain
from models.errors import InvalidArgument
from models.experience import ExperienceNetwork
from models.ipopt import IpoptSolver
from models.kernel import Kernel
from models.objective import Objective
from models.world_model import WorldModel

Predictions = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


class Outcome(NamedTuple):
    """What one solver returns, in the chain's column layout."""

    plan: NDArray[np.float64]
    energies: list[float]
    iterations: int
    status: str
    plans: list[NDArray[np.float64]]
    energy: float = math.nan
    """Energy of `plan`."""
    predictions: Predictions | None = None
    """(S, R, contexts) of `plan` under the model's own weights, when already computed."""


FUSED_PLAN_ENTRIES = 100_000
"""Fixed-iteration descents run as one Function while every plan they return (iterations x
horizon x action_dim numbers) fits in this many entries."""

MAX_HORIZON = 256
MAX_ITERATIONS = 10_000
MAX_OBJECTIVE_TERMS = 64


@dataclass(frozen=True, slots=True)
class PlannerConfig:
    """How plans are optimised."""

    horizon: int = 4
    """N: actions per plan, i.e. model copies in the chain (the longest look-ahead)."""
    iterations: int = 10
    """Gradient steps per plan (IPOPT: its iteration limit); 0 keeps the initial plan."""
    step_size: float = 0.05
    """eta0 of the per-stage step size eta(tau) = eta0 * step_decay^tau."""
    step_decay: float = 1.0
    """Per-stage decay of the step size (the paper's arm used 0.9)."""
    gradient: str = "reverse"
    """"reverse" (backpropagation through the chain) or "forward" (eqs. (1), (2), (4))."""
    solver: str = "gradient"
    """"gradient" (projected gradient descent) or "ipopt" (for comparison)."""
    action_low: tuple[float, ...] | float = -1.0
    """Lower action bounds: one value for all components or one per component."""
    action_high: tuple[float, ...] | float = 1.0
    """Upper action bounds."""
    tolerance: float = 0.0
    """Stop once the relative energy change of an iteration is below this (0: never)."""
    min_improvement: float = 0.0
    """Stop once an iteration lowers the energy by less than this (0: never); with an
    experience network this is how planning shortens as it learns (section 2.3)."""
    variable_horizon: bool = False
    """Look ahead only while the first action's effect exceeds the model error (section 2.2)."""
    max_objective_terms: int = 8
    """Room for state terms in the objective; objectives may be swapped within it."""
    smoothed_gradients: bool = True
    """Take plan gradients through the model's weight-decayed twin when it has one (section 4)."""
    record_plans: bool = False
    """Return every intermediate plan (Fig. 3b)."""
    ipopt_max_wall_time: float = 1.0
    """IPOPT's wall-time limit in seconds."""
    jit: bool = True
    """Compile the planning Functions to C in the background and use them once built."""

    def __post_init__(self) -> None:
        check.positive_int("horizon", self.horizon, maximum=MAX_HORIZON)
        check.non_negative_int("iterations", self.iterations)
        if self.iterations > MAX_ITERATIONS:
            raise InvalidArgument(
                "iterations", self.iterations, f"must be at most {MAX_ITERATIONS}"
            )
        check.finite_float("step_size", self.step_size, low=0.0)
        check.finite_float("step_decay", self.step_decay, low=0.0, high=10.0)
        check.choice("gradient", self.gradient, MODES)
        check.choice("solver", self.solver, ("gradient", "ipopt"))
        low, high = _bounds("action_low", self.action_low), _bounds("action_high", self.action_high)
        if len(low) == len(high) and np.any(low > high):
            raise InvalidArgument(
                "action_low", self.action_low, f"must not exceed action_high={self.action_high}"
            )
        check.finite_float("tolerance", self.tolerance, low=0.0)
        check.finite_float("min_improvement", self.min_improvement, low=0.0)
        check.non_negative_int("max_objective_terms", self.max_objective_terms)
        if self.max_objective_terms > MAX_OBJECTIVE_TERMS:
            raise InvalidArgument(
                "max_objective_terms", self.max_objective_terms, f"at most {MAX_OBJECTIVE_TERMS}"
            )
        check.finite_float("ipopt_max_wall_time", self.ipopt_max_wall_time, low=1e-3, high=600)

    def bounds(self, action_dim: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Lower and upper bounds, one per action component."""
        low, high = _bounds("action_low", self.action_low), _bounds("action_high", self.action_high)
        for name, value in (("action_low", low), ("action_high", high)):
            if value.size not in (1, action_dim):
                raise InvalidArgument(name, value.tolist(), f"needs 1 or {action_dim} entries")
        low, high = (
            np.broadcast_to(low, action_dim).copy(),
            np.broadcast_to(high, action_dim).copy(),
        )
        if np.any(low > high):
            raise InvalidArgument(
                "action_low", low.tolist(), f"exceeds action_high={high.tolist()}"
            )
        return low, high


@dataclass(slots=True)
class PlanResult:
    """An optimised plan and what it took."""

    actions: NDArray[np.float64]
    """(N, action_dim): the plan; only the first row is meant to be executed."""
    states: NDArray[np.float64]
    """(N, state_dim): predicted states after each action."""
    reinforcements: NDArray[np.float64]
    """(N, reinforcement_dim): predicted reinforcements."""
    contexts: NDArray[np.float64]
    """(N, context_dim): predicted contexts of a recurrent model."""
    energies: list[float]
    """Energy of the initial plan and after each iteration."""
    iterations: int
    """Iterations performed."""
    horizon: int
    """Stages that counted in the energy (< N with a variable horizon)."""
    status: str
    """How the solver stopped: max_iterations, converged, stalled, diverged or IPOPT's."""
    solve_time: float
    """Wall time of `plan` in seconds."""
    initial_plan: NDArray[np.float64]
    """(N, action_dim): where the optimisation started."""
    energy: float
    """Energy of the returned plan (by the gradient model, the twin if there is one)."""
    plans: list[NDArray[np.float64]] | None = field(default=None)
    """Every intermediate plan, if recorded."""


class Planner:
    """Optimises plans for one world model and objective."""

    def __init__(
        self,
        model: WorldModel,
        config: PlannerConfig | None = None,
        objective: Objective | None = None,
        experience: ExperienceNetwork | None = None,
    ) -> None:
        self.model = model
        self.config = config = config or PlannerConfig()
        arch = model.graph.arch
        self.low, self.high = config.bounds(arch.action_dim)
        self.experience = experience
        self.chain = model_chain(model.graph, config.horizon, config.max_objective_terms)
        jit = config.jit
        self._rollout = Kernel(self.chain.rollout, jit)
        self._gradients: dict[str, Kernel] = {}  # built on first use: only tests and tools ask
        self._effect: Kernel | None = None  # built on first use: only variable horizons ask
        single = self.chain.descent(config.gradient)
        stops_early = config.tolerance > 0 or config.min_improvement > 0
        self._fused = (  # fixed-iteration descents loop in compiled code, not in Python
            not stops_early
            and single.is_a("SXFunction")
            and 0 < config.iterations * config.horizon * arch.action_dim <= FUSED_PLAN_ENTRIES
        )
        if self._fused:
            single = self.chain.descent(config.gradient, config.iterations)
        self._descent = Kernel(single, jit)
        self._loaded: tuple[int, int] | None = None
        resting = np.clip(0.0, self.low, self.high)  # the admissible action nearest zero
        self._resting_plan = np.tile(resting, (config.horizon, 1))
        stages = np.arange(1, config.horizon + 1)
        self.eta = config.step_size * config.step_decay**stages  # eta(tau), section 3
        self._ipopt: IpoptSolver | None = None
        self._objective_cache: dict[int, list[NDArray[np.float64]]] = {}
        self._objective_version = 0
        self.objective = objective or Objective()

    @property
    def objective(self) -> Objective:
        """The energy being minimised; assign a new one at any time (no model is touched)."""
        return self._objective

    @objective.setter
    def objective(self, objective: Objective) -> None:
        if not isinstance(objective, Objective):
            raise InvalidArgument("objective", objective, "must be an Objective")
        self._objective_arrays(objective, self.config.horizon)  # validates dimensions
        self._objective = objective
        self._objective_cache = {}
        self._objective_version += 1

    def _objective_arrays(self, objective: Objective, active: int) -> list[NDArray[np.float64]]:
        arch = self.model.graph.arch
        return objective.arrays(
            arch.state_dim,
            arch.reinforcement_dim,
            self.config.horizon,
            self.config.max_objective_terms,
            active,
        )

    def _arrays_for(self, active: int) -> list[NDArray[np.float64]]:
        if active not in self._objective_cache:
            self._objective_cache[active] = self._objective_arrays(self._objective, active)
        return self._objective_cache[active]

    @property
    def gradient_theta(self) -> NDArray[np.float64]:
        """Weights the plan gradients go through: the twin's, unless switched off."""
        model = self.model
        return model.gradient_theta if self.config.smoothed_gradients else model.theta

    @property
    def compiled(self) -> bool:
        """Whether the compiled planning Functions are built (and used from the next plan)."""
        return self._rollout.ready and self._descent.ready

    @property
    def jit_pending(self) -> bool:
        """Whether a planning kernel is still being compiled."""
        return self._rollout.pending or self._descent.pending

    def wait_compiled(self, timeout: float | None = None) -> bool:
        """Block until the compiled planning Functions are in use (benchmarks only)."""
        return all(kernel.wait_compiled(timeout) for kernel in (self._rollout, self._descent))

    # ---- inputs --------------------------------------------------------------------------

    def _state_and_context(
        self, state: ArrayLike, context: ArrayLike | None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        arch = self.model.graph.arch
        x0 = check.array("state", state, (arch.state_dim,))
        c0 = (
            np.zeros(arch.context_dim)
            if context is None
            else check.array("context", context, (arch.context_dim,))
        )
        return x0, c0

    def _plan_rows(self, name: str, plan: ArrayLike) -> NDArray[np.float64]:
        return check.array(name, plan, (self.config.horizon, self.model.graph.arch.action_dim))

    def default_plan(
        self, state: ArrayLike, context: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """The initial plan used when none is given: the experience network's, else zeros."""
        x0, c0 = self._state_and_context(state, context)
        return self._initial_rows(x0, c0)

    def _initial_rows(self, x0: NDArray, c0: NDArray) -> NDArray[np.float64]:
        if self.experience is not None and self.experience.ready:
            plan = self.experience.propose_plan(self.model, x0, c0, self.config.horizon)
            return np.clip(plan, self.low, self.high)
        return self._resting_plan.copy()

    # ---- planning ------------------------------------------------------------------------

    def energy_and_gradient(
        self,
        state: ArrayLike,
        plan: ArrayLike,
        mode: str = "reverse",
        context: ArrayLike | None = None,
    ) -> tuple[float, NDArray[np.float64]]:
        """Energy of `plan` (N, action_dim) from `state` and its gradient, shaped like the plan."""
        check.choice("mode", mode, MODES)
        x0, c0 = self._state_and_context(state, context)
        columns = self._plan_rows("plan", plan).T
        norm = self.model.norm_vector()
        if mode not in self._gradients:
            self._gradients[mode] = Kernel(self.chain.gradients[mode])
        energy, grad = self._gradients[mode](
            x0, c0, columns, self.gradient_theta, norm, *self._arrays_for(self.config.horizon)
        )
        return float(energy[0, 0]), grad.T.copy()

    def horizon_for(self, x0: NDArray, c0: NDArray, columns: NDArray, norm: NDArray) -> int:
        """Variable plan length (section 2.2): look ahead as far as the first action's effect
        on the reinforcement predictions, max |xi_i,1^k(tau)|, exceeds the model's error."""
        error = self.model.reinforcement_error
        if not self.config.variable_horizon or error is None:
            return self.config.horizon
        if self._effect is None:
            self._effect = Kernel(self.chain.first_action_effect)
        (effect,) = self._effect(x0, c0, columns, self.model.theta, norm)
        above = np.flatnonzero(effect.ravel() > error)
        return int(above[-1]) + 1 if above.size else 1

    def plan(
        self,
        state: ArrayLike,
        context: ArrayLike | None = None,
        initial_plan: ArrayLike | None = None,
    ) -> PlanResult:
        """Optimise a plan from `state` (and `context`), starting from `initial_plan`."""
        start = time.perf_counter()
        x0, c0 = self._state_and_context(state, context)
        if initial_plan is None:
            rows = self._initial_rows(x0, c0)
        else:
            rows = np.clip(self._plan_rows("initial_plan", initial_plan), self.low, self.high)
        initial = rows.T  # the chain's (action_dim, N) columns, Fortran-ordered
        norm = self.model.norm_vector()
        horizon = self.horizon_for(x0, c0, initial, norm)
        inputs = [x0, c0, self.gradient_theta, norm]
        if self.config.solver == "ipopt":
            outcome = self._solve_ipopt(initial, inputs + self._arrays_for(horizon))
        else:
            outcome = self._descend(initial, inputs, horizon)
        predictions = outcome.predictions or self._rollout(
            x0, c0, outcome.plan, self.model.theta, norm
        )
        S, R, C = (x.T.copy() for x in predictions)
        return PlanResult(
            actions=outcome.plan.T.copy(),
            states=S,
            reinforcements=R,
            contexts=C,
            energies=outcome.energies,
            energy=outcome.energy,
            iterations=outcome.iterations,
            horizon=horizon,
            status=outcome.status,
            solve_time=time.perf_counter() - start,
            initial_plan=initial.T.copy(),
            plans=[p.T.copy() for p in outcome.plans] if self.config.record_plans else None,
        )

    def _descend(self, initial: NDArray, inputs: list[NDArray], horizon: int) -> Outcome:
        """Projected gradient descent: fixed iterations, or until the energy stops changing."""
        kernel, config = self._descent, self.config
        kernel.refresh()
        for index, value in enumerate([initial, *inputs]):
            kernel.set(index, value)
        if self._loaded != (self._objective_version, horizon):  # objective, eta and bounds
            for index, value in enumerate(
                [*self._arrays_for(horizon), self.eta, self.low, self.high]
            ):
                kernel.set(5 + index, value)
            self._loaded = (self._objective_version, horizon)
        if self._fused:
            kernel.set(13, self.model.theta)  # theta_predict: the chosen plan's rollout
            kernel.trigger()
            plans, energies, best, *predictions = kernel.outputs
            trace = energies.ravel().tolist()
            index, status = _best(trace, "max_iterations")  # the kernel's choice, `best`
            n = config.horizon
            recorded = []
            if config.record_plans:
                recorded = [initial] + [
                    plans[:, k * n : (k + 1) * n].copy() for k in range(len(trace) - 1)
                ]
            return Outcome(
                best.copy(),
                trace,
                config.iterations,
                status,
                recorded,
                trace[index],
                tuple(predictions),
            )
        plan, (stepped, energy) = kernel.inputs[0], kernel.outputs
        best, best_energy = plan.copy(), np.inf
        every, trace, status = [initial], [], "max_iterations"
        for k in range(config.iterations + 1):
            kernel.trigger()  # energy of `plan`, and the stepped plan
            trace.append(float(energy[0, 0]))
            if trace[-1] < best_energy:
                best[...], best_energy = plan, trace[-1]
            if k > 0:
                gain = trace[-2] - trace[-1]
                if config.tolerance > 0 and abs(gain) <= config.tolerance * abs(trace[-2]):
                    status = "converged"
                    break
                if config.min_improvement > 0 and gain < config.min_improvement:
                    status = "stalled"
                    break
            if k == config.iterations:
                break
            plan[...] = stepped
            if config.record_plans:
                every.append(stepped.copy())
        return Outcome(best, trace, len(trace) - 1, _best(trace, status)[1], every, best_energy)

    def _solve_ipopt(self, initial: NDArray, inputs: list[NDArray]) -> Outcome:
        """IPOPT over the same chain and energy, bounds as box constraints."""
        if self._ipopt is None:
            self._ipopt = IpoptSolver(
                self.chain, self.config.iterations, self.config.ipopt_max_wall_time
            )
        return Outcome(*self._ipopt.solve(initial, inputs, self.low, self.high))


def _best(trace: list[float], status: str) -> tuple[int, str]:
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


def _bounds(name: str, value: tuple[float, ...] | float) -> NDArray[np.float64]:
    values = value if isinstance(value, tuple) else (value,)
    if not values:
        raise InvalidArgument(name, value, "needs at least one entry")
    return np.array([check.finite_float(name, v) for v in values])
