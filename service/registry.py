"""Where agents live: a small interface, the in-memory registry behind it, and the durable
registry that backs each agent by the SQLite store."""

from __future__ import annotations

import logging
import threading
import time
import uuid
from abc import ABC, abstractmethod
from collections.abc import Callable

from models.errors import NotFound, WorldplanError
from service.agent import Agent, AgentConfig
from service.snapshots import load_checked
from service.store import AgentStore, StoredAgent, StoreError, decode_state, encode_state

log = logging.getLogger(__name__)


class RegistryFull(WorldplanError):
    """No room for another agent."""


def new_id() -> str:
    """A new agent's id: 16 hex digits."""
    return uuid.uuid4().hex[:16]


class AgentRegistry(ABC):
    """Creates, finds and deletes agents."""

    @abstractmethod
    def create(
        self,
        config: AgentConfig,
        request: dict,
        state: dict | None = None,
        agent_id: str | None = None,
        owner: str = "",
    ) -> Agent:
        """Build and store a new agent; `request` is its creation body with defaults, and
        `state` what a snapshot holds of it (`service/snapshots.py`), if it comes from one;
        its id is `agent_id` (chosen by whoever hosts it) or a new one; `owner` the tenant
        that creates it."""

    @abstractmethod
    def get(self, agent_id: str) -> Agent:
        """The agent, or `NotFound`."""

    @abstractmethod
    def delete(self, agent_id: str) -> None:
        """Remove the agent and mark it `deleted`, or `NotFound`."""

    @abstractmethod
    def all(self) -> list[Agent]:
        """Every agent, oldest first."""

    @abstractmethod
    def open(self) -> None:
        """Bring back the agents a store holds (at start-up)."""

    @abstractmethod
    def close(self) -> None:
        """Keep what must outlive the process (at shutdown)."""


class MemoryRegistry(AgentRegistry):
    """Agents in a dict, guarded by a lock; lost when the process ends."""

    def __init__(self, max_agents: int) -> None:
        self.max_agents = max_agents
        self._agents: dict[str, Agent] = {}
        self._building = 0
        self._lock = threading.Lock()

    def create(
        self,
        config: AgentConfig,
        request: dict,
        state: dict | None = None,
        agent_id: str | None = None,
        owner: str = "",
    ) -> Agent:
        with self._lock:  # a slot is reserved before the build, so concurrent creates count
            if len(self._agents) + self._building >= self.max_agents:
                raise RegistryFull(f"at most {self.max_agents} agents; delete one first")
            self._building += 1
        try:
            agent = Agent(agent_id or new_id(), config, request, owner)  # outside the lock: slow
            if state is not None:
                load_checked(agent, state)  # refused whole: no agent is added
                agent.finish_replay()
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

    def open(self) -> None:
        """Nothing to bring back: agents in memory start with the process."""

    def close(self) -> None:
        """Nothing to keep: agents in memory end with the process."""


class DurableRegistry(MemoryRegistry):
    """Agents in memory, each backed by the SQLite store (`service/store.py`): its creation
    request and first snapshot are committed before the creation is answered, every request
    that changes it before its reply (the agent's `journal`), a snapshot every
    `snapshot_every` logged requests or `snapshot_seconds`, and one of every agent at
    `close`. `open` brings every stored agent back as it was."""

    def __init__(
        self,
        max_agents: int,
        open_store: Callable[[], AgentStore],
        build: Callable[[dict], AgentConfig],
        snapshot_every: int = 1000,
        snapshot_seconds: float = 300.0,
    ) -> None:
        super().__init__(max_agents)
        self.open_store, self.build = open_store, build
        self.snapshot_every, self.snapshot_seconds = snapshot_every, snapshot_seconds
        self.store: AgentStore | None = None
        self._unloaded: set[str] = set()
        """Agents whose reload failed too (the store was unreachable): rebuilt from the
        store on their next request, one at a time (`_rebuilding`)."""
        self._rebuilding = threading.Lock()

    def open(self) -> None:
        """Open the store and rebuild every stored agent: its snapshot, then its log (once:
        a second call does nothing)."""
        if self.store is not None:
            return
        self.store = self.open_store()
        for stored in self.store.agents():
            self._adopt(stored)

    def restore(self, agent_id: str) -> Agent | None:
        """Open the store and rebuild the one agent `agent_id` from it, if it holds that
        agent (an agent's own process, recreated after its death, does this)."""
        if self.store is None:
            self.store = self.open_store()
        if agent_id not in self.store.ids():
            return None
        return self._adopt(self.store.agent(agent_id))

    def _adopt(self, stored: StoredAgent) -> Agent:
        try:
            agent = self._rebuilt(stored)
        except (ValueError, KeyError, TypeError) as exc:  # settings this version refuses
            raise StoreError(
                f"store {self.store.where}: agent {stored.id} cannot be rebuilt ({exc})"
            ) from None
        with self._lock:
            self._agents[agent.id] = agent
        return agent

    def create(
        self,
        config: AgentConfig,
        request: dict,
        state: dict | None = None,
        agent_id: str | None = None,
        owner: str = "",
    ) -> Agent:
        agent = super().create(config, request, state, agent_id, owner)
        try:
            self.store.add_agent(agent.id, agent.request, encode_state(agent.state_dict()), owner)
        except StoreError:
            super().delete(agent.id)
            raise
        agent.journal = Journal(self, agent, 0)
        return agent

    def delete(self, agent_id: str) -> None:
        self.get(agent_id)  # an unloaded agent is rebuilt first (a 503 while the store is down)
        super().delete(agent_id)  # retired after the request it is serving: no more logging
        try:
            self.store.delete(agent_id)
        except StoreError:  # still stored, so it still exists
            with self._lock:
                self._agents[agent_id] = self._rebuilt(self.store.agent(agent_id))
            raise

    def get(self, agent_id: str) -> Agent:
        """The agent; one unloaded after a failed write is rebuilt from the store first (a
        StoreError while the store is still unreachable)."""
        try:
            return super().get(agent_id)
        except NotFound:
            if agent_id not in self._unloaded:
                raise
        with self._rebuilding:  # one rebuild, however many requests wait for it
            if agent_id in self._agents:
                return self._agents[agent_id]
            agent = self._rebuilt(self.store.agent(agent_id))
            with self._lock:
                self._agents[agent_id] = agent
                self._unloaded.discard(agent_id)
            return agent

    def close(self) -> None:
        """Snapshot every agent (after the request it is serving), then close the store."""
        for agent in self.all():
            with agent.lock:
                if isinstance(agent.journal, Journal):
                    try:
                        agent.journal.snapshot()
                    except StoreError as exc:  # its log is committed: nothing is lost
                        log.warning("no snapshot of agent %s at shutdown: %s", agent.id, exc)
        self.store.close()

    def reload(self, agent: Agent) -> None:
        """After a failed write (the caller holds the agent's lock): replace the agent by
        what the store holds of it, which is everything acknowledged (its open streams
        close; clients reconnect). If the store cannot be read either (a database server
        down), the agent is unloaded and rebuilt on its next request: never is an agent that
        is ahead of the store served."""
        try:
            fresh = self._rebuilt(self.store.agent(agent.id))
        except StoreError:
            fresh = None
        with self._lock:
            if fresh is None:
                self._agents.pop(agent.id, None)
                self._unloaded.add(agent.id)
            else:
                self._agents[agent.id] = fresh
        agent.replaced = True
        agent.retire(locked=True)
        for notify in list(agent.on_delete):
            notify()

    def _rebuilt(self, stored: StoredAgent) -> Agent:
        agent = Agent(stored.id, self.build(stored.request), stored.request, stored.owner)
        agent.load_state_dict(decode_state(stored.state))
        for _, kind, body in stored.log:
            agent.apply(kind, body)
        sequence = stored.log[-1][0] if stored.log else stored.sequence
        agent.journal = Journal(self, agent, sequence, snapshotted=stored.sequence)
        agent.finish_replay()
        return agent


class Journal:
    """Commits an agent's requests to the store, and snapshots it when one is due."""

    def __init__(
        self, registry: DurableRegistry, agent: Agent, sequence: int, snapshotted: int = 0
    ) -> None:
        self.registry, self.agent = registry, agent
        self.sequence, self.snapshotted = sequence, snapshotted
        self.snapshot_time = time.monotonic()

    def __call__(self, kind: str, body: dict) -> None:
        if kind == "snapshot":  # PUT .../model: applied, not logged
            self._failing_reloads(self.snapshot)
            return
        self._failing_reloads(
            lambda: self.registry.store.append(self.agent.id, self.sequence + 1, kind, body)
        )
        self.sequence += 1
        due = (
            self.sequence - self.snapshotted >= self.registry.snapshot_every
            or time.monotonic() - self.snapshot_time >= self.registry.snapshot_seconds
        )
        value = self.agent.value
        if due and not (value is not None and value.refitting):  # a re-fit is not in state
            try:
                self.snapshot()
            except StoreError as exc:  # the request is in the log: nothing is lost
                log.warning("snapshot of agent %s failed: %s", self.agent.id, exc)

    def snapshot(self) -> None:
        """Store all the agent's numbers; the log before them goes."""
        agent = self.agent
        state = encode_state(agent.state_dict())
        self.registry.store.snapshot(agent.id, self.sequence, agent.request, state)
        self.snapshotted, self.snapshot_time = self.sequence, time.monotonic()

    def _failing_reloads(self, write: Callable[[], None]) -> None:
        """Run `write`; if the store refuses it, the agent in memory is ahead of the store,
        so it is replaced by the stored one before the error is answered."""
        try:
            write()
        except StoreError:
            self.registry.reload(self.agent)
            raise
