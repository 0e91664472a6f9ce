"""Where agents live: a small interface, and the in-memory registry behind it."""

from __future__ import annotations

import threading
import uuid
from abc import ABC, abstractmethod

from models.errors import NotFound, WorldplanError
from service.agent import Agent, AgentConfig


class RegistryFull(WorldplanError):
    """No room for another agent."""


class AgentRegistry(ABC):
    """Creates, finds and deletes agents."""

    @abstractmethod
    def create(self, config: AgentConfig, request: dict) -> Agent:
        """Build and store a new agent; `request` is its creation body with defaults."""

    @abstractmethod
    def get(self, agent_id: str) -> Agent:
        """The agent, or `NotFound`."""

    @abstractmethod
    def delete(self, agent_id: str) -> None:
        """Remove the agent and mark it `deleted`, or `NotFound`."""

    @abstractmethod
    def all(self) -> list[Agent]:
        """Every agent, oldest first."""


class MemoryRegistry(AgentRegistry):
    """Agents in a dict, guarded by a lock; lost when the process ends."""

    def __init__(self, max_agents: int) -> None:
        self.max_agents = max_agents
        self._agents: dict[str, Agent] = {}
        self._building = 0
        self._lock = threading.Lock()

    def create(self, config: AgentConfig, request: dict) -> Agent:
        with self._lock:  # a slot is reserved before the build, so concurrent creates count
            if len(self._agents) + self._building >= self.max_agents:
                raise RegistryFull(f"at most {self.max_agents} agents; delete one first")
            self._building += 1
        try:
            agent = Agent(uuid.uuid4().hex[:16], config, request)  # outside the lock: slow
            with self._lock:
                self._agents[agent.id] = agent
        finally:
            with self._lock:
                self._building -= 1
        return agent

    def get(self, agent_id: str) -> Agent:
        try:
            return self._agents[agent_id]
        except KeyError:
            raise NotFound("agent", agent_id) from None

    def delete(self, agent_id: str) -> None:
        with self._lock:
            agent = self._agents.pop(agent_id, None)
        if agent is None:
            raise NotFound("agent", agent_id)
        agent.retire()
        for notify in list(agent.on_delete):  # open streams close
            notify()

    def all(self) -> list[Agent]:
        with self._lock:
            return list(self._agents.values())
