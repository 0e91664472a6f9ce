"""Where agents run, as the transports see them: every call names an agent by its id and an
operation of `service/operations.py`.

- `InProcess`: the agents live in the server's own process, in its registry (in memory, or
  backed by a store). One process, one GIL: about one core's worth of learning and planning.
- `RayHost` (`worldplan serve --ray [ADDRESS]`): each agent lives in a Ray actor of its own,
  a process with its own GIL that Ray places on any node of the cluster. The actor is
  named after the agent, so that any front process finds it; the front keeps no agent and
  may run several workers. With a store, an actor whose process dies is started again by
  Ray and rebuilds its agent from the store (everything acknowledged), and an agent the
  store holds but no actor does (the cluster restarted) gets its actor on the next request.
  Several nodes need a store that every node reaches: PostgreSQL (`--database`).
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, TypeVar

from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from worldplan.models.agent import AgentConfig
from worldplan.models.errors import NotFound, WorldplanError
from worldplan.service import operations
from worldplan.service.agent import ServedAgent
from worldplan.service.registry import (
    AgentRegistry,
    DurableRegistry,
    MemoryRegistry,
    new_id,
    reap_every,
)
from worldplan.service.schemas import AgentCreate, AgentInfo
from worldplan.service.settings import Settings
from worldplan.service.store import MEMORY, StoreError, check_room, open_store

log = logging.getLogger(__name__)
T = TypeVar("T")
NAMESPACE = "worldplan"
"""The Ray namespace of the agents' actors."""
LOCAL = "local"
"""`--ray` without an address: start a Ray instance on this machine."""
RESTART_SECONDS = 120.0
"""How long a request whose agent's process died waits for Ray to start it again (its
kernels may compile first) before the 503 that says it is back."""


class AgentUnavailable(WorldplanError):
    """The agent's process died while it served the request (503): what the store holds of
    the agent, every acknowledged request, is back, but this request may or may not have
    been applied before the process died."""

    status, title = 503, "Agent unavailable"


def core_config(request: dict, jit: bool) -> AgentConfig:
    """The core's settings of an agent from its creation body (defaults filled in)."""
    return AgentCreate.model_validate(request).to_core(jit=jit)


def registry_for(settings: Settings, max_agents: int | None = None) -> AgentRegistry:
    """In memory for `data` ":memory:" (and no `database`), else backed by the PostgreSQL
    database `database`, or the SQLite store in the folder `data`."""
    if not durable(settings):
        return MemoryRegistry(max_agents or settings.max_agents, settings.tenant_max_agents)

    return DurableRegistry(  # counted at the store, whoever else shares it
        settings.max_agents,
        lambda: open_store(settings.data, settings.database, settings.synchronous),
        lambda request: core_config(request, settings.jit),
        settings.snapshot_every,
        settings.snapshot_seconds,
        max_owned=settings.tenant_max_agents,
        idle_seconds=settings.idle_seconds if max_agents is None else None,
    )


def durable(settings: Settings) -> bool:
    """Whether the settings keep agents in a store."""
    return settings.database is not None or settings.data != MEMORY


class AgentHost(ABC):
    """Creates agents, runs operations on them by id, and deletes them."""

    @abstractmethod
    async def create(self, request: dict, state: dict | None, owner: str = "") -> AgentInfo:
        """A new agent from its creation body (defaults filled in), or from what a snapshot
        file holds (`state`), belonging to the tenant `owner`."""

    @abstractmethod
    async def owner(self, agent_id: str) -> str | None:
        """The tenant the agent belongs to, or None if there is no such agent (or it cannot
        be told now: the request then meets the error itself)."""

    @abstractmethod
    async def call(self, agent_id: str, operation: Callable[..., T], *args: Any) -> T:
        """`operation(agent, *args)` on the agent, wherever it lives; `NotFound` if none."""

    @abstractmethod
    async def delete(self, agent_id: str) -> None:
        """Forget the agent (after the request it is serving), or `NotFound`."""

    @abstractmethod
    async def all(self) -> list[AgentInfo]:
        """Every agent, as GET /v1/agents shows it."""

    @abstractmethod
    async def watch(self, agent_id: str, notify: Callable[[bool], None]) -> Callable[[], None]:
        """Call `notify(replaced)` once the agent is deleted (or replaced by its stored
        self); `NotFound` if there is no such agent. Returns the function that stops it."""

    @abstractmethod
    def open(self) -> None:
        """At start-up: bring back the agents a store holds."""

    @abstractmethod
    def close(self) -> None:
        """At shutdown: keep what must outlive the process."""


class InProcess(AgentHost):
    """Agents in this process's `registry`; operations run in the threadpool."""

    def __init__(self, registry: AgentRegistry, jit: bool = True) -> None:
        self.registry, self.jit = registry, jit

    async def create(self, request: dict, state: dict | None, owner: str = "") -> AgentInfo:
        config = core_config(request, self.jit)
        return await run_in_threadpool(
            lambda: operations.info(self.registry.create(config, request, state, owner=owner))
        )

    async def owner(self, agent_id: str) -> str | None:
        try:
            return self.registry.owner(agent_id)
        except NotFound:
            return None

    async def call(self, agent_id: str, operation: Callable[..., T], *args: Any) -> T:
        agent = self.registry.get(agent_id)
        return await run_in_threadpool(operation, agent, *args)

    async def delete(self, agent_id: str) -> None:
        await run_in_threadpool(self.registry.delete, agent_id)

    async def all(self) -> list[AgentInfo]:
        def listed() -> list[AgentInfo]:
            loaded = [operations.info(a) for a in self.registry.all()]
            return loaded + operations.unloaded_infos(self.registry.unloaded())

        return await run_in_threadpool(listed)

    async def watch(self, agent_id: str, notify: Callable[[bool], None]) -> Callable[[], None]:
        agent = self.registry.get(agent_id)

        def fire() -> None:
            notify(agent.replaced)

        agent.on_delete.append(fire)
        return lambda: agent.on_delete.remove(fire)

    def open(self) -> None:
        self.registry.open()

    def close(self) -> None:
        self.registry.close()


class Unloaded(WorldplanError):
    """The agent's process let it go for being idle: the front starts another and asks it."""


class AgentProcess:
    """One agent in a process of its own: the body of a Ray actor. Its registry holds that
    one agent, in memory or backed by the store; after the process is started again (Ray
    restarts a stored agent's actor), it rebuilds the agent from the store. Calls run one at
    a time (the actor's concurrency is 1)."""

    def __init__(self, agent_id: str, settings: dict) -> None:
        self.agent_id = agent_id
        self.settings = Settings(**settings)
        self.registry = registry_for(self.settings, max_agents=1)
        self.present = False
        self.unloaded = False
        self.last_call = time.monotonic()
        try:
            self._restore()
        except StoreError as exc:  # the store is down: tried again on the next call
            log.warning("agent %s not restored yet: %s", agent_id, exc)

    def _restore(self) -> None:
        """Rebuild the agent from the store, if the store holds it (a restarted process)."""
        if isinstance(self.registry, DurableRegistry) and not self.present:
            self.present = self.registry.restore(self.agent_id) is not None

    def create(self, request: dict, state: dict | None, owner: str = "") -> tuple[bool, Any]:
        """Build the agent (once: after a restart it is already rebuilt); its info."""
        if not self.present:
            try:
                config = core_config(request, self.settings.jit)
                self.registry.create(config, request, state, self.agent_id, owner)
            except Exception as exc:  # noqa: BLE001 - answered, as every call's error
                return _failure(exc)
            self.present = True
        return self.call(operations.info)

    def call(self, operation: Callable[..., T], *args: Any) -> tuple[bool, Any]:
        """`(True, operation(agent, *args))`, or `(False, the error)`: errors travel as
        values, so that the front raises the very error the agent did."""
        if self.unloaded:  # asked after `unload_if_idle` let it go, before the kill
            return False, Unloaded(f"agent {self.agent_id!r} was unloaded")
        self.last_call = time.monotonic()
        try:
            return True, operation(self._agent(), *args)
        except Exception as exc:  # noqa: BLE001
            return _failure(exc)

    def unload_if_idle(self, idle_seconds: float) -> bool:
        """Snapshot the agent and refuse every later call (the front then kills this process)
        if no call came for `idle_seconds`; an agent kept only in memory stays."""
        idle = time.monotonic() - self.last_call >= idle_seconds
        if not idle or not self.present or not isinstance(self.registry, DurableRegistry):
            return False
        self.registry.close()  # its snapshot, then the store's connection
        self.unloaded, self.present = True, False
        return True

    def delete(self) -> tuple[bool, Any]:
        """Forget the agent, in the store too."""
        if self.unloaded:
            return False, Unloaded(f"agent {self.agent_id!r} was unloaded")
        try:
            self.registry.delete(self.agent_id)
            self.present = False
            return True, None
        except Exception as exc:  # noqa: BLE001
            return _failure(exc)

    def close(self) -> None:
        """Snapshot the agent (the front's graceful shutdown)."""
        self.registry.close()

    def pid(self) -> int:
        """This process's id (the fault tests kill it)."""
        return os.getpid()

    def _agent(self) -> ServedAgent:
        self._restore()  # a StoreError (503) while the store is still down
        if not self.present:
            raise NotFound("agent", self.agent_id)
        return self.registry.get(self.agent_id)  # a reload after a failed write replaces it


def _failure(exc: Exception) -> tuple[bool, Any]:
    """An error as a value that pickles and means the same on the front."""
    if isinstance(exc, WorldplanError):
        return False, exc
    if isinstance(exc, ValidationError):  # a request body the core's schema refused
        return False, RequestValidationError(exc.errors(include_url=False, include_context=False))
    log.exception("unexpected error in an agent's process")
    return False, None


class RayHost(AgentHost):
    """Each agent in a named Ray actor (`AgentProcess`), in the namespace `worldplan`."""

    def __init__(self, settings: Settings) -> None:
        import ray  # only `--ray` needs it

        self.ray, self.settings = ray, settings
        self.address = None if settings.ray in (None, LOCAL) else settings.ray
        self._options = settings.model_dump(mode="json", exclude={"ray", "parent_pid"})
        self._watchers: dict[str, list[Callable[[bool], None]]] = {}
        self._handles: dict[str, Any] = {}
        """Actor handles by agent id: a lookup in Ray's registry costs a round trip."""
        self._owners: dict[str, str] = {}
        """Each agent's tenant, as its actor or the store told it (it never changes)."""
        self._stop = threading.Event()
        self._opened = False
        restarts = -1 if durable(settings) else 0  # in memory, a dead agent is gone
        self._actor_class = ray.remote(
            max_restarts=restarts, max_task_retries=0, max_concurrency=1
        )(AgentProcess)

    def open(self) -> None:
        """Join the cluster (start one here for `--ray` alone; once: a second call does
        nothing). A stored agent's actor starts at its first request, so the front answers
        at once however many agents the store holds."""
        if self._opened:
            return
        self._opened = True
        if not self.ray.is_initialized():
            connect(self.ray, self.address)
        if durable(self.settings) and self.settings.idle_seconds is not None:
            threading.Thread(target=self._reap, name="idle-actors", daemon=True).start()

    def _reap(self) -> None:
        """Every few seconds, end the processes of the agents this front knows that no front
        asked anything for `idle_seconds` (their actors snapshot them first; not while a
        stream is open here). Their next request starts a process that rebuilds them."""
        idle = self.settings.idle_seconds
        while not self._stop.wait(reap_every(idle)):
            for agent_id, actor in list(self._handles.items()):
                if self._watchers.get(agent_id):
                    continue
                try:
                    if self.ray.get(actor.unload_if_idle.remote(idle), timeout=60):
                        self.ray.kill(actor, no_restart=True)
                        self._handles.pop(agent_id, None)
                except self.ray.exceptions.RayError:  # gone meanwhile: nothing to unload
                    self._handles.pop(agent_id, None)

    def close(self) -> None:
        """The actors outlive this front (another may serve them); stop unloading."""
        self._stop.set()

    def snapshot_all(self, timeout: float = 120.0) -> None:
        """Snapshot every agent in its actor (the shutdown of a Ray instance started here,
        which takes the actors with it: their logs are committed, this only shortens the
        next start)."""
        refs = [self._actor(agent_id).close.remote() for agent_id in self._names()]
        try:
            self.ray.get(refs, timeout=timeout)
        except (self.ray.exceptions.RayError, NotFound) as exc:
            log.warning("not every agent was snapshotted at shutdown: %s", exc)

    def _names(self) -> list[str]:
        return sorted(self.ray.util.list_named_actors())

    async def create(self, request: dict, state: dict | None, owner: str = "") -> AgentInfo:
        if not durable(self.settings):  # the actors are the count (a store counts exactly:
            # its actor's registry refuses the agent in the transaction that would add it)
            check_room(len(self._names()), self.settings.max_agents)
        agent_id = new_id()
        actor = self._start(agent_id)
        try:
            info = self._value(await actor.create.remote(request, state, owner), agent_id)
        except Exception:
            self.ray.kill(actor, no_restart=True)  # refused or failed: no agent is left
            raise
        self._owners[agent_id] = owner
        return info

    async def owner(self, agent_id: str) -> str | None:
        """Read from the store (or, without one, asked of the agent's actor) once, then kept:
        an agent's owner never changes."""
        if agent_id not in self._owners:
            try:
                if durable(self.settings):
                    owner = await asyncio.to_thread(
                        self._read_store, lambda store: store.owner(agent_id)
                    )
                else:
                    owner = await self.call(agent_id, operations.owner)
            except (NotFound, AgentUnavailable, StoreError):
                return None
            if owner is None:
                return None
            self._owners[agent_id] = owner
        return self._owners[agent_id]

    def _read_store(self, read: Callable[[Any], T]) -> T:
        """`read(store)` on the store the settings name, opened for it alone."""
        store = open_store(self.settings.data, self.settings.database)
        try:
            return read(store)
        finally:
            store.close()

    async def call(self, agent_id: str, operation: Callable[..., T], *args: Any) -> T:
        return self._value(await self._ask(agent_id, "call", operation, *args), agent_id)

    async def _ask(self, agent_id: str, method: str, *args: Any) -> tuple[bool, Any]:
        """The agent's actor's answer to `method(*args)`; one that let the agent go for
        idling meanwhile is replaced by a process that rebuilds it, and asked again."""
        deadline = time.monotonic() + RESTART_SECONDS
        while True:
            actor = self._actor(agent_id)
            answer = await self._remote(getattr(actor, method), agent_id, *args)
            if not isinstance(answer[1], Unloaded) or time.monotonic() > deadline:
                return answer
            self._handles.pop(agent_id, None)
            await asyncio.sleep(0.05)

    async def delete(self, agent_id: str) -> None:
        self._value(await self._ask(agent_id, "delete"), agent_id)
        actor = self._actor(agent_id)
        self._handles.pop(agent_id, None)
        self._owners.pop(agent_id, None)
        self.ray.kill(actor, no_restart=True)
        for notify in self._watchers.pop(agent_id, []):
            notify(False)

    async def all(self) -> list[AgentInfo]:
        """Every running actor asked at once (one deleted or dying meanwhile is left out),
        and every agent the store keeps without one, as not loaded."""
        names = self._names()
        answers = await asyncio.gather(
            *(self.call(agent_id, operations.info) for agent_id in names), return_exceptions=True
        )
        for answer in answers:
            if isinstance(answer, BaseException) and not isinstance(
                answer, NotFound | AgentUnavailable
            ):
                raise answer
        listed = [answer for answer in answers if isinstance(answer, AgentInfo)]
        if durable(self.settings):
            running = set(names)
            kept = await asyncio.to_thread(self._read_store, lambda store: store.summaries())
            listed += operations.unloaded_infos(row for row in kept if row[0] not in running)
        return listed

    async def watch(self, agent_id: str, notify: Callable[[bool], None]) -> Callable[[], None]:
        """Deletes through this front close its streams at once; a stream whose agent was
        deleted through another front learns it at its next message (404 / GONE)."""
        self._actor(agent_id)
        self._watchers.setdefault(agent_id, []).append(notify)
        return lambda: self._watchers.get(agent_id, []).remove(notify)

    def _start(self, agent_id: str):
        """The agent's actor, started if it is not running (it rebuilds from the store)."""
        return self._actor_class.options(
            name=agent_id, namespace=NAMESPACE, lifetime="detached", get_if_exists=True
        ).remote(agent_id, self._options)

    def _actor(self, agent_id: str):
        handle = self._handles.get(agent_id)
        if handle is not None:
            return handle
        try:
            handle = self.ray.get_actor(agent_id, namespace=NAMESPACE)
        except ValueError:  # no such actor: perhaps the cluster restarted since
            if not (durable(self.settings) and self._stored(agent_id)):
                raise NotFound("agent", agent_id) from None
            handle = self._start(agent_id)
        if len(self._handles) >= 4 * self.settings.max_agents:  # deleted through other fronts
            self._handles.clear()
        self._handles[agent_id] = handle
        return handle

    def _stored(self, agent_id: str) -> bool:
        return self._read_store(lambda store: store.owner(agent_id)) is not None

    async def _remote(self, method, agent_id: str, *args: Any) -> tuple[bool, Any]:
        try:
            return await method.remote(*args)
        except self.ray.exceptions.RayActorError as exc:
            self._handles.pop(agent_id, None)  # looked up again: it may be gone for good
            if not durable(self.settings):
                raise NotFound("agent", agent_id) from None  # lost with its process
            self._actor(agent_id)  # NotFound if it was deleted (through another front)
            await self._restarted(agent_id)
            raise AgentUnavailable(
                f"agent {agent_id!r}: its process died during this request and is back as "
                "the store holds it (every acknowledged request); this one may or may not "
                "have been applied: send it again with the same request_id, or GET the agent "
                "to see"
            ) from exc

    async def _restarted(self, agent_id: str) -> None:
        """Wait, at most RESTART_SECONDS, until the agent's actor answers again."""
        deadline = time.monotonic() + RESTART_SECONDS
        while time.monotonic() < deadline:
            try:
                ping = self._actor(agent_id).pid.remote()
                await asyncio.wait_for(ping, deadline - time.monotonic())
                return
            except self.ray.exceptions.RayActorError:
                self._handles.pop(agent_id, None)
                await asyncio.sleep(0.2)
            except TimeoutError:
                return

    @staticmethod
    def _value(answer: tuple[bool, Any], agent_id: str) -> Any:
        ok, value = answer
        if ok:
            return value
        if value is None:
            raise RuntimeError(f"agent {agent_id!r} failed unexpectedly")
        raise value


def connect(ray, address: str | None) -> None:
    """`ray.init` in the namespace of the agents: a new local instance for None, else the
    cluster at `address` (`HOST:PORT` of its head, or `auto`); a head that does not answer
    is a `ConnectionError` within seconds, not a hang."""
    if address not in (None, "auto"):
        host, _, port = address.rpartition(":")
        try:
            socket.create_connection((host or "127.0.0.1", int(port)), timeout=5).close()
        except (OSError, ValueError) as exc:
            raise ConnectionError(f"ray={address!r}: no Ray head answers there ({exc})") from None
    ray.init(
        address=address,
        namespace=NAMESPACE,
        include_dashboard=False,
        log_to_driver=False,
        configure_logging=False,
    )
