"""What an agent is built from, and what it counts."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from worldplan.models.experience import ExperienceConfig
from worldplan.models.objective import Objective
from worldplan.models.planner import PlannerConfig
from worldplan.models.value import ValueConfig
from worldplan.models.world_model import ModelConfig


@dataclass(frozen=True, slots=True)
class AgentConfig:
    """Everything an agent is built from."""

    model: ModelConfig
    planner: PlannerConfig
    objective: Objective
    experience: ExperienceConfig | None
    value: ValueConfig | None = None
    """The learned cost-to-go that closes the chain (None: the paper's energy)."""
    exploration_noise: float = 0.0
    learning: bool = True
    learn_after_reply: bool = False
    """Leave the world model's gradient steps on the newest transition until after `step`
    has answered (see `Agent.train_pending`)."""
    seed: int = 0


@dataclass(slots=True)
class Statistics:
    """Counters shown by GET /v1/agents/{id}."""

    steps: int = 0
    episodes: int = 0
    transitions: int = 0
    plans: int = 0
    evaluation_steps: int = 0
    """Steps of the frozen agent (`evaluate`), which `steps` does not count."""
    last_plan_ms: float | None = None
    created: float = field(default_factory=time.time)


PAPER_PRESET = {
    "model": {"hidden_sizes": [32], "updates_per_transition": 1},
    "planner": {"horizon": 4, "iterations": 10, "step_rule": "fixed", "solver": "gradient"},
    "value": {"enabled": False},
}
"""`"preset": "paper"`, section by section under whatever a request sets itself: the paper's
planner (N = 4, 10 fixed steps of eta = 0.05, no cost-to-go) and the model its rows here
were measured with (32 units, one gradient step per transition)."""
