"""Creating an agent (with the step-time model behind its caps), and what GET shows of one: its
info, statistics and trace."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from worldplan.models import (
    ExperienceConfig,
    ModelConfig,
    PlannerConfig,
)
from worldplan.models.agent.config import PAPER_PRESET, AgentConfig
from worldplan.models.errors import InvalidArgument
from worldplan.models.novelty import FEATURES, HIDDEN_UNITS
from worldplan.models.planner import SAMPLING_DEFAULTS
from worldplan.service.schemas.fields import (
    MAX_AGENT_BYTES,
    MAX_DIM,
    MAX_RECORDED,
    Body,
    Bound,
    as_tuple,
)
from worldplan.service.schemas.settings import (
    ExperienceSettings,
    ModelSettings,
    ObjectiveSchema,
    PlannerSettings,
    ValueSettings,
)
from worldplan.service.step_time import MAX_STEP_SECONDS, StepTime, mlp_weights, step_time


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
    def _bounded_work(self) -> AgentCreate:
        """Each size is capped on its own; their products must stay bounded too (the sizes
        as the core's `Architecture` counts them)."""
        recorded = (self.planner.iterations + 1) * self.planner.horizon * self.action_dim
        if self.planner.record_plans and recorded > MAX_RECORDED:
            raise ValueError(
                f"planner.record_plans=true would put {recorded} numbers of plans in every "
                f"reply ((iterations + 1) x horizon x action_dim), over {MAX_RECORDED}"
            )
        try:
            arch = self._model_config(jit=False).architecture
            core = self._planner_config(jit=False)
        except InvalidArgument:
            return self  # inconsistent settings: `to_core` names them
        predicted = self.step_time(arch, core)
        if predicted.total > MAX_STEP_SECONDS:
            raise ValueError(
                f"a step would take about {predicted.total:.2g} s on the slowest path "
                f"({predicted.parts()}), over the {MAX_STEP_SECONDS:g} s cap: plan fewer "
                "stages, iterations or samples, learn in fewer or smaller batches, or use "
                "smaller networks"
            )
        row = 2 * self.state_dim + self.action_dim + self.reinforcement_dim + arch.context_dim
        replay_bytes = self.model.replay_capacity * row * 8
        if replay_bytes > MAX_AGENT_BYTES:
            raise ValueError(
                f"model.replay_capacity={self.model.replay_capacity} needs {replay_bytes} bytes "
                f"of replay memory, over {MAX_AGENT_BYTES}"
            )
        return self

    def step_time(self, arch, core: PlannerConfig) -> StepTime:
        """How long one step of this agent takes on the slowest path (`service.step_time`)."""
        planner, model, value, experience = self.planner, self.model, self.value, self.experience
        rollouts = 0
        if planner.solver in SAMPLING_DEFAULTS:
            rollouts = core.resolved("samples") * core.resolved("sampling_iterations")
        starts = planner.experience_start and experience.enabled
        if starts:  # the energies of the shifted plan and of the network's
            rollouts += 2
        input_dim = self.state_dim + arch.context_dim
        return step_time(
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
            experience_backups=experience.value_steps
            if experience.enabled and value.enabled and experience.value_weight > 0
            else 0,
            proposals=1 if starts else 0,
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
            action_low=as_tuple(self.action_low),
            action_high=as_tuple(self.action_high),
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
                value_weight=e.value_weight,
                value_steps=e.value_steps,
                seed=self.seed,
                jit=jit,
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


ValueState = Literal["off", "learning", "refitting", "ready"]
"""The learned cost-to-go's state, in GET agent and in /metrics."""


class AgentStatistics(BaseModel):
    """What an agent has done so far."""

    steps: int = Field(description="Steps learned from (evaluation steps not counted)")
    episodes: int
    transitions: int
    plans: int
    evaluation_steps: int = Field(
        0, description="Steps of the frozen agent (`evaluate: true`): nothing learned"
    )
    model_error: float | None
    last_plan_ms: float | None
    compiled: bool = Field(description="The planner runs compiled C (JIT builds in background)")
    jit_pending: bool = Field(
        description="Kernels are still compiling (the numbers are the same either way; runs "
        "that time their plans wait for false)"
    )
    value_state: ValueState = Field(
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
