"""The agent as the service holds it: the core's agent (`models/agent/`) with what serving it
needs besides its numbers: the settings it shows, its tenant, when it was last used, who to
tell when it goes, its predicted step time and the live view's trace.

Routes only translate JSON; everything an agent does to its numbers happens in the core.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from worldplan.models.agent import Agent, AgentConfig
from worldplan.models.objective import Objective
from worldplan.service.trace import Trace


class ServedAgent(Agent):
    """An agent of the service."""

    def __init__(
        self, agent_id: str, config: AgentConfig, request: dict | None = None, owner: str = ""
    ) -> None:
        super().__init__(agent_id, config)
        self.request = request or {}
        """The creation body with every default filled in, as the service shows it (its
        objective the current one)."""
        self.owner = owner
        """The tenant that created it ("" without authentication; `service/auth.py`)."""
        self.last_used = time.monotonic()
        """When a request last reached it (the registry unloads idle agents)."""
        self.replaced = False
        """Set with `deleted` when a durable registry replaced the agent by its stored self."""
        self.on_delete: list[Callable[[], None]] = []
        """Called once the agent is deleted (open streams close themselves)."""
        self.step_time = None
        """The service's predicted time of one step of these settings, once asked for."""
        self.trace = Trace()  # for the live view; never learned from or stored

    def _swap(self, objective: Objective) -> None:
        super()._swap(objective)
        self.request = {**self.request, "objective": objective.to_dict()}
