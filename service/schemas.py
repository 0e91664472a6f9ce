"""Request and response bodies of the REST contract, one class per direction.

Every size a request can ask for is capped here, so the caps appear in the OpenAPI spec.
Pydantic lives only in `service/`; `to_core` methods convert to the core's dataclasses.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import textwrap
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from models import (
    ExperienceConfig,
    ModelConfig,
    Objective,
    PlannerConfig,
    PlanResult,
    StateTerm,
    Transitions,
)
from models.chain import MODES
from models.errors import InvalidArgument
from models.networks import ACTIVATIONS
from models.novelty import FEATURES, HIDDEN_UNITS
from models.objective import LOSSES
from models.optimizers import OPTIMIZERS
from models.planner import SAMPLING_DEFAULTS
from models.solvers import SOLVERS
from models.solvers.descent import STEP_RULES
from models.validation import MAX_VALUE, MAX_WEIGHT
from models.value import MAX_MODEL_ACTIONS, ValueConfig
from models.world_model import KINDS
from models.world_model import MAX_HIDDEN_LAYERS as MAX_CORE_LAYERS
from service.agent import MAX_STREAMS, AgentConfig
from service.costs import MAX_STEP_SECONDS, StepCost, mlp_weights, step_cost

# What one HTTP request may ask for. Each lies within the core's cap of the same name
# (tests/service/test_defaults.py); where it is tighter, it bounds what the core's caps do
# not: the seconds and memory it takes to build a requested agent, before the step-cost
# and replay-memory caps bound its steps.
MAX_DIM = 64
MAX_HIDDEN_UNITS = 256
MAX_HIDDEN_LAYERS = MAX_CORE_LAYERS
MAX_HORIZON = 128
MAX_ITERATIONS = 1000
MAX_BATCH = 5000
MAX_TERMS = 16
MAX_REPLAY = 200_000
MAX_SAMPLES = 4096
MAX_AGENT_BYTES = 256 * 2**20
"""Cap on the replay memory one agent may hold."""


class Body(BaseModel):
    """Strict JSON: unknown fields, non-finite numbers (NaN, Infinity) and values of the wrong
    type (a boolean for a number, say) are rejected."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


Number = Annotated[float, Field(ge=-MAX_VALUE, le=MAX_VALUE)]
"""A number that enters learning: finite, and small enough that its squares and sums cannot
overflow (`models.validation.MAX_VALUE`)."""
Vector = Annotated[list[Number], Field(min_length=1, max_length=MAX_DIM)]
RequestId = Annotated[str, Field(pattern=r"^[A-Za-z0-9._:-]{1,64}$")]
REQUEST_ID = (
    "The client's id of this step (1-64 letters, digits, . _ : -; a UUID, say): sent again "
    "with the id of the agent's last step, it gets that step's answer and is not applied "
    "again, so a step whose reply was lost (a timeout, a crash) can be retried safely; "
    "the last step's id with a different body is refused (422)"
)
Bound = Number | Vector
Hidden = Annotated[
    list[Annotated[int, Field(ge=1, le=MAX_HIDDEN_UNITS)]],
    Field(min_length=1, max_length=MAX_HIDDEN_LAYERS),
]


# Every choice a setting offers, as the core lists it: the contract's enums are the core's.
Kind = Literal[KINDS]
Activation = Literal[tuple(ACTIVATIONS)]
OptimizerName = Literal[tuple(OPTIMIZERS)]
StepRule = Literal[tuple(STEP_RULES)]
GradientMode = Literal[tuple(MODES)]
Solver = Literal[tuple(SOLVERS)]
Loss = Literal[LOSSES]


def core(config: type, name: str) -> Any:
    """The default of the core config's field `name`: the one source of every default the
    schema shows (tuples as the lists JSON has)."""
    field = next(f for f in dataclasses.fields(config) if f.name == name)
    value = field.default
    if value is dataclasses.MISSING:
        value = field.default_factory()
    return list(value) if isinstance(value, tuple) else value


def core_docs(config: type) -> dict[str, str]:
    """The docstrings under the core config's fields (PEP 257's attribute docstrings): the
    one source of the descriptions the schema shows for the core's settings."""
    body = ast.parse(textwrap.dedent(inspect.getsource(config))).body[0].body
    return {
        field.target.id: " ".join(doc.value.value.split())
        for field, doc in zip(body, body[1:], strict=False)
        if isinstance(field, ast.AnnAssign)
        and isinstance(doc, ast.Expr)
        and isinstance(doc.value, ast.Constant)
        and isinstance(doc.value.value, str)
    }


def described_by(config: type):
    """Give every field of the decorated schema that has no description of its own the core
    config's docstring of the same field."""

    def describe(schema: type[BaseModel]) -> type[BaseModel]:
        docs = core_docs(config)
        for name, field in schema.model_fields.items():
            if field.description is None and name in docs:
                field.description = docs[name]
        schema.model_rebuild(force=True)
        return schema

    return describe


def as_vector(value: float | list[float] | None) -> list[float] | None:
    """A reinforcement given as one number or as a list, as a list (None stays None)."""
    return [value] if isinstance(value, float | int) else value


def _tuple(value: float | list[float]) -> float | tuple[float, ...]:
    return tuple(value) if isinstance(value, list) else value


@described_by(ModelConfig)
class ModelSettings(Body):
    """The world model (section 2.1)."""

    kind: Kind = core(ModelConfig, "kind")
    hidden_sizes: Hidden = Field(core(ModelConfig, "hidden_sizes"))
    activation: Activation = core(ModelConfig, "activation")
    predict_delta: bool = core(ModelConfig, "predict_delta")
    binary_reinforcement: bool = core(ModelConfig, "binary_reinforcement")
    reinforcement_from_state: bool = core(ModelConfig, "reinforcement_from_state")
    observe_change: bool = Field(
        core(ModelConfig, "observe_change"),
        description="Also feed the network the state's change since the previous step",
    )
    optimizer: OptimizerName = core(ModelConfig, "optimizer")
    learning_rate: float = Field(core(ModelConfig, "learning_rate"), gt=0, le=10)
    batch_size: int = Field(core(ModelConfig, "batch_size"), ge=1, le=512)
    updates_per_transition: int = Field(core(ModelConfig, "updates_per_transition"), ge=1, le=20)
    window: int | None = Field(
        core(ModelConfig, "window"), ge=1, le=32, description="Default 1 (mlp), 8 (elman)"
    )
    replay_capacity: int = Field(
        core(ModelConfig, "replay_capacity"),
        ge=1,
        le=MAX_REPLAY,
        description="Transitions kept: a whole 100k-step run",
    )
    smoothing_weight_decay: float = Field(
        core(ModelConfig, "smoothing_weight_decay"), ge=0, le=1e3, description="0: no twin"
    )
    error_rate: float = Field(core(ModelConfig, "error_rate"), ge=1e-6, le=1)

    @model_validator(mode="after")
    def _default_window(self) -> ModelSettings:
        if self.window is None:
            self.window = 8 if self.kind == "elman" else 1
        return self


@described_by(PlannerConfig)
class PlannerSettings(Body):
    """Plan optimisation (section 2.2)."""

    horizon: int = Field(core(PlannerConfig, "horizon"), ge=1, le=MAX_HORIZON)
    iterations: int = Field(core(PlannerConfig, "iterations"), ge=0, le=MAX_ITERATIONS)
    step_rule: StepRule = Field(
        core(PlannerConfig, "step_rule"),
        description=(
            "adam: normalised steps in units of half the action range (no task needs its own "
            "step size); fixed: the paper's U <- U - eta(tau) dE/dU"
        ),
    )
    step_size: float | None = Field(
        core(PlannerConfig, "step_size"),
        ge=0,
        le=1e6,
        description="eta0; default 0.2 (adam, half ranges), 0.05 (fixed)",
    )
    step_decay: float = Field(core(PlannerConfig, "step_decay"), ge=0, le=10)
    gradient: GradientMode = core(PlannerConfig, "gradient")
    solver: Solver = core(PlannerConfig, "solver")
    samples: int | None = Field(
        core(PlannerConfig, "samples"),
        ge=1,
        le=MAX_SAMPLES,
        description="Plans sampled per iteration (cem, mppi: 500; cem+gradient: 64)",
    )
    sampling_iterations: int | None = Field(
        core(PlannerConfig, "sampling_iterations"),
        ge=1,
        le=100,
        description="Sampling iterations per plan (5; cem+gradient: 2)",
    )
    elites: int | None = Field(
        core(PlannerConfig, "elites"),
        ge=1,
        le=MAX_SAMPLES,
        description="CEM's elites (50; cem+gradient: 8)",
    )
    initial_std: float = Field(
        core(PlannerConfig, "initial_std"), ge=0, le=100, description="In half action ranges"
    )
    momentum: float = Field(
        core(PlannerConfig, "momentum"), ge=0, lt=1, description="CEM's smoothing of mean and std"
    )
    temperature: float = Field(
        core(PlannerConfig, "temperature"),
        ge=1e-6,
        le=1e6,
        description="MPPI's lambda, in stds of the population's energies",
    )
    variable_horizon: bool = core(PlannerConfig, "variable_horizon")
    exploration_noise: float = Field(
        0.0,
        ge=0,
        le=1e3,
        description="Std of the Gaussian noise added to each executed action, in half action "
        "ranges (the plan itself is kept noiseless; 0: none)",
    )
    tolerance: float = Field(core(PlannerConfig, "tolerance"), ge=0, le=1)
    min_improvement: float = Field(core(PlannerConfig, "min_improvement"), ge=0, le=MAX_VALUE)
    max_objective_terms: int = Field(core(PlannerConfig, "max_objective_terms"), ge=0, le=MAX_TERMS)
    smoothed_gradients: bool = core(PlannerConfig, "smoothed_gradients")
    ipopt_max_wall_time: float = Field(core(PlannerConfig, "ipopt_max_wall_time"), ge=1e-3, le=10)
    time_limit: float = Field(
        core(PlannerConfig, "time_limit"),
        ge=1e-3,
        le=60,
        description="Seconds a plan may take: past them a stepwise descent or a sampler "
        'answers its best plan so far with status "time_limit"',
    )


@described_by(StateTerm)
class StateTermSchema(Body):
    """weight * base^tau * (coefficients . s(tau) - target)^2."""

    coefficients: Vector
    target: Number = core(StateTerm, "target")
    weight: float = Field(core(StateTerm, "weight"), ge=0, le=MAX_VALUE)
    stage_weight_base: float = Field(core(StateTerm, "stage_weight_base"), ge=0, le=100)


@described_by(Objective)
class ObjectiveSchema(Body):
    """Eq. (3) plus quadratic state terms."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"reinforcement_target": 1.0},
                {
                    "terms": [
                        {"coefficients": [1.0, 0.0, 0.0, 0.0, 0.0], "target": 0.0, "weight": 0.1}
                    ]
                },
            ]
        }
    )

    reinforcement_target: Bound = core(Objective, "reinforcement_target")
    reinforcement_weight: Bound = core(Objective, "reinforcement_weight")
    stage_weight_base: float = Field(core(Objective, "stage_weight_base"), ge=0, le=100)
    reinforcement_loss: Loss = Field(
        core(Objective, "reinforcement_loss"),
        description="squared: eq. (3)'s half square of reinf' - reinf; pseudo_huber: "
        "sqrt(delta^2 + e^2) - delta, linear beyond delta of the target",
    )
    reinforcement_delta: float = Field(core(Objective, "reinforcement_delta"), ge=1e-6, le=1e6)
    terms: Annotated[list[StateTermSchema], Field(max_length=MAX_TERMS)] = []

    def to_core(self) -> Objective:
        """The core's `Objective`."""
        return Objective(
            reinforcement_target=_tuple(self.reinforcement_target),
            reinforcement_weight=_tuple(self.reinforcement_weight),
            stage_weight_base=self.stage_weight_base,
            reinforcement_loss=self.reinforcement_loss,
            reinforcement_delta=self.reinforcement_delta,
            terms=tuple(
                StateTerm(tuple(t.coefficients), t.target, t.weight, t.stage_weight_base)
                for t in self.terms
            ),
        )


@described_by(ExperienceConfig)
class ExperienceSettings(Body):
    """The experience network (section 2.3)."""

    enabled: bool = Field(
        False, description="Learn an experience network that proposes each initial plan"
    )
    hidden_sizes: Hidden = core(ExperienceConfig, "hidden_sizes")
    learning_rate: float = Field(core(ExperienceConfig, "learning_rate"), gt=0, le=10)
    batch_size: int = Field(core(ExperienceConfig, "batch_size"), ge=1, le=512)
    min_samples: int = Field(core(ExperienceConfig, "min_samples"), ge=0, le=MAX_REPLAY)
    replay_capacity: int = Field(core(ExperienceConfig, "replay_capacity"), ge=1, le=MAX_REPLAY)


@described_by(ValueConfig)
class ValueSettings(Body):
    """The learned cost-to-go J(s_N) that closes the chain of models."""

    enabled: bool = Field(
        True, description="Close the chain with a learned cost-to-go (false: the paper's energy)"
    )
    hidden_sizes: Hidden = core(ValueConfig, "hidden_sizes")
    activation: Activation = Field(
        core(ValueConfig, "activation"),
        description="square: holds a quadratic cost-to-go exactly (with nonnegative off)",
    )
    nonnegative: bool = Field(
        core(ValueConfig, "nonnegative"), description="Softplus on J's output: J >= 0, as costs are"
    )
    discount: float = Field(
        core(ValueConfig, "discount"), ge=0, le=0.9999, description="gamma of the cost-to-go"
    )
    weight: float = Field(
        core(ValueConfig, "weight"),
        ge=0,
        le=1e6,
        description="value_weight: energy + value_weight gamma^N J(s_N)",
    )
    learning_rate: float = Field(core(ValueConfig, "learning_rate"), gt=0, le=10)
    batch_size: int = Field(core(ValueConfig, "batch_size"), ge=1, le=1024)
    updates_per_transition: int = Field(core(ValueConfig, "updates_per_transition"), ge=1, le=20)
    target_rate: float = Field(
        core(ValueConfig, "target_rate"),
        ge=1e-6,
        le=1,
        description="Polyak rate of the target copy behind the TD targets",
    )
    n_step: int = Field(
        core(ValueConfig, "n_step"),
        ge=1,
        le=64,
        description="Transitions summed before the target copy bootstraps",
    )
    min_transitions: int = Field(
        core(ValueConfig, "min_transitions"),
        ge=0,
        le=MAX_REPLAY,
        description="TD steps before the planner uses J",
    )
    refit_steps: int = Field(
        core(ValueConfig, "refit_steps"),
        ge=1,
        le=100_000,
        description="TD steps re-fitting J when the objective changes",
    )
    novelty_weight: float = Field(
        core(ValueConfig, "novelty_weight"),
        ge=0,
        le=1e6,
        description="beta of the drive towards unvisited states: every stage energy, in the "
        "plan and in J's TD targets, gains beta * familiarity(s') = beta exp(-e(s')/e_bar), e "
        "the error of a random network distillation (RND) predictor; 0: off",
    )
    novelty_learning_rate: float = Field(
        core(ValueConfig, "novelty_learning_rate"),
        gt=0,
        le=10,
        description="Adam step size of the RND predictor",
    )
    initial_cost: float | None = Field(
        core(ValueConfig, "initial_cost"),
        ge=0,
        le=1e6,
        description="J before its first TD step, in average stage costs, at every state "
        "(0: optimistic, the cheapest stage cost); null: the random draw",
    )

    model_actions: int = Field(
        core(ValueConfig, "model_actions"),
        ge=0,
        le=MAX_MODEL_ACTIONS,
        description="K: actions drawn per replay state for one-step backups through the world "
        "model; the TD target is the lowest of the observed one and each action's "
        "(1 - gamma) c(f(s, a)) + gamma J(f(s, a)) (a feed-forward model without "
        "observe_change); 0: the observed target alone",
    )
    backup_margin: float = Field(
        core(ValueConfig, "backup_margin"),
        ge=0,
        le=1e6,
        description="m: a drawn action's backup lowers the TD target only by what it gains "
        "beyond m (average stage costs): min(observed, min_a backup(a) + m); 0: none",
    )

    def to_core(self, seed: int, jit: bool) -> ValueConfig | None:
        """The core's `ValueConfig`, or None when disabled."""
        if not self.enabled:
            return None
        settings = self.model_dump()
        settings.pop("enabled")
        settings["hidden_sizes"] = tuple(settings["hidden_sizes"])
        return ValueConfig(seed=seed, jit=jit, **settings)


PAPER_PRESET = {
    "model": {"hidden_sizes": [32], "updates_per_transition": 1},
    "planner": {"horizon": 4, "iterations": 10, "step_rule": "fixed", "solver": "gradient"},
    "value": {"enabled": False},
}
"""`"preset": "paper"`: the paper's planner (N = 4, 10 fixed steps of eta = 0.05, no
cost-to-go) and the model its rows here were measured with (32 units, one gradient step
per transition), under whatever the request sets itself."""


class AgentCreate(Body):
    """POST /v1/agents. Beyond each field's cap: planner.horizon x planner.iterations x
    network weights <= 1e9, and replay_capacity x (2 state_dim + action_dim +
    reinforcement_dim + context units) x 8 bytes <= 256 MiB."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"state_dim": 5, "action_dim": 1, "seed": 0, "planner": {"horizon": 8}},
                {"state_dim": 5, "action_dim": 1, "preset": "paper"},
            ]
        }
    )

    state_dim: int = Field(ge=1, le=MAX_DIM, description="Components of the state a step sends")
    action_dim: int = Field(ge=1, le=MAX_DIM, description="Components of the action it answers")
    reinforcement_dim: int = Field(
        1, ge=1, le=MAX_DIM, description="Reinforcement signals per step, each in [0, 1], 1 best"
    )
    action_low: Bound = Field(
        -1.0, description="Lower action bound: one value or one per component"
    )
    action_high: Bound = Field(
        1.0, description="Upper action bound: one value or one per component"
    )
    seed: int = Field(
        0, ge=0, le=2**32 - 1, description="Seeds every generator of the agent: one seed, one run"
    )
    learning: bool = Field(True, description="Learn online from every step")
    learn_after_reply: bool = Field(
        False,
        description=(
            "Answer each step before the world model's gradient steps on the newest "
            "transition, and take them while the simulator moves on: plans then come from "
            "a model trained on every transition but the newest (its normalisation and "
            "context include it). Same results whatever the timing."
        ),
    )
    preset: Literal["default", "paper"] = Field(
        "default",
        description=(
            "paper: N = 4, 10 iterations of the fixed step 0.05, no cost-to-go, under the "
            "settings the request gives itself"
        ),
    )
    model: ModelSettings = Field(ModelSettings(), description="The world model (section 2.1)")
    planner: PlannerSettings = Field(
        PlannerSettings(), description="Plan optimisation (section 2.2)"
    )
    objective: ObjectiveSchema = Field(
        ObjectiveSchema(), description="The energy the plan minimises (eq. 3); swappable"
    )
    experience: ExperienceSettings = Field(
        ExperienceSettings(), description="The experience network (section 2.3)"
    )
    value: ValueSettings = Field(
        ValueSettings(), description="The learned cost-to-go J closing the chain"
    )

    @model_validator(mode="before")
    @classmethod
    def _preset(cls, data):
        """Lay the preset's settings under the request's own, section by section."""
        if isinstance(data, dict) and data.get("preset") == "paper":
            data = dict(data)
            for section, settings in PAPER_PRESET.items():
                given = data.get(section)
                if given is None or isinstance(given, dict):
                    data[section] = {**settings, **(given or {})}
        return data

    @model_validator(mode="after")
    def _bounded_cost(self) -> AgentCreate:
        """Each size is capped on its own; their products must stay bounded too (the sizes
        as the core's `Architecture` counts them)."""
        try:
            arch = self._model_config(jit=False).architecture
            core = self._planner_config(jit=False)
        except InvalidArgument:
            return self  # inconsistent settings: `to_core` names them
        cost = self.step_cost(arch, core)
        if cost.total > MAX_STEP_SECONDS:
            raise ValueError(
                f"a step would take about {cost.total:.2g} s on the slowest path ({cost.parts()}),"
                f" over the {MAX_STEP_SECONDS:g} s cap: plan fewer stages, iterations or "
                f"samples, learn in fewer or smaller batches, or use smaller networks"
            )
        row = 2 * self.state_dim + self.action_dim + self.reinforcement_dim + arch.context_dim
        replay_bytes = self.model.replay_capacity * row * 8
        if replay_bytes > MAX_AGENT_BYTES:
            raise ValueError(
                f"model.replay_capacity={self.model.replay_capacity} needs {replay_bytes} bytes "
                f"of replay memory, over {MAX_AGENT_BYTES}"
            )
        return self

    def step_cost(self, arch, core: PlannerConfig) -> StepCost:
        """What one step of this agent costs on the slowest path (`service.costs`)."""
        planner, model, value, experience = self.planner, self.model, self.value, self.experience
        rollouts = 0
        if planner.solver in SAMPLING_DEFAULTS:
            rollouts = core.resolved("samples") * core.resolved("sampling_iterations")
        input_dim = self.state_dim + arch.context_dim
        return step_cost(
            horizon=planner.horizon,
            iterations=planner.iterations,
            rollouts=rollouts,
            model_weights=arch.n_weights,
            model_updates=model.updates_per_transition * model.batch_size * model.window,
            twin=model.smoothing_weight_decay > 0,
            value_weights=mlp_weights([self.state_dim, *value.hidden_sizes, 1])
            if value.enabled
            else 0,
            value_updates=value.updates_per_transition,
            value_batch=value.batch_size,
            drive_weights=2 * mlp_weights([self.state_dim, HIDDEN_UNITS, FEATURES])
            if value.enabled and value.novelty_weight > 0
            else 0,
            value_window=value.n_step,
            value_backups=value.model_actions if value.enabled else 0,
            experience_weights=mlp_weights([input_dim, *experience.hidden_sizes, self.action_dim])
            if experience.enabled
            else 0,
            experience_batch=experience.batch_size,
        )

    def _model_config(self, jit: bool) -> ModelConfig:
        model_settings = self.model.model_dump()
        model_settings["hidden_sizes"] = tuple(model_settings["hidden_sizes"])
        return ModelConfig(
            state_dim=self.state_dim,
            action_dim=self.action_dim,
            reinforcement_dim=self.reinforcement_dim,
            seed=self.seed,
            jit=jit,
            **model_settings,
        )

    def _planner_config(self, jit: bool) -> PlannerConfig:
        settings = self.planner.model_dump()
        settings.pop("exploration_noise")  # the controller's
        return PlannerConfig(
            action_low=_tuple(self.action_low),
            action_high=_tuple(self.action_high),
            seed=self.seed,
            jit=jit,
            **settings,
        )

    def to_core(self, jit: bool) -> AgentConfig:
        """The core configuration; raises `InvalidArgument` on inconsistent values."""
        model = self._model_config(jit)
        planner = self._planner_config(jit)
        e = self.experience
        experience = (
            ExperienceConfig(
                hidden_sizes=tuple(e.hidden_sizes),
                learning_rate=e.learning_rate,
                batch_size=e.batch_size,
                min_samples=e.min_samples,
                replay_capacity=e.replay_capacity,
                seed=self.seed,
            )
            if e.enabled
            else None
        )
        return AgentConfig(
            model=model,
            planner=planner,
            objective=self.objective.to_core(),
            experience=experience,
            value=self.value.to_core(self.seed, jit),
            exploration_noise=self.planner.exploration_noise,
            learning=self.learning,
            learn_after_reply=self.learn_after_reply,
            seed=self.seed,
        )


CostToGoState = Literal["off", "learning", "refitting", "ready"]
"""The learned cost-to-go's state, in GET agent and in /metrics."""


class AgentStatistics(BaseModel):
    """What an agent has done so far."""

    steps: int
    episodes: int
    transitions: int
    plans: int
    model_error: float | None
    last_plan_ms: float | None
    compiled: bool = Field(description="The planner runs compiled C (JIT builds in background)")
    jit_pending: bool = Field(
        description="Kernels are still compiling (the numbers are the same either way; runs "
        "that time their plans wait for false)"
    )
    cost_to_go: CostToGoState = Field(
        "off",
        description=(
            "The learned cost-to-go: off, learning (too few TD steps yet), refitting (to a "
            "swapped objective) or ready (in the energy)"
        ),
    )
    value_td_error: float | None = Field(
        None, description="Recent root mean squared TD error of the cost-to-go, energy units"
    )
    novelty_error: float | None = Field(
        None,
        description="e_bar, the novelty drive's running mean RND error on the states it "
        "trained on (null: no drive, or not trained yet)",
    )
    warnings: list[str] = Field(
        [], description="What runs slower than it should: a compilation that failed, say"
    )


class AgentInfo(BaseModel):
    """An agent: its id, its full configuration and its statistics."""

    agent_id: str
    owner: str = Field(
        "", description='The tenant that created it ("" when the server checks no tokens)'
    )
    loaded: bool = Field(
        True,
        description="In memory; false: kept in the store, rebuilt at its next request (an "
        "agent idle for `idle_seconds` leaves memory)",
    )
    config: AgentCreate
    statistics: AgentStatistics | None = Field(
        description="What it has done (null while it is not in memory)"
    )


class TraceSteps(BaseModel):
    """One column per quantity, one entry per step noted."""

    step: list[int] = Field(description="The step's number in the trace")
    reinforcement: list[float | None] = Field(
        description="The reinforcement the step brought (mean over components; null at an "
        "episode's start)"
    )
    model_error: list[float | None] = Field(description="The world model's error after it")
    td_error: list[float | None] = Field(description="The cost-to-go's TD error after it")
    plan_ms: list[float | None] = Field(description="The plan's time (null: no plan)")
    step_ms: list[float] = Field(description="The agent's whole time on the step")


class TraceReturns(BaseModel):
    """One column per quantity, one entry per episode ended."""

    episode: list[int] = Field(description="The episode's number in the trace")
    stream: list[int] = Field(description="The environment of a batched step (0 otherwise)")
    return_: list[float] = Field(alias="return", description="Sum of its reinforcements")
    steps: list[int] = Field(description="Steps it took")


class AgentTrace(BaseModel):
    """`GET /v1/agents/{id}/trace`: the agent's recent steps and episode returns, as the
    live view plots them. In memory only (the newest 2,000 of each), never learned from."""

    agent_id: str
    next_step: int = Field(description="Ask for `step` = this next time, to get only what is new")
    next_episode: int = Field(description="The same for `episode`")
    steps: TraceSteps
    returns: TraceReturns


class AgentList(BaseModel):
    """GET /v1/agents."""

    agents: list[AgentInfo]


class StepRequest(Body):
    """One simulator step: the state arrived in and the reinforcement received there."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"state": [0.0, 1.0, 0.0, 0.2, -0.1], "reinforcement": None},
                {"state": [0.0, 1.0, 0.0, 0.2, -0.1], "reinforcement": 0.8},
                {"state": [0.0, 1.0, 0.0, 0.2, -0.1], "reinforcement": 0.1, "terminal": True},
            ]
        }
    )

    state: Vector
    reinforcement: Number | Vector | None = Field(
        None, description="Received on arriving in `state`; null at the start of an episode"
    )
    terminal: bool = Field(False, description="The episode ended in `state`, which absorbs")
    truncated: bool = Field(
        False, description="The episode ended by a time limit: `state` is not absorbing"
    )
    request_id: RequestId | None = Field(None, description=REQUEST_ID)


class BatchStepRequest(Body):
    """One step of K environments at once (a vectorised simulator): entry k of each list
    belongs to environment k, which is the agent's stream k, with its own previous step,
    shifted plan and recurrent context (`/step` drives stream 0)."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"states": [[0.0, 1.0, 0.0, 0.2, -0.1], [0.1, 1.0, 0.0, 0.0, 0.3]]},
                {
                    "states": [[0.0, 1.0, 0.0, 0.2, -0.1], [0.1, 1.0, 0.0, 0.0, 0.3]],
                    "reinforcements": [0.8, 0.6],
                    "terminals": [False, True],
                },
            ]
        }
    )

    states: Annotated[list[Vector], Field(min_length=1, max_length=MAX_STREAMS)]
    reinforcements: (
        Annotated[list[Number | Vector | None], Field(max_length=MAX_STREAMS)] | None
    ) = Field(None, description="One per state (null: each environment starts an episode)")
    terminals: Annotated[list[bool], Field(max_length=MAX_STREAMS)] | None = Field(
        None, description="One per state (null: none ended)"
    )
    truncated: Annotated[list[bool], Field(max_length=MAX_STREAMS)] | None = Field(
        None, description="One per state (null: none was cut by a time limit)"
    )
    request_id: RequestId | None = Field(None, description=REQUEST_ID)

    def columns(self) -> dict[str, list]:
        """The keyword arguments of `Agent.step_batch`, every list one per state."""
        k = len(self.states)
        return {
            "states": self.states,
            "reinforcements": (
                [as_vector(r) for r in self.reinforcements]
                if self.reinforcements is not None
                else [None] * k
            ),
            "terminals": self.terminals if self.terminals is not None else [False] * k,
            "truncated": self.truncated if self.truncated is not None else [False] * k,
            "request_id": self.request_id,
        }


class PlanRequest(Body):
    """Plan from `state` without recording or learning anything."""

    model_config = ConfigDict(
        json_schema_extra={"examples": [{"state": [0.0, 1.0, 0.0, 0.2, -0.1]}]}
    )

    state: Vector
    initial_plan: Annotated[list[Vector], Field(max_length=MAX_HORIZON)] | None = None


class PlanResponse(BaseModel):
    """The action to execute and the plan behind it."""

    action: list[float] | None = Field(description="null when the step was terminal")
    plan: list[list[float]] = Field(description="N x action_dim")
    predicted_states: list[list[float]]
    predicted_reinforcement: list[list[float]] = Field(description="N x reinforcement_dim")
    energy: list[float | None] = Field(description="Energy trace, one entry per iteration + 1")
    iterations: int
    horizon: int
    status: str
    model_error: float | None
    solve_ms: float
    cost_to_go: bool = Field(False, description="The learned cost-to-go was in this energy")

    @classmethod
    def from_result(
        cls, result: PlanResult | None, model_error: float | None, with_action: bool = True
    ) -> PlanResponse:
        """Translate a core `PlanResult` (None: a terminal step)."""
        if result is None:
            return cls(
                action=None,
                plan=[],
                predicted_states=[],
                predicted_reinforcement=[],
                energy=[],
                iterations=0,
                horizon=0,
                status="terminal",
                model_error=model_error,
                solve_ms=0.0,
            )
        return cls(
            action=result.actions[0].tolist() if with_action else None,
            plan=result.actions.tolist(),
            predicted_states=result.states.tolist(),
            predicted_reinforcement=result.reinforcements.tolist(),
            energy=[e if math.isfinite(e) else None for e in result.energies],
            iterations=result.iterations,
            horizon=result.horizon,
            status=result.status,
            model_error=model_error,
            solve_ms=result.solve_time * 1e3,
            cost_to_go=result.cost_to_go,
        )


class BatchStepResponse(BaseModel):
    """The answer to a batched step: what `/step` answers, once per environment."""

    steps: list[PlanResponse]


class Transition(Body):
    """One recorded transition."""

    state: Vector
    action: Vector
    next_state: Vector
    reinforcement: Number | Vector
    terminal: bool = False
    truncated: bool = Field(False, description="The episode ended here by a time limit")


class TransitionBatch(Body):
    """POST /v1/agents/{agent_id}/transitions."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "transitions": [
                        {
                            "state": [0.0, 1.0, 0.0, 0.2, -0.1],
                            "action": [0.5],
                            "next_state": [0.01, 1.0, 0.0, 0.25, -0.1],
                            "reinforcement": 0.9,
                        }
                    ]
                }
            ]
        }
    )

    transitions: Annotated[list[Transition], Field(min_length=1, max_length=MAX_BATCH)]

    def to_core(self) -> Transitions:
        """The core's batch: one list per field, the rows as sent (checked by the model)."""
        rows = self.transitions
        return Transitions(
            states=[t.state for t in rows],
            actions=[t.action for t in rows],
            next_states=[t.next_state for t in rows],
            reinforcements=[as_vector(t.reinforcement) for t in rows],
            terminals=[t.terminal for t in rows],
            truncated=[t.truncated for t in rows],
        )


class TransitionsAccepted(BaseModel):
    """How a batch went."""

    accepted: int
    transitions: int
    model_error: float | None


Weights = Annotated[
    list[Annotated[float, Field(ge=-MAX_WEIGHT, le=MAX_WEIGHT)]], Field(max_length=5_000_000)
]


class NormalizerState(Body):
    """Running statistics of one normaliser: `count` vectors seen, their `mean` and their sum
    of squared deviations `m2` (Welford's), which cannot be negative."""

    count: int = Field(ge=0, le=2**53, description="Exact as a float up to 2^53")
    mean: Annotated[list[Number], Field(max_length=1024)]
    m2: Annotated[list[Annotated[float, Field(ge=0)]], Field(max_length=1024)]


class ModelWeights(Body):
    """GET/PUT /v1/agents/{agent_id}/model: the learned numbers as JSON."""

    theta: Weights
    twin_theta: Weights | None = None
    normalizers: dict[Literal["s", "a", "y", "r"], NormalizerState]
    experience_phi: Weights | None = None
    experience_normalizer: NormalizerState | None = None
    value_phi: Weights | None = Field(None, description="The cost-to-go's weights")
    value_phi_target: Weights | None = Field(None, description="Its target copy")
    value_updates: int | None = Field(
        None,
        ge=0,
        le=10**12,
        description="TD steps J has taken (it is in the energy from min_transitions on); "
        "weights given without it count as trained",
    )
    novelty_psi: Weights | None = Field(None, description="The novelty drive's RND predictor")
    novelty_chi: Weights | None = Field(None, description="Its fixed random target network")
    novelty_mean_error: float | None = Field(
        None,
        ge=0,
        le=1e300,
        description="e_bar, the running mean of the predictor's error (null: not yet trained, "
        "the drive is off)",
    )


class Problem(BaseModel):
    """An RFC 9457 problem: every error response has this body."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str = Field(description="Names the field and the value at fault")
    instance: str | None = None
    errors: list[dict[str, str]] | None = None
