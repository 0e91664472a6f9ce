"""Where agents live: a small interface, the in-memory registry behind it, and the durable
registry that backs each agent by the SQLite store."""

from __future__ import annotations

import logging
import threading
import time
import uuid
from abc import ABC, abstractmethod
from collections.abc import Callable

from worldplan.models.agent import AgentConfig
from worldplan.models.errors import NotFound
from worldplan.service.agent import ServedAgent
from worldplan.service.snapshots import load_checked
from worldplan.service.store import (
    AgentStore,
    RegistryFull,
    StoredAgent,
    StoreError,
    check_room,
    decode_state,
    encode_state,
)

log = logging.getLogger(__name__)


def reap_every(idle_seconds: float) -> float:
    """How often to look for agents idle for `idle_seconds`: a quarter of it, within 50 ms
    and 5 s."""
    return min(max(idle_seconds / 4, 0.05), 5.0)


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
    ) -> ServedAgent:
        """Build and store a new agent; `request` is its creation body with defaults, and
        `state` what a snapshot holds of it (`service/snapshots.py`), if it comes from one;
        its id is `agent_id` (chosen by whoever hosts it) or a new one; `owner` the tenant
        that creates it."""

    @abstractmethod
    def get(self, agent_id: str) -> ServedAgent:
        """The agent, or `NotFound`."""

    @abstractmethod
    def delete(self, agent_id: str) -> None:
        """Remove the agent and mark it `deleted`, or `NotFound`."""

    @abstractmethod
    def all(self) -> list[ServedAgent]:
        """Every agent, oldest first."""

    @abstractmethod
    def open(self) -> None:
        """Bring back the agents a store holds (at start-up)."""

    @abstractmethod
    def close(self) -> None:
        """Keep what must outlive the process (at shutdown)."""


class MemoryRegistry(AgentRegistry):
    """Agents in a dict, guarded by a lock; lost when the process ends."""

    def __init__(self, max_agents: int, max_owned: int | None = None) -> None:
        self.max_agents, self.max_owned = max_agents, max_owned
        self._agents: dict[str, ServedAgent] = {}
        self._building: dict[str, int] = {}
        """Agents being built, by owner."""
        self._lock = threading.Lock()

    def create(
        self,
        config: AgentConfig,
        request: dict,
        state: dict | None = None,
        agent_id: str | None = None,
        owner: str = "",
    ) -> ServedAgent:
        with self._lock:  # a slot is reserved before the build, so concurrent creates count
            self._check_room(owner)
            self._building[owner] = self._building.get(owner, 0) + 1
        try:
            # outside the lock: slow
            agent = ServedAgent(agent_id or new_id(), config, request, owner)
            if state is not None:
                load_checked(agent, state)  # refused whole: no agent is added
                agent.finish_replay()
            with self._lock:
                self._agents[agent.id] = agent
        finally:
            with self._lock:
                self._building[owner] -= 1
        return agent

    def _check_room(self, owner: str) -> None:
        """RegistryFull if another agent, or another of `owner`'s, would pass a limit (the
        caller holds the lock)."""
        agents = len(self._agents) + sum(self._building.values())
        owned = sum(agent.owner == owner for agent in self._agents.values())
        owned += self._building.get(owner, 0)
        check_room(agents, self.max_agents, owned, self.max_owned, owner)

    def get(self, agent_id: str) -> ServedAgent:
        try:
            agent = self._agents[agent_id]
        except KeyError:
            raise NotFound("agent", agent_id) from None
        agent.last_used = time.monotonic()
        return agent

    def owner(self, agent_id: str) -> str:
        """The agent's tenant, without loading it; `NotFound` if there is no such agent."""
        return self.get(agent_id).owner

    def unloaded(self) -> list[tuple[str, str, dict]]:
        """The id, owner and settings of every agent kept but not in memory."""
        return []

    def delete(self, agent_id: str) -> None:
        with self._lock:
            agent = self._agents.pop(agent_id, None)
        if agent is None:
            raise NotFound("agent", agent_id)
        agent.retire()
        for notify in list(agent.on_delete):  # open streams close
            notify()

    def all(self) -> list[ServedAgent]:
        with self._lock:
            return list(self._agents.values())

    def open(self) -> None:
        """Nothing to bring back: agents in memory start with the process."""

    def close(self) -> None:
        """Nothing to keep: agents in memory end with the process."""


class DurableRegistry(MemoryRegistry):
    """Agents backed by the store (`service/store.py`), in memory while they are used: an
    agent's creation request and first snapshot are committed before the creation is
    answered, every request that changes it before its reply (the agent's `journal`), a
    snapshot every `snapshot_every` logged requests or `snapshot_seconds`, and one of every
    agent at `close`.

    On demand: `open` only reads which agents the store holds, so the server answers at once
    however many it holds; an agent is rebuilt from the store (its snapshot, then its log) at
    its first request, and after `idle_seconds` without one it is snapshotted and leaves
    memory (not while a stream is open on it or its cost-to-go is being re-fitted). So
    memory is bounded by the agents in use, not by the agents stored. The store counts the
    agents against `max_agents` and `max_owned` (per tenant), exactly, in the transaction
    that adds one."""

    def __init__(
        self,
        max_agents: int,
        open_store: Callable[[], AgentStore],
        build: Callable[[dict], AgentConfig],
        snapshot_every: int = 1000,
        snapshot_seconds: float = 300.0,
        max_owned: int | None = None,
        idle_seconds: float | None = None,
    ) -> None:
        super().__init__(max_agents=2**62)  # the store counts, not memory
        self.stored_limit, self.stored_owned_limit = max_agents, max_owned
        self.open_store, self.build = open_store, build
        self.snapshot_every, self.snapshot_seconds = snapshot_every, snapshot_seconds
        self.idle_seconds = idle_seconds
        self.store: AgentStore | None = None
        self._unloaded: dict[str, str] = {}
        """Stored agents not in memory, with their owners: never loaded since the start,
        unloaded when idle, or unloaded after a failed write whose reload failed too (the
        store was unreachable). Each is rebuilt from the store at its next request, one at a
        time (`_rebuilding`)."""
        self._rebuilding = threading.Lock()
        self._stop = threading.Event()
        self._reaper: threading.Thread | None = None

    def open(self) -> None:
        """Open the store and note the agents it holds, loading none (once: a second call
        does nothing); start unloading idle agents, if `idle_seconds` says to."""
        if self.store is not None:
            return
        self.store = self.open_store()
        with self._lock:
            self._unloaded = {agent_id: owner for agent_id, owner, _ in self.store.summaries()}
        if self.idle_seconds is not None:
            self._reaper = threading.Thread(target=self._reap, name="idle-agents", daemon=True)
            self._reaper.start()

    def owner(self, agent_id: str) -> str:
        with self._lock:
            if agent_id in self._unloaded:
                return self._unloaded[agent_id]
        return super().owner(agent_id)

    def unloaded(self) -> list[tuple[str, str, dict]]:
        with self._lock:
            if not self._unloaded:
                return []
        return [row for row in self.store.summaries() if row[0] in self._unloaded]

    def _reap(self) -> None:
        """Every few seconds, unload the agents idle for `idle_seconds`."""
        while not self._stop.wait(reap_every(self.idle_seconds)):
            for agent in self.all():
                try:
                    self.unload_if_idle(agent)
                except StoreError as exc:  # kept in memory; tried again later
                    log.warning("agent %s not unloaded: %s", agent.id, exc)

    def unload_if_idle(self, agent: ServedAgent) -> bool:
        """Snapshot the agent and let it leave memory, if no request used it for
        `idle_seconds` and nothing holds it (an open stream, a re-fit, a request)."""
        with self._rebuilding:  # a request for it meanwhile waits, then rebuilds from the store
            with self._lock:
                idle = time.monotonic() - agent.last_used >= self.idle_seconds
                busy = agent.on_delete or (agent.value is not None and agent.value.refitting)
                if not idle or busy or self._agents.get(agent.id) is not agent:
                    return False
                if not agent.lock.acquire(blocking=False):  # serving a request
                    return False
                del self._agents[agent.id]
                self._unloaded[agent.id] = agent.owner
            try:
                if isinstance(agent.journal, Journal):
                    agent.journal.snapshot()
                agent.retire(locked=True)
            except StoreError:
                with self._lock:  # still whole in memory: keep it
                    self._agents[agent.id] = agent
                    self._unloaded.pop(agent.id, None)
                raise
            finally:
                agent.lock.release()
        return True

    def restore(self, agent_id: str) -> ServedAgent | None:
        """Open the store and rebuild the one agent `agent_id` from it, if it holds that
        agent (an agent's own process, recreated after its death, does this)."""
        if self.store is None:
            self.store = self.open_store()
        if self.store.owner(agent_id) is None:
            return None
        return self._adopt(self.store.agent(agent_id))

    def _adopt(self, stored: StoredAgent) -> ServedAgent:
        agent = self._rebuilt(stored)
        with self._lock:
            self._agents[agent.id] = agent
            self._unloaded.pop(agent.id, None)
        return agent

    def create(
        self,
        config: AgentConfig,
        request: dict,
        state: dict | None = None,
        agent_id: str | None = None,
        owner: str = "",
    ) -> ServedAgent:
        agent = super().create(config, request, state, agent_id, owner)
        try:
            self.store.add_agent(
                agent.id,
                agent.request,
                encode_state(agent.state_dict()),
                owner,
                max_agents=self.stored_limit,
                max_owned=self.stored_owned_limit,
            )
        except (StoreError, RegistryFull):
            super().delete(agent.id)
            raise
        agent.journal = Journal(self, agent, 0)
        return agent

    def delete(self, agent_id: str) -> None:
        with self._rebuilding, self._lock:  # one not in memory needs no rebuild to go
            owner = self._unloaded.pop(agent_id, None)
        if owner is not None:
            try:
                self.store.delete(agent_id)
            except StoreError:
                with self._lock:
                    self._unloaded[agent_id] = owner
                raise
            return
        super().delete(agent_id)  # retired after the request it is serving: no more logging
        try:
            self.store.delete(agent_id)
        except StoreError:  # still stored, so it still exists
            with self._lock:
                self._agents[agent_id] = self._rebuilt(self.store.agent(agent_id))
            raise

    def get(self, agent_id: str) -> ServedAgent:
        """The agent, rebuilt from the store first if it is not in memory (a StoreError
        while the store is unreachable)."""
        with self._lock:  # looked up and marked used at once: the reaper sees either
            agent = self._agents.get(agent_id)
            if agent is not None:
                agent.last_used = time.monotonic()
                return agent
            if agent_id not in self._unloaded:
                raise NotFound("agent", agent_id)
        with self._rebuilding:  # one rebuild, however many requests wait for it
            with self._lock:
                if agent_id in self._agents:
                    return self._agents[agent_id]
                if agent_id not in self._unloaded:  # deleted meanwhile
                    raise NotFound("agent", agent_id)
            agent = self._adopt(self.store.agent(agent_id))
            agent.last_used = time.monotonic()
            return agent

    def close(self) -> None:
        """Stop unloading, snapshot every agent in memory (after the request it is
        serving), then close the store."""
        self._stop.set()
        if self._reaper is not None:
            self._reaper.join(timeout=30)
        for agent in self.all():
            with agent.lock:
                if isinstance(agent.journal, Journal):
                    try:
                        agent.journal.snapshot()
                    except StoreError as exc:  # its log is committed: nothing is lost
                        log.warning("no snapshot of agent %s at shutdown: %s", agent.id, exc)
        self.store.close()

    def reload(self, agent: ServedAgent) -> None:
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
                self._unloaded[agent.id] = agent.owner
            else:
                self._agents[agent.id] = fresh
        agent.replaced = True
        agent.retire(locked=True)
        for notify in list(agent.on_delete):
            notify()

    def _rebuilt(self, stored: StoredAgent) -> ServedAgent:
        try:
            return self._replayed(stored)
        except (ValueError, KeyError, TypeError) as exc:  # settings this version refuses
            raise StoreError(
                f"store {self.store.where}: agent {stored.id} cannot be rebuilt ({exc})"
            ) from None

    def _replayed(self, stored: StoredAgent) -> ServedAgent:
        agent = ServedAgent(stored.id, self.build(stored.request), stored.request, stored.owner)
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
        self, registry: DurableRegistry, agent: ServedAgent, sequence: int, snapshotted: int = 0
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
