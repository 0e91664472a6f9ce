"""What each request does to one agent, wherever the agent lives: in the server's process
(`service/hosts.py: InProcess`) or in a Ray actor of its own (`RayHost`).

Each operation takes the agent first, holds its lock while it works, and returns only
plain, picklable values: the reply serialised once, where the agent is, and what the
front's metrics note of it. The transports (the HTTP routes and the WebSocket stream) call
these through a host and never touch an agent themselves.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass

from pydantic import ValidationError

from worldplan.models import validation as check
from worldplan.models.agent import EVALUATION
from worldplan.models.errors import InvalidArgument
from worldplan.service.agent import ServedAgent
from worldplan.service.schemas import (
    AgentCreate,
    AgentInfo,
    AgentStatistics,
    BatchStepRequest,
    BatchStepResponse,
    ModelWeights,
    ObjectiveSchema,
    PlanRequest,
    PlanResponse,
    StepRequest,
    TransitionBatch,
    TransitionsAccepted,
    as_vector,
)
from worldplan.service.snapshots import export_snapshot
from worldplan.service.step_time import MAX_BATCH_SECONDS
from worldplan.service.weights import export_weights, import_weights


@dataclass(frozen=True, slots=True)
class Note:
    """What the metrics keep of one step or plan."""

    solve_time: float | None
    """Seconds the plan took, or None when the step ended an episode without planning."""
    model_error: float | None
    td_error: float | None = None
    value_state: str | None = None
    """The cost-to-go's state (`statistics.value_state`), None where the note does not say."""
    novelty_error: float | None = None


@dataclass(frozen=True, slots=True)
class Done:
    """A step's or a plan's answer."""

    reply: str
    """The response body (JSON)."""
    work: float
    """Seconds the agent worked on it, under its lock (the Server-Timing `work`)."""
    untrained: bool
    """Gradient steps were left for after the reply (`learn_after_reply`): call `learn`."""
    notes: tuple[Note, ...]


def info(agent: ServedAgent) -> AgentInfo:
    """An agent as the API shows it (`GET .../{id}`)."""
    with agent.lock:
        return _info(agent)


def _info(agent: ServedAgent) -> AgentInfo:
    stats = agent.stats
    return AgentInfo(
        agent_id=agent.id,
        owner=agent.owner,
        config=AgentCreate.model_validate(agent.request),
        statistics=AgentStatistics(
            steps=stats.steps,
            episodes=stats.episodes,
            transitions=stats.transitions,
            plans=stats.plans,
            evaluation_steps=stats.evaluation_steps,
            model_error=agent.model.error,
            last_plan_ms=stats.last_plan_ms,
            compiled=agent.planner.compiled,
            jit_pending=agent.jit_pending,
            value_state="off" if agent.value is None else agent.value.status,
            value_td_error=None if agent.value is None else agent.value.td_error,
            novelty_error=_novelty_error(agent),
            warnings=agent.warnings,
        ),
    )


def unloaded_infos(rows: Iterable[tuple[str, str, dict]]) -> list[AgentInfo]:
    """Agents the store keeps and memory does not hold (id, owner and settings each), as a
    listing shows them: their settings, and no statistics until a request brings one back.
    One whose settings this version refuses is left out: its first request answers why."""
    infos = []
    for agent_id, owner, request in rows:
        try:
            config = AgentCreate.model_validate(request)
        except ValidationError:
            continue
        infos.append(
            AgentInfo(agent_id=agent_id, owner=owner, loaded=False, config=config, statistics=None)
        )
    return infos


def _novelty_error(agent: ServedAgent) -> float | None:
    novelty = None if agent.value is None else agent.value.novelty
    return None if novelty is None else novelty.mean_error


def step(agent: ServedAgent, body: StepRequest) -> Done:
    """`POST .../step`: record the transition, learn, plan, answer the next action (with
    `evaluate`: act as the frozen agent, on its own stream of the trace)."""
    state, reinforcement, request_id = body.state, as_vector(body.reinforcement), body.request_id
    ended = body.terminal or body.truncated
    (result,), error, done = _timed(
        agent,
        lambda: [
            agent.step(
                state, reinforcement, body.terminal, body.truncated, request_id, body.evaluate
            )
        ],
        request_id,
        learning=not body.evaluate,
        traced=[(reinforcement, ended)],
        stream=EVALUATION if body.evaluate else 0,
    )
    (energy,) = _stage_energies(agent, [state], [reinforcement])
    reply = PlanResponse.from_result(result, error, stage_energy=energy)
    return done(reply.model_dump_json())


def steps(agent: ServedAgent, body: BatchStepRequest) -> Done:
    """`POST .../steps`: `step` for K environments at once (`Agent.step_batch`); a batch
    whose steps would take over MAX_BATCH_SECONDS is refused with the size that fits."""
    check_work(agent, "states", len(body.states), "step", lambda time: time.total)
    columns = body.columns()
    # lists of another length than `states` are refused by the agent, naming the field
    ended = [t or u for t, u in zip(columns["terminals"], columns["truncated"], strict=False)]
    results, error, done = _timed(
        agent,
        lambda: agent.step_batch(**columns),
        body.request_id,
        traced=list(zip(columns["reinforcements"], ended, strict=False)),
    )
    energies = _stage_energies(agent, body.states, columns["reinforcements"])
    replies = [
        PlanResponse.from_result(result, error, stage_energy=energy)
        for result, energy in zip(results, energies, strict=True)
    ]
    return done(BatchStepResponse(steps=replies).model_dump_json())


def _stage_energies(agent: ServedAgent, states: list, reinforcements: list) -> list:
    """The energy of each stage a step received (None where no reinforcement came), under
    the agent's lock: its objective may be swapped by another request."""
    with agent.lock:
        return [
            None if r is None else agent.stage_energy(s, r)
            for s, r in zip(states, reinforcements, strict=True)
        ]


def plan(agent: ServedAgent, body: PlanRequest) -> Done:
    """`POST .../plan`: plan from a given state without recording or learning anything."""
    (result,), error, done = _timed(
        agent, lambda: [agent.plan(body.state, body.initial_plan)], learning=False
    )
    return done(PlanResponse.from_result(result, error).model_dump_json())


def _timed(
    agent: ServedAgent,
    act,
    request_id: str | None = None,
    learning: bool = True,
    traced: list[tuple[list[float] | None, bool]] = (),
    stream: int = 0,
):
    """`act()` (a list of plan results) under the agent's lock, timed: the results, the
    model error then, and a function that makes the `Done` of a reply. A plan's notes carry
    its time only (`learning=False`: nothing was learned, so no errors to note). A step
    sent again (`request_id`, `Agent.repeated`) answers as it did the first time and notes
    nothing. `traced`: each result's reinforcement and whether it ended its episode, noted
    in the agent's trace (stream `stream` + k for the k-th)."""
    with agent.lock:
        seen = agent.repeated(request_id)
        start = time.perf_counter()
        results = act()
        work = time.perf_counter() - start
        if seen is not None:
            return results, seen.model_error, lambda reply: Done(reply, work, False, ())
        error = agent.model.error
        if learning:
            notes = tuple(_note(result, error, agent) for result in results)
        else:
            notes = tuple(Note(_solve_time(result), None) for result in results)
        untrained = learning and agent.untrained is not None
        each_ms = 1e3 * work / max(len(results), 1)
        for k, ((reinforcement, ended), note) in enumerate(zip(traced, notes, strict=False)):
            plan_ms = None if note.solve_time is None else 1e3 * note.solve_time
            agent.trace.record(
                stream + k, reinforcement, ended, note.model_error, note.td_error, plan_ms, each_ms
            )

    def done(reply: str) -> Done:
        return Done(reply, work, untrained, notes)

    return results, error, done


def trace(agent: ServedAgent, step: int, episode: int) -> dict:
    """`GET .../trace`: the steps and episode returns noted from `step` and `episode` on."""
    with agent.lock:
        return {"agent_id": agent.id, **agent.trace.since(step, episode)}


def owner(agent: ServedAgent) -> str:
    """The tenant the agent belongs to (it never changes: no lock)."""
    return agent.owner


def learn(agent: ServedAgent) -> None:
    """The gradient steps a step left for after its reply."""
    agent.learn()


def add_transitions(agent: ServedAgent, body: TransitionBatch) -> TransitionsAccepted:
    """`POST .../transitions`: learn from a batch of recorded transitions; a batch that
    would take over MAX_BATCH_SECONDS is refused with the size that fits."""
    arch = agent.model.graph.arch
    check_work(
        agent, "transitions", len(body.transitions), "learn from", lambda c: c.per_transition
    )
    batch = body.to_core()
    for name, width in (
        ("states", arch.state_dim),
        ("actions", arch.action_dim),
        ("next_states", arch.state_dim),
        ("reinforcements", arch.reinforcement_dim),
    ):
        for k, row in enumerate(getattr(batch, name)):
            if len(row) != width:
                check.array(f"transitions.{k}.{name[:-1]}", row, (width,))
    with agent.lock:
        accepted = agent.add_transitions(batch)
        return TransitionsAccepted(
            accepted=accepted, transitions=agent.stats.transitions, model_error=agent.model.error
        )


def set_objective(agent: ServedAgent, body: ObjectiveSchema) -> AgentInfo:
    """`PUT .../objective`: swap the objective; no model or network is retrained."""
    objective = body.to_core()
    with agent.lock:
        agent.set_objective(objective)
        return _info(agent)


def get_model(agent: ServedAgent) -> ModelWeights:
    """`GET .../model`: the learned weights and normalisation statistics."""
    with agent.lock:
        return export_weights(agent)


def put_model(agent: ServedAgent, body: ModelWeights) -> AgentInfo:
    """`PUT .../model`: replace the learned weights (all checked before any is changed)."""
    with agent.lock:
        import_weights(agent, body)
        agent.saved()  # a durable agent snapshots what it imported
        return _info(agent)


def snapshot(agent: ServedAgent) -> bytes:
    """`GET .../snapshot`: the whole agent as a portable file."""
    with agent.lock:
        return export_snapshot(agent)


def check_work(agent: ServedAgent, field: str, size: int, verb: str, part) -> None:
    """Refuse a batch whose `part` of the predicted step time, `size` times, passes
    MAX_BATCH_SECONDS."""
    if agent.step_time is None:  # the step-time model of its settings, computed once
        request = AgentCreate.model_validate(agent.request)
        core = request.to_core(jit=False)
        agent.step_time = request.step_time(core.model.architecture, core.planner)
    each = part(agent.step_time)
    if size * each > MAX_BATCH_SECONDS:
        fits = max(int(MAX_BATCH_SECONDS / each), 1)
        raise InvalidArgument(
            field,
            f"{size} {field}",
            f"would take about {size * each:.2g} s to {verb} ({each:.2g} s each on the "
            f"slowest path), over the {MAX_BATCH_SECONDS:g} s cap: send at most {fits} per "
            "request",
        )


def _solve_time(result) -> float | None:
    return None if result is None else result.solve_time


def _note(result, model_error: float | None, agent: ServedAgent) -> Note:
    value = agent.value
    return Note(
        _solve_time(result),
        model_error,
        None if value is None else value.td_error,
        "off" if value is None else value.status,
        _novelty_error(agent),
    )
