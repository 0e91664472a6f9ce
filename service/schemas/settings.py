"""An agent's settings, one class per section of the creation body, each mirroring a core
config (its defaults and descriptions taken from it) and converting to it."""

from __future__ import annotations

from typing import Annotated

from pydantic import ConfigDict, Field, model_validator

from worldplan.models import (
    ExperienceConfig,
    ModelConfig,
    Objective,
    PlannerConfig,
    StateTerm,
)
from worldplan.models.experience import MAX_VALUE_STEPS
from worldplan.models.validation import MAX_VALUE
from worldplan.models.value import MAX_HEADS, MAX_MODEL_ACTIONS, ValueConfig
from worldplan.service.schemas.fields import (
    MAX_HORIZON,
    MAX_ITERATIONS,
    MAX_RECORDED,
    MAX_REPLAY,
    MAX_SAMPLES,
    MAX_TERMS,
    Activation,
    BackupActions,
    Body,
    Bound,
    GradientMode,
    Hidden,
    Kind,
    Loss,
    Number,
    OptimizerName,
    Solver,
    StepRule,
    Vector,
    as_tuple,
    core,
    described_by,
)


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
        description="Plans sampled per iteration (cem, mppi: 500; before the descent: 64)",
    )
    sampling_iterations: int | None = Field(
        core(PlannerConfig, "sampling_iterations"),
        ge=1,
        le=100,
        description="Sampling iterations per plan (5; before the descent: 2)",
    )
    elites: int | None = Field(
        core(PlannerConfig, "elites"),
        ge=1,
        le=MAX_SAMPLES,
        description="CEM's elites (50; before the descent: 8)",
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
    experience_start: bool = core(PlannerConfig, "experience_start")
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
    record_plans: bool = Field(
        core(PlannerConfig, "record_plans"),
        description="Every reply also carries `plans`: the descent's iterates, the initial plan "
        "first (Fig. 3b of the paper); (iterations + 1) x horizon x action_dim at most "
        f"{MAX_RECORDED:,} numbers",
    )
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
            reinforcement_target=as_tuple(self.reinforcement_target),
            reinforcement_weight=as_tuple(self.reinforcement_weight),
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
    value_weight: float = Field(
        core(ExperienceConfig, "value_weight"),
        ge=0,
        le=1e6,
        description="lambda: each gradient step also lowers lambda times the network's own "
        "cost-to-go through value_steps world-model copies closed by J (one copy: (1 - gamma) "
        "c(f(s, pi(s))) + gamma net(f(s, pi(s)))), as TD-MPC2's policy ascends its Q (needs "
        "the cost-to-go and a world model without context); 0: imitating the planner alone, "
        "the paper's",
    )
    value_steps: int = Field(
        core(ExperienceConfig, "value_steps"),
        ge=1,
        le=MAX_VALUE_STEPS,
        description="K: the value term rolls the network through K world-model copies "
        "before J closes it (1: the one-step backup)",
    )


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

    backup_actions: BackupActions = Field(
        core(ValueConfig, "backup_actions"),
        description="Where the backups' K actions come from: uniform within the bounds, or "
        "(experience) the first of each state's the experience network's proposal there, so "
        "that J backs up through the policy that proposes the plans (needs experience and "
        "model_actions >= 1)",
    )

    heads: int = Field(
        core(ValueConfig, "heads"),
        ge=1,
        le=MAX_HEADS,
        description="Networks in J's ensemble: the plan uses their mean, TD targets the "
        "highest of their target copies (pessimistic); 1: one network",
    )

    def to_core(self, seed: int, jit: bool) -> ValueConfig | None:
        """The core's `ValueConfig`, or None when disabled."""
        if not self.enabled:
            return None
        settings = self.model_dump()
        settings.pop("enabled")
        settings["hidden_sizes"] = tuple(settings["hidden_sizes"])
        return ValueConfig(seed=seed, jit=jit, **settings)
