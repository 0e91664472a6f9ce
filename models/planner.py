"""Plan optimisation (section 2.2): gradient descent, or IPOPT, through the chain of models.

`Planner.plan` turns (state, context, initial plan) into an optimised plan of N actions.
The initial plan is the caller's, else the experience network's (section 2.3), else the
action nearest zero; with `experience_start`, whichever of the caller's and the experience
network's has the lower energy. Gradients come from the model's smoothed twin when it has one
(section 4); predictions always come from the model itself.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from worldplan.models import validation as check
from worldplan.models.chain import MODES, model_chain
from worldplan.models.errors import InvalidArgument
from worldplan.models.experience import ExperienceNetwork
from worldplan.models.kernel import Kernel
from worldplan.models.objective import Objective
from worldplan.models.solvers import (
    SOLVERS,
    DescentSettings,
    IpoptSettings,
    PlanningProblem,
    SamplingSettings,
    make_solver,
)
from worldplan.models.solvers.base import PlanningKernel
from worldplan.models.solvers.descent import STEP_RULES
from worldplan.models.solvers.population import population_energy
from worldplan.models.value import ValueFunction
from worldplan.models.world_model import WorldModel

OBJECTIVE_NAMES = ("reinf_target", "G", "C", "targets", "W", "reinf_delta")
"""The chain's names of `Objective.arrays`, in order."""
SAMPLING_DEFAULTS = {
    "cem": {"samples": 500, "sampling_iterations": 5, "elites": 50},
    "mppi": {"samples": 500, "sampling_iterations": 5, "elites": 50},
    "cem+gradient": {"samples": 64, "sampling_iterations": 2, "elites": 8},
    "mppi+gradient": {"samples": 64, "sampling_iterations": 2, "elites": 8},
}
"""Per-solver defaults of the sampling settings left None (mbrl-lib's CEM: population 500,
5 iterations, 10 % elites; a sampler before a descent needs far fewer)."""
MAX_SAMPLES = 10_000
MAX_SAMPLING_ITERATIONS = 100
DEFAULT_STEP_SIZES = {"adam": 0.2, "fixed": 0.05}
"""eta0 when none is given: Adam's in units of half the action range, the paper's raw."""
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
    step_rule: str = "adam"
    """"adam" (normalised steps in units of half the action range: no task needs its own
    step size) or "fixed" (the paper's U <- U - eta(tau) dE/dU)."""
    step_size: float | None = None
    """eta0 of the per-stage step size eta(tau) = eta0 * step_decay^tau; None: 0.2 for
    "adam" (a fifth of the action range per step), 0.05 for "fixed"."""
    step_decay: float = 1.0
    """Per-stage decay of the step size (the paper's arm used 0.9)."""
    gradient: str = "reverse"
    """"reverse" (backpropagation through the chain) or "forward" (eqs. (1), (2), (4))."""
    solver: str = "gradient"
    """One of `models.solvers.SOLVERS`: "gradient" (projected gradient descent), "ipopt"
    (for comparison), "cem", "mppi", or either refined by the descent: "cem+gradient",
    "mppi+gradient"."""
    action_low: tuple[float, ...] | float = -1.0
    """Lower action bounds: one value for all components or one per component."""
    action_high: tuple[float, ...] | float = 1.0
    """Upper action bounds."""
    tolerance: float = 0.0
    """Stop once the relative energy change of an iteration is below this (0: never)."""
    min_improvement: float = 0.0
    """Stop once an iteration lowers the energy by less than this (0: never); with an
    experience network this is how planning shortens as it learns (section 2.3)."""
    experience_start: bool = False
    """Start each plan from whichever of the given plan (the receding horizon's shifted plan)
    and the experience network's whole proposal has the lower energy (section 2.3 proposes
    every plan from the network; TD-MPC2's planner keeps its policy's plans in the
    population). Without a ready experience network, the given plan."""
    variable_horizon: bool = False
    """Look ahead only while the first action's effect exceeds the model error (section 2.2)."""
    max_objective_terms: int = 8
    """Room for state terms in the objective; objectives may be swapped within it."""
    smoothed_gradients: bool = True
    """Take plan gradients through the model's weight-decayed twin when it has one (section 4)."""
    record_plans: bool = False
    """Return every intermediate plan (Fig. 3b)."""
    samples: int | None = None
    """Plans sampled per iteration by the sampling solvers (None: 500 for "cem" and "mppi",
    64 before the descent)."""
    sampling_iterations: int | None = None
    """Sampling iterations per plan (None: 5, or 2 before the descent)."""
    elites: int | None = None
    """Best samples CEM refits its Gaussian to (None: 50 for "cem", 8 before the descent)."""
    initial_std: float = 0.5
    """Std of the first samples around the warm start, in half action ranges (mbrl-lib's
    initial variance (high - low)^2 / 16)."""
    momentum: float = 0.1
    """CEM's smoothing of mean and std between iterations (mbrl-lib's alpha)."""
    temperature: float = 1.0
    """MPPI's lambda in units of the std of the population's energies."""
    seed: int = 0
    """Seed of the sampling solvers' generator."""
    ipopt_max_wall_time: float = 1.0
    """IPOPT's wall-time limit in seconds."""
    time_limit: float = 2.0
    """Seconds a plan may take: past them the stepwise descent and the samplers stop with
    the best plan so far and status "time_limit" (the fused descent, one compiled call, is
    bounded by its iterations)."""
    jit: bool = True
    """Compile the planning Functions to C in the background and use them once built."""

    def __post_init__(self) -> None:
        check.positive_int("horizon", self.horizon, maximum=MAX_HORIZON)
        check.non_negative_int("iterations", self.iterations)
        if self.iterations > MAX_ITERATIONS:
            raise InvalidArgument(
                "iterations", self.iterations, f"must be at most {MAX_ITERATIONS}"
            )
        check.choice("step_rule", self.step_rule, STEP_RULES)
        if self.step_size is None:
            object.__setattr__(self, "step_size", DEFAULT_STEP_SIZES[self.step_rule])
        check.finite_float("step_size", self.step_size, low=0.0)
        check.finite_float("step_decay", self.step_decay, low=0.0, high=10.0)
        check.choice("gradient", self.gradient, MODES)
        check.choice("solver", self.solver, tuple(SOLVERS))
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
        check.finite_float("time_limit", self.time_limit, low=1e-3, high=3600)
        for name, cap in (
            ("samples", MAX_SAMPLES),
            ("sampling_iterations", MAX_SAMPLING_ITERATIONS),
        ):
            if getattr(self, name) is not None:
                check.positive_int(name, getattr(self, name), maximum=cap)
        if self.elites is not None:
            check.positive_int("elites", self.elites, maximum=MAX_SAMPLES)
            if self.solver in SAMPLING_DEFAULTS and self.elites > self.resolved("samples"):
                raise InvalidArgument(
                    "elites", self.elites, f"must not exceed samples={self.resolved('samples')}"
                )
        check.finite_float("initial_std", self.initial_std, low=0.0, high=100.0)
        check.finite_float("momentum", self.momentum, low=0.0, high=1.0)
        if self.momentum == 1.0:
            raise InvalidArgument("momentum", self.momentum, "must be below 1 (1 never moves)")
        check.finite_float("temperature", self.temperature, low=1e-6, high=1e6)
        check.non_negative_int("seed", self.seed)

    def resolved(self, name: str) -> int:
        """A sampling setting, or its default for this solver when None."""
        value = getattr(self, name)
        if value is not None:
            return value
        return SAMPLING_DEFAULTS.get(self.solver, SAMPLING_DEFAULTS["cem"])[name]

    def descent(self) -> DescentSettings:
        """What the gradient descent takes of these settings."""
        return DescentSettings(
            horizon=self.horizon,
            iterations=self.iterations,
            step_rule=self.step_rule,
            step_size=self.step_size,
            step_decay=self.step_decay,
            gradient=self.gradient,
            tolerance=self.tolerance,
            min_improvement=self.min_improvement,
            record_plans=self.record_plans,
            time_limit=self.time_limit,
            jit=self.jit,
        )

    def sampling(self) -> SamplingSettings:
        """What the sampling solvers take of these settings, defaults resolved."""
        return SamplingSettings(
            samples=self.resolved("samples"),
            iterations=self.resolved("sampling_iterations"),
            elites=self.resolved("elites"),
            initial_std=self.initial_std,
            momentum=self.momentum,
            temperature=self.temperature,
            seed=self.seed,
            time_limit=self.time_limit,
            jit=self.jit,
        )

    def ipopt(self) -> IpoptSettings:
        """What IPOPT takes of these settings."""
        return IpoptSettings(iterations=self.iterations, max_wall_time=self.ipopt_max_wall_time)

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
    value_in_energy: bool = False
    """Whether the learned cost-to-go J closed the chain's energy."""
    executed: NDArray[np.float64] | None = None
    """(action_dim,): the action a controller sent for this plan (its first, with any
    exploration noise, clipped to the bounds); None for a plan alone."""
    value: float | None = None
    """J at the state a controller planned from, in energy units (the discounted sum of the
    stage energies it expects from there); None without J in the energy, or for a plan
    alone."""

    @property
    def action(self) -> NDArray[np.float64]:
        """The action to execute: the one sent, else the plan's first."""
        return self.actions[0] if self.executed is None else self.executed


class Planner:
    """Optimises plans for one world model and objective."""

    def __init__(
        self,
        model: WorldModel,
        config: PlannerConfig | None = None,
        objective: Objective | None = None,
        experience: ExperienceNetwork | None = None,
        value: ValueFunction | None = None,
    ) -> None:
        self.model = model
        self.value = value
        """The learned cost-to-go that closes the chain (None: the paper's energy)."""
        self.config = config = config or PlannerConfig()
        arch = model.graph.arch
        self.low, self.high = config.bounds(arch.action_dim)
        self.experience = experience
        self.chain = model_chain(
            model.graph,
            config.horizon,
            config.max_objective_terms,
            None if value is None else value.graph,
            None if value is None or value.novelty is None else value.novelty.graph,
        )
        self._rollout = Kernel(self.chain.rollout, config.jit)
        self._gradients: dict[str, Kernel] = {}  # built on first use: only tests and tools ask
        self._effect: Kernel | None = None  # built on first use: only variable horizons ask
        self._proposal = (  # the experience network's initial plan, rolled through the chain
            None
            if experience is None
            else Kernel(experience.plan_rollout(model.graph, config.horizon), config.jit)
        )
        self._starts = (  # the energies of the two starts `experience_start` compares
            PlanningKernel(population_energy(self.chain, 2), config.jit)
            if config.experience_start and experience is not None
            else None
        )
        self.solver = make_solver(
            config.solver, self.chain, config.descent(), config.sampling(), config.ipopt()
        )
        resting = np.clip(0.0, self.low, self.high)  # the admissible action nearest zero
        self._resting_plan = np.tile(resting, (config.horizon, 1))
        self._objective_cache: dict[tuple[int, bool], dict[str, NDArray[np.float64]]] = {}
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

    def _arrays_for(self, active: int, closed: bool) -> dict[str, NDArray[np.float64]]:
        """The objective arrays for `active` stages, by input name; once the cost-to-go is in
        the energy (`closed`), stage tau's weights are discounted by gamma^(tau - 1), so that
        the energy is the discounted sum that J continues (a short plan closed by the exact J
        is optimal)."""
        key = (active, closed)
        if key not in self._objective_cache:
            arrays = self._objective_arrays(self._objective, active)
            if closed:
                stages = np.arange(self.config.horizon)
                discount = self.value.config.discount**stages
                arrays[1], arrays[4] = arrays[1] * discount, arrays[4] * discount
            self._objective_cache[key] = dict(zip(OBJECTIVE_NAMES, arrays, strict=True))
        return self._objective_cache[key]

    @property
    def gradient_theta(self) -> NDArray[np.float64]:
        """Weights the plan gradients go through: the twin's, unless switched off."""
        model = self.model
        return model.gradient_theta if self.config.smoothed_gradients else model.theta

    @property
    def compiled(self) -> bool:
        """Whether the compiled planning Functions are built (and used from the next plan)."""
        return all(kernel.ready for kernel in self.kernels)

    def wait_compiled(self, timeout: float | None = None) -> bool:
        """Block until the compiled planning Functions are in use (benchmarks only)."""
        return all(kernel.wait_compiled(timeout) for kernel in self.kernels)

    @property
    def kernels(self) -> tuple[Kernel, ...]:
        """Every compiled-or-compiling Function the planner calls."""
        extras = tuple(k for k in (self._proposal, self._starts) if k is not None)
        return (self._rollout, *extras, *self.solver.kernels)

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
            model = self.model
            (plan,) = self._proposal(
                x0, c0, *self.experience.plan_inputs(), model.theta, model.norm_vector()
            )
            return np.clip(plan.T, self.low, self.high)  # a copy of the kernel's output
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
            self._gradients[mode] = Kernel(self.chain.gradient(mode))
        kernel = self._gradients[mode]
        kernel.refresh()
        scale = self._value_scale()
        kernel.set_named({**self._values(x0, c0, norm, scale), "U": columns})
        kernel.set_named(self._arrays_for(self.config.horizon, scale > 0))
        kernel.trigger()
        energy, grad = kernel.outputs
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

    def _values(
        self, x0: NDArray, c0: NDArray, norm: NDArray, scale: float
    ) -> dict[str, NDArray | float]:
        """The chain inputs that change from plan to plan; `scale` is `_value_scale()`."""
        values = {"x0": x0, "c0": c0, "theta": self.gradient_theta, "norm": norm}
        if self.value is not None:
            values["phi"] = self.value.phi
            values["value_scale"] = scale
            if self.value.novelty is not None:
                values.update(self.value.drive(self.config.horizon))
        return values

    def _value_scale(self) -> float:
        """The chain's factor on J(s_N) for this plan: 0 without a cost-to-go or until it is
        ready (computed once per plan: every input that depends on it agrees)."""
        return 0.0 if self.value is None else self.value.scale(self.config.horizon)

    @property
    def value_ready(self) -> bool:
        """Whether the cost-to-go is in the energy (False without one, or until it is ready)."""
        return self._value_scale() > 0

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
        scale = self._value_scale()
        closed = scale > 0
        problem = PlanningProblem(
            values=self._values(x0, c0, norm, scale),
            fixed=self._arrays_for(horizon, closed),
            low=self.low,
            high=self.high,
            theta_predict=self.model.theta,
            version=(self._objective_version, horizon, closed),
        )
        if initial_plan is not None and self._starts is not None and self.experience.ready:
            initial = self._lower_start(initial, self._initial_rows(x0, c0).T, problem)
        outcome = self.solver.solve(initial, problem)
        predictions = outcome.predictions or self._rollout(
            x0, c0, outcome.actions, self.model.theta, norm
        )
        S, R, C = (x.T.copy() for x in predictions)
        return PlanResult(
            actions=outcome.actions.T.copy(),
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
            value_in_energy=closed,
        )

    def _lower_start(self, given: NDArray, proposed: NDArray, problem: PlanningProblem) -> NDArray:
        """Whichever of two starts (action_dim x N) has the lower energy: the given one on a
        tie or when neither is finite, and the plan length is the given one's (under
        `variable_horizon`)."""
        kernel = self._starts
        kernel.bind(problem, np.concatenate([given, proposed], axis=1))
        kernel.trigger()
        given_energy, proposed_energy = kernel.outputs[kernel.index_out["E"]].ravel()
        better = np.isfinite(proposed_energy) and not given_energy <= proposed_energy
        return proposed if better else given


def _bounds(name: str, value: tuple[float, ...] | float) -> NDArray[np.float64]:
    values = value if isinstance(value, tuple) else (value,)
    if not values:
        raise InvalidArgument(name, value, "needs at least one entry")
    return np.array([check.finite_float(name, v) for v in values])
