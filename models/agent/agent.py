"""An agent: a world model, an experience network, a cost-to-go and a planner behind one
lock, learning from every step it is told about and planning the next action.

Transport-free: the service wraps it (`service/agent.py`), a library user builds it from an
`AgentConfig`. Each agent serialises its own requests; different agents run in parallel
(CasADi releases the GIL while a Function runs). Its parts: the streams of batched steps
and evaluation (`streams`), the answers kept for idempotent retries (`idempotency`), the
journal and its replay (`journal`), and J's re-fit after an objective swap (`refit`).
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from dataclasses import asdict

import numpy as np
from numpy.typing import NDArray

from worldplan.models import validation as check
from worldplan.models.agent.config import AgentConfig, Statistics
from worldplan.models.agent.idempotency import Answered, fingerprint
from worldplan.models.agent.journal import JournalReplay
from worldplan.models.agent.refit import Refit, Refitting
from worldplan.models.agent.streams import (
    EVALUATION,
    MAX_STREAMS,
    Stream,
    stream_from,
    stream_state,
)
from worldplan.models.errors import InvalidArgument, NotFound
from worldplan.models.experience import ExperienceNetwork
from worldplan.models.objective import Objective
from worldplan.models.persistence import prefixed, section
from worldplan.models.planner import Planner, PlanResult
from worldplan.models.receding import RecedingHorizon
from worldplan.models.replay import Transitions
from worldplan.models.value import Backup, ValueFunction, stage_energy_function
from worldplan.models.world_model import WorldModel


class Agent(Refitting, JournalReplay):
    """Learns from every step it is told about and plans the next action."""

    def __init__(self, agent_id: str, config: AgentConfig) -> None:
        self.id = agent_id
        self.config = config
        self.lock = threading.Lock()
        """Held by the caller of every request: each agent serialises its own."""
        self.deleted = False
        """Set by `retire`: requests are refused from then on."""
        self.model = WorldModel(config.model)
        self._bounds = low, high = config.planner.bounds(config.model.action_dim)
        self.experience = (
            ExperienceNetwork(
                config.experience,
                config.model.state_dim,
                self.model.graph.arch.context_dim,
                low,
                high,
            )
            if config.experience is not None
            else None
        )
        self.value = self._value_function()
        self._learn_experience_from_value()
        self.planner = Planner(
            self.model, config.planner, config.objective, self.experience, self.value
        )
        self._refit: Refit | None = None
        self._stage: tuple[Objective, list[NDArray[np.float64]]] | None = None
        arch = self.model.graph.arch
        self._stage_energy = stage_energy_function(
            arch.state_dim, arch.reinforcement_dim, config.planner.max_objective_terms
        )
        self.controller = RecedingHorizon(
            self.planner,
            config.exploration_noise,
            config.seed,
            train_experience=config.learning,
            critic=self._critic_inputs,
        )
        self.stats = Statistics()
        self.previous: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self.untrained: NDArray[np.int64] | None = None
        """Replay positions recorded by `step` whose gradient steps are still to come."""
        self.journal: Callable[[str, dict], None] | None = None
        """Told, under the lock, of every request that changed the agent, once it has (the
        durable registry logs them; `apply` replays them)."""
        self._replayed_fit: ValueFunction | None = None
        self._resume_refit = False
        self._active = 0
        """The stream whose state is in `previous`, the controller, the model's context and
        the replay's cursor: 0 between requests."""
        self._parked: dict[int, Stream] = {}
        """The other streams of batched steps."""
        self.answered: Answered | None = None
        """The last step that came with a `request_id`, and what it answered."""

    def _value_function(self) -> ValueFunction | None:
        """J, if asked for, its TD kernel prepared to compile with the others before step 1."""
        config = self.config
        if config.value is None:
            return None
        if config.value.model_actions > 0 and self.model.graph.arch.context_dim > 0:
            raise InvalidArgument(
                "value.model_actions",
                config.value.model_actions,
                "needs a feed-forward world model without observe_change",
            )
        if config.value.backup_actions == "experience" and (
            config.experience is None or config.value.model_actions == 0
        ):
            raise InvalidArgument(
                "value.backup_actions",
                config.value.backup_actions,
                "needs the experience network and value.model_actions of at least 1",
            )
        value = ValueFunction(config.value, config.model.state_dim)
        value.prepare(
            config.model.reinforcement_dim, config.planner.max_objective_terms, self._backup()
        )
        return value

    # ---- what the routes call ---------------------------------------------------------

    def step(
        self,
        state: list[float],
        reinforcement: list[float] | None,
        terminal: bool,
        truncated: bool = False,
        request_id: str | None = None,
        evaluate: bool = False,
    ) -> PlanResult | None:
        """Record the transition into `state`, learn, and plan from it (None if the episode
        ended: `terminal`, or `truncated` by a time limit, which is not absorbing). A
        `request_id` equal to the last step's answers what that step answered and changes
        nothing (`repeated`). With `evaluate`, act as the frozen agent instead (`_evaluate`).

        With `learn_after_reply` the gradient steps on this transition wait in `untrained`
        for `learn` (the service calls it once the answer is sent), or for the next call:
        either way every plan comes from a model trained on all transitions but the newest,
        so runs are the same whatever the timing.
        """
        self._alive()
        s, r = self._checked(state, reinforcement, "state", "reinforcement")
        body = {
            "state": s.tolist(),
            "reinforcement": None if r is None else r.tolist(),
            "terminal": bool(terminal),
            "truncated": bool(truncated),
        }
        if evaluate:  # only then: the bodies of learning steps stay as they were logged
            body["evaluate"] = True
        if (seen := self.repeated(request_id, ("step", body))) is not None:
            return seen.results[0]
        self._settle_refit()
        self.train_pending()
        if evaluate:
            result = self._evaluate(s, r is None, terminal or truncated)
        else:
            self._learn_or_wait(self._observe(s, r, terminal, truncated))
            result = self._act(s, terminal or truncated)
        self._answer(request_id, [result], ("step", body))
        self._logged("step", body if request_id is None else {**body, "request_id": request_id})
        return result

    def step_batch(
        self,
        states: list[list[float]],
        reinforcements: list[list[float] | None],
        terminals: list[bool],
        truncated: list[bool],
        request_id: str | None = None,
    ) -> list[PlanResult | None]:
        """One step of K environments at once (a vectorised simulator): environment k is the
        agent's stream k, with its own previous step, shifted plan and recurrent context
        (stream 0 is also the one `step` drives). All K transitions are recorded and
        learned from, with the same gradient steps per transition as `step`, then all K
        plan. A bad entry refuses the whole batch before anything changes; `request_id` as
        in `step`."""
        self._alive()
        rows = self._checked_batch(states, reinforcements, terminals, truncated)
        body = {
            "states": [s.tolist() for s, _ in rows],
            "reinforcements": [None if r is None else r.tolist() for _, r in rows],
            "terminals": [bool(t) for t in terminals],
            "truncated": [bool(t) for t in truncated],
        }
        if (seen := self.repeated(request_id, ("steps", body))) is not None:
            return list(seen.results)
        self._settle_refit()
        self.train_pending()
        previous = [self.stream(k).previous for k in range(len(rows))]
        self._validate(
            [
                (*p, s, r)
                for p, (s, r) in zip(previous, rows, strict=True)
                if p is not None and r is not None
            ]
        )
        starts = []
        try:
            for k, (s, r) in enumerate(rows):
                self._switch(k)
                found = self._observe(s, r, bool(terminals[k]), bool(truncated[k]))
                if found is not None:
                    starts.append(found)
            if starts:
                self._learn_or_wait(np.concatenate(starts))
            results = []
            for k, (s, _) in enumerate(rows):
                self._switch(k)
                results.append(self._act(s, bool(terminals[k] or truncated[k])))
        finally:
            self._switch(0)
        self._answer(request_id, results, ("steps", body))
        self._logged("steps", body if request_id is None else {**body, "request_id": request_id})
        return results

    def repeated(
        self, request_id: str | None, content: tuple[str, dict] | None = None
    ) -> Answered | None:
        """What the last step answered, if it came with this `request_id`. Its `content`
        (kind and body as logged), when given, must be the last step's: an id sent again
        with another step is refused (as the IETF's Idempotency-Key draft answers 422)."""
        answered = self.answered
        if request_id is None or answered is None or answered.request_id != request_id:
            return None
        if content is not None and answered.fingerprint not in (None, fingerprint(*content)):
            raise InvalidArgument(
                "request_id",
                request_id,
                "is the id of the agent's last step, which had another body; "
                "a new step needs a new id",
            )
        return answered

    def _answer(
        self, request_id: str | None, results: list[PlanResult | None], content: tuple[str, dict]
    ) -> None:
        """Keep the answer of a step with a `request_id` (a step without one forgets the
        last: only the agent's latest step can be sent again)."""
        self.answered = (
            None
            if request_id is None
            else Answered(request_id, results, self.model.error, fingerprint(*content))
        )

    def plan(self, state: list[float], initial_plan: list[list[float]] | None) -> PlanResult:
        """Plan from `state` with the current context; nothing is recorded or learned (but
        the plan is counted, and a sampling solver's generator moves on, so it is logged)."""
        self._alive()
        self._settle_refit()
        self.train_pending()
        arch = self.model.graph.arch
        context = self.model.context if arch.context_dim else None
        result = self.planner.plan(state, context, initial_plan)
        self._count_plan(result)
        self._logged("plan", {"state": list(state), "initial_plan": initial_plan})
        return result

    def add_transitions(self, batch: Transitions) -> int:
        """Learn from a batch of recorded transitions; returns how many were accepted."""
        self._alive()
        self._settle_refit()
        self.train_pending()
        starts = self.model.record(*batch)
        self._learn(starts)
        accepted = len(batch.states)
        self.stats.transitions += accepted
        self._logged("transitions", batch.to_json())
        return accepted

    def set_objective(self, objective: Objective) -> None:
        """Swap the objective (section 3): no model or network changes. The cost-to-go, if
        any, belongs to the objective: it is re-fitted from the replay in the background,
        and the next request that steps, plans or learns waits for it and puts it back
        (`_settle_refit`; the caller holds `lock`)."""
        self._alive()
        self._swap(objective)
        if self.value is not None:
            self._start_refit()
        self._logged("objective", objective.to_dict())

    def _swap(self, objective: Objective) -> None:
        """Plan with `objective` from now on (a wrapper that shows the agent's settings keeps
        them current here, before the swap is logged)."""
        self.planner.objective = objective

    def retire(self, locked: bool = False) -> None:
        """Mark the agent deleted (after a step in progress, unless the caller holds the
        lock already) and stop a running re-fit."""
        if not locked:
            with self.lock:
                self.retire(locked=True)
            return
        self.deleted = True
        self._refit = None

    def _alive(self) -> None:
        if self.deleted:
            raise NotFound("agent", self.id)

    @property
    def jit_pending(self) -> bool:
        """Whether any of the agent's kernels is still being compiled."""
        return any(kernel.pending for kernel in self.kernels)

    @property
    def kernels(self) -> list:
        """Every compiled kernel the agent runs: planner, world model, cost-to-go,
        experience network."""
        kernels = [*self.planner.kernels, *self.model.kernels]
        if self.value is not None:
            kernels += self.value.kernels
        if self.experience is not None:
            kernels += self.experience.kernels
        return kernels

    def wait_compiled(self) -> None:
        """Block until every kernel is compiled (or known not to be): compiled speed from
        here on (the numbers are the same either way)."""
        for kernel in self.kernels:
            kernel.wait_compiled()

    @property
    def warnings(self) -> list[str]:
        """What runs slower than it should, for GET .../agent: kernels whose compilation
        failed (the server's log says why) run the interpreted graph."""
        return [
            f"compiling {kernel.function.name()} failed (see the server log); "
            "it runs the interpreted graph"
            for kernel in self.kernels
            if kernel.failed
        ]

    def _learn_experience_from_value(self) -> None:
        """Give the experience network its value term (`ExperienceConfig.value_weight`)."""
        experience = self.config.experience
        if experience is None or experience.value_weight == 0:
            return
        if self.value is None or self.model.graph.arch.context_dim > 0:
            raise InvalidArgument(
                "experience.value_weight",
                experience.value_weight,
                "needs the cost-to-go and a feed-forward world model without observe_change",
            )
        terms = self.config.planner.max_objective_terms
        self.experience.learn_from_value(self.model.graph, self.value.graph, terms)

    def _critic_inputs(self) -> tuple[NDArray[np.float64], ...] | None:
        """The experience network's value-term inputs now (the world model, J and the
        objective's stage arrays), once J closes the energy; None without the term."""
        experience, value = self.config.experience, self.value
        if experience is None or experience.value_weight == 0 or not value.ready:
            return None
        model = self.model
        stage = self._stage_arrays()
        norm = self._norm_s()
        gamma = np.array(value.config.discount)
        return (model.theta, model.norm_vector(), value.phi, *norm, *stage, gamma)

    def _backup(self) -> Backup | None:
        """The world model as J's one-step backups use it (None unless they are asked for)."""
        if self.config.value is None or self.config.value.model_actions == 0:
            return None
        model, experience = self.model, self.experience
        propose = None
        if self.config.value.backup_actions == "experience" and experience.ready:
            propose = experience.proposer()
        return Backup(model.graph.step, model.theta, model.norm_vector(), *self._bounds, propose)

    def _norm_s(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        parts = self.model.graph.split_norm(self.model.norm_vector())
        return parts[0].copy(), parts[1].copy()

    def _stage_arrays(self) -> list[NDArray[np.float64]]:
        """The current objective's stage arrays, built again only when it is swapped."""
        objective = self.planner.objective
        if self._stage is None or self._stage[0] is not objective:
            arch = self.model.graph.arch
            terms = self.config.planner.max_objective_terms
            arrays = objective.stage_arrays(arch.state_dim, arch.reinforcement_dim, terms)
            self._stage = (objective, arrays)
        return self._stage[1]

    def stage_energy(self, state: list[float], reinforcement: list[float]) -> float:
        """The energy of an observed stage, the reinforcement received in `state` (eq. 3)
        and the objective's state terms on it, as J's TD targets count it (without the
        novelty drive): the realized cost that J(s) predicts the discounted sum of."""
        s, r = self._checked(state, reinforcement, "state", "reinforcement")
        return float(self._stage_energy(s, r, *self._stage_arrays()))

    def _learn(self, starts: NDArray[np.int64]) -> None:
        """The world model's gradient steps on `starts`, then as many TD steps for J per
        transition as it asks (none while a re-fit runs)."""
        self.model.train(starts)
        value = self.value
        if value is None or value.refitting or not len(starts):
            return
        transitions = len(starts) // self.config.model.updates_per_transition
        steps = transitions * value.config.updates_per_transition
        value.train(self.model.replay, self._norm_s(), self._stage_arrays(), steps, self._backup())

    # ---- persistence --------------------------------------------------------------------

    def state_dict(self) -> dict[str, NDArray]:
        """Every number of the agent, flat: model (weights, optimiser, replay, context),
        experience network, the plan to warm-start from, the previous step, counters."""
        self.train_pending()
        state = prefixed("model.", self.model.state_dict())
        if self.value is not None:
            state.update(prefixed("value.", self.value.state_dict()))
            # a re-fit in progress is not in the numbers: the agent restarts it when loaded
            state["value_refitting"] = np.array(self.value.refitting)
        if self.experience is not None:
            state.update(prefixed("experience.", self.experience.state_dict()))
        if self.controller.next_plan is not None:
            state["next_plan"] = self.controller.next_plan
        if self.previous is not None:
            state["previous_state"], state["previous_action"] = self.previous
        for k, stream in sorted(self._parked.items()):
            state.update(prefixed(f"streams.{k}.", stream_state(stream)))
        state["controller_rng"] = np.array(json.dumps(self.controller.rng.bit_generator.state))
        if hasattr(self.planner.solver, "state_dict"):  # a sampling solver's generator
            state["solver"] = np.array(json.dumps(self.planner.solver.state_dict()))
        state["stats"] = np.array(json.dumps(asdict(self.stats)))
        if self.answered is not None:
            state["answered"] = np.array(self.answered.to_json())
        return state

    def load_state_dict(self, state: dict[str, NDArray]) -> None:
        """Restore what `state_dict` returned into an agent built from the same config."""
        self.model.load_state_dict(section(state, "model."))
        if self.value is not None:
            self.value.load_state_dict(section(state, "value."))
            self._resume_refit = bool(state["value_refitting"])
            self.value.refitting = self._resume_refit  # the chain alone until it is back
        if self.experience is not None:
            self.experience.load_state_dict(section(state, "experience."))
        self.controller.next_plan = state.get("next_plan")
        self.previous = (
            (state["previous_state"], state["previous_action"])
            if "previous_state" in state
            else None
        )
        self._parked = {}
        for name in state:
            if name.startswith("streams.") and name.endswith(".cursor"):
                k = int(name.split(".")[1])
                if not 0 < k <= EVALUATION:
                    raise ValueError(f"streams.{k}: streams are 1 to {EVALUATION}")
                stream = stream_from(section(state, f"streams.{k}."))
                self.model.replay.checked_cursor(stream.cursor)
                self._parked[k] = stream
        self.controller.rng.bit_generator.state = json.loads(str(state["controller_rng"]))
        if "solver" in state:
            self.planner.solver.load_state_dict(json.loads(str(state["solver"])))
        self.stats = Statistics(**json.loads(str(state["stats"])))
        self.answered = Answered.from_json(str(state["answered"])) if "answered" in state else None

    def learn(self) -> None:
        """Take the gradient steps `step` left for after its answer (thread-safe)."""
        with self.lock:
            self.train_pending()

    def train_pending(self) -> None:
        """Run the gradient steps waiting in `untrained`, if any (the caller holds `lock`)."""
        if self.untrained is not None:
            starts, self.untrained = self.untrained, None
            self._learn(starts)

    # ---- internals ----------------------------------------------------------------------

    def _checked(self, state, reinforcement, state_name: str, reinforcement_name: str):
        arch = self.model.graph.arch
        s = check.array(state_name, state, (arch.state_dim,))
        r = (
            None
            if reinforcement is None
            else check.array(reinforcement_name, reinforcement, (arch.reinforcement_dim,))
        )
        return s, r

    def _checked_batch(self, states, reinforcements, terminals, truncated) -> list[tuple]:
        """A batched step's (state, reinforcement) rows, checked, with one entry of each
        list per state."""
        if not 1 <= len(states) <= MAX_STREAMS:
            raise InvalidArgument("states", f"{len(states)} states", f"1 to {MAX_STREAMS}")
        for name, values in (
            ("reinforcements", reinforcements),
            ("terminals", terminals),
            ("truncated", truncated),
        ):
            if len(values) != len(states):
                raise InvalidArgument(
                    name, f"{len(values)} entries", f"one per state ({len(states)})"
                )
        return [
            self._checked(s, r, f"states.{k}", f"reinforcements.{k}")
            for k, (s, r) in enumerate(zip(states, reinforcements, strict=True))
        ]

    def _validate(self, transitions: list[tuple[NDArray, ...]]) -> None:
        """Refuse, before anything is recorded, what the model would refuse to record of
        these (state, action, next state, reinforcement) transitions."""
        if transitions and self.config.learning:
            self.model.validate(*(np.stack(x) for x in zip(*transitions, strict=True)))

    def _observe(
        self, state: NDArray, reinforcement: NDArray | None, terminal: bool, truncated: bool
    ) -> NDArray[np.int64] | None:
        """Record the active stream's transition into `state` (if it had a previous step)
        and end its episode if this step did; the replay positions to learn on, if any."""
        starts = None
        if self.previous is not None and reinforcement is None:
            self._end_episode()  # a new episode began without a terminal step
        if self.previous is not None and reinforcement is not None:
            starts = self._record(state, reinforcement, terminal, truncated)
        self.stats.steps += 1
        if terminal or truncated:
            self._end_episode()
        return starts

    def _evaluate(self, state: NDArray, starts: bool, ended: bool) -> PlanResult | None:
        """One step of the frozen agent, as TD-MPC2 and RL libraries evaluate: the receding
        horizon kept (the shifted plan and the recurrent context of its own stream,
        EVALUATION), no exploration noise, and nothing recorded, learned or trained, so that
        a learning run with evaluation episodes between its own is the run without them.
        `starts`: the step opens an episode (no reinforcement came with it). A sampling
        solver's generator moves on, as with `plan` (the step is logged)."""
        try:
            self._switch(EVALUATION)
            if self.previous is not None and (starts or ended):
                self._reset_stream()
            elif self.previous is not None:
                self.model.advance_context(*self.previous)
            self.stats.evaluation_steps += 1
            return self._act(state, ended, explore=False)
        finally:
            self._switch(0)

    def _act(self, state: NDArray, ended: bool, explore: bool = True) -> PlanResult | None:
        """Plan for the active stream from `state` (None if its episode just ended);
        `explore`: with exploration noise and the experience network learning the plan."""
        if ended:
            return None
        arch = self.model.graph.arch
        context = self.model.context if arch.context_dim else None
        action, result = self.controller.act(state, context, explore)
        self.previous = (state, action)
        self._count_plan(result)
        result.executed = action  # exploration noise included
        if result.value_in_energy:
            value = self.value(state, self._norm_s())
            result.value = value if np.isfinite(value) else None
        return result

    def _learn_or_wait(self, starts: NDArray[np.int64] | None) -> None:
        if starts is None:
            return
        if self.config.learn_after_reply:
            self.untrained = starts
        else:
            self._learn(starts)

    def _record(
        self, state: NDArray, reinforcement: NDArray, terminal: bool, truncated: bool
    ) -> NDArray[np.int64] | None:
        previous_state, previous_action = self.previous
        starts = None
        if self.config.learning:
            starts = self.model.record(
                previous_state, previous_action, state, reinforcement, [terminal], [truncated]
            )
        elif terminal or truncated:
            self.model.reset_context()
        else:
            self.model.advance_context(previous_state, previous_action)
        self.stats.transitions += 1
        return starts

    def stream(self, k: int) -> Stream:
        """Stream k as it is parked (the active one as it stands)."""
        if k == self._active:
            return Stream(
                self.previous,
                self.controller.next_plan,
                self.model.context,
                self.model.replay.cursor,
            )
        return self._parked.get(k) or Stream(context=np.zeros(self.model.graph.arch.context_dim))

    def _switch(self, k: int) -> None:
        """Make stream k the active one: its previous step, plan, context and replay cursor
        in the fields that `step` uses; the active one parked."""
        if k == self._active:
            return
        self._parked[self._active] = self.stream(self._active)
        stream = self.stream(k)
        self._parked.pop(k, None)
        self.previous, self.controller.next_plan = stream.previous, stream.next_plan
        self.model.context, self.model.replay.cursor = stream.context, stream.cursor
        self._active = k

    def _end_episode(self) -> None:
        self._reset_stream()
        self.stats.episodes += 1

    def _reset_stream(self) -> None:
        """The active stream starts afresh: no previous step, plan or context."""
        self.previous = None
        self.controller.reset()
        self.model.reset_context()

    def _count_plan(self, result: PlanResult) -> None:
        self.stats.plans += 1
        self.stats.last_plan_ms = result.solve_time * 1e3
