"""The bodies of a step, a batched step, a plan and a batch of transitions, and their
answers."""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from worldplan.models import (
    PlanResult,
    Transitions,
)
from worldplan.models.agent import MAX_STREAMS
from worldplan.service.schemas.fields import (
    MAX_BATCH,
    MAX_HORIZON,
    REQUEST_ID,
    Body,
    Number,
    RequestId,
    Vector,
    as_vector,
)


class StepRequest(Body):
    """One simulator step: the state arrived in and the reinforcement received there."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"state": [0.0, 1.0, 0.0, 0.2, -0.1], "reinforcement": None},
                {"state": [0.0, 1.0, 0.0, 0.2, -0.1], "reinforcement": 0.8},
                {"state": [0.0, 1.0, 0.0, 0.2, -0.1], "reinforcement": 0.1, "terminal": True},
                {"state": [0.0, 1.0, 0.0, 0.2, -0.1], "reinforcement": 0.8, "evaluate": True},
            ]
        }
    )

    state: Vector
    reinforcement: Number | Vector | None = Field(
        None, description="Received on arriving in `state`; null at the start of an episode"
    )
    terminal: bool = Field(False, description="The episode ended in `state`, which absorbs")
    truncated: bool = Field(
        False, description="The episode ended by a time limit: `state` is not absorbing"
    )
    request_id: RequestId | None = Field(None, description=REQUEST_ID)
    evaluate: bool = Field(
        False,
        description="Act as the frozen agent, as evaluation episodes do: the receding "
        "horizon kept (shifted plan and context, on a stream of its own), no exploration "
        "noise, and nothing recorded or learned",
    )


class BatchStepRequest(Body):
    """One step of K environments at once (a vectorised simulator): entry k of each list
    belongs to environment k, which is the agent's stream k, with its own previous step,
    shifted plan and recurrent context (`/step` drives stream 0)."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"states": [[0.0, 1.0, 0.0, 0.2, -0.1], [0.1, 1.0, 0.0, 0.0, 0.3]]},
                {
                    "states": [[0.0, 1.0, 0.0, 0.2, -0.1], [0.1, 1.0, 0.0, 0.0, 0.3]],
                    "reinforcements": [0.8, 0.6],
                    "terminals": [False, True],
                },
            ]
        }
    )

    states: Annotated[list[Vector], Field(min_length=1, max_length=MAX_STREAMS)]
    reinforcements: (
        Annotated[list[Number | Vector | None], Field(max_length=MAX_STREAMS)] | None
    ) = Field(None, description="One per state (null: each environment starts an episode)")
    terminals: Annotated[list[bool], Field(max_length=MAX_STREAMS)] | None = Field(
        None, description="One per state (null: none ended)"
    )
    truncated: Annotated[list[bool], Field(max_length=MAX_STREAMS)] | None = Field(
        None, description="One per state (null: none was cut by a time limit)"
    )
    request_id: RequestId | None = Field(None, description=REQUEST_ID)

    def columns(self) -> dict[str, list]:
        """The keyword arguments of `Agent.step_batch`, every list one per state."""
        k = len(self.states)
        return {
            "states": self.states,
            "reinforcements": (
                [as_vector(r) for r in self.reinforcements]
                if self.reinforcements is not None
                else [None] * k
            ),
            "terminals": self.terminals if self.terminals is not None else [False] * k,
            "truncated": self.truncated if self.truncated is not None else [False] * k,
            "request_id": self.request_id,
        }


class PlanRequest(Body):
    """Plan from `state` without recording or learning anything."""

    model_config = ConfigDict(
        json_schema_extra={"examples": [{"state": [0.0, 1.0, 0.0, 0.2, -0.1]}]}
    )

    state: Vector
    initial_plan: Annotated[list[Vector], Field(max_length=MAX_HORIZON)] | None = None


class PlanResponse(BaseModel):
    """The action to execute and the plan behind it."""

    action: list[float] | None = Field(description="null when the step was terminal")
    plan: list[list[float]] = Field(
        description="N x action_dim: the optimised plan (its first row before any exploration "
        "noise: `action` is what to execute)"
    )
    predicted_states: list[list[float]]
    predicted_reinforcement: list[list[float]] = Field(description="N x reinforcement_dim")
    energy: list[float | None] = Field(description="Energy trace, one entry per iteration + 1")
    iterations: int
    horizon: int
    status: str
    model_error: float | None
    solve_ms: float
    value_in_energy: bool = Field(
        False, description="The learned cost-to-go J closed this plan's energy"
    )
    plans: list[list[list[float]]] | None = Field(
        None,
        description="With planner.record_plans: every iterate of the descent (N x action_dim "
        "each), the initial plan first; empty for a sampling solver, null otherwise",
    )
    value: float | None = Field(
        None,
        description="J at the state sent, in energy units: the discounted sum of stage "
        "energies the agent expects from there (null without J in the energy, and for /plan)",
    )
    stage_energy: float | None = Field(
        None,
        description="The energy of the stage just received (the reinforcement sent and the "
        "objective's state terms on the state sent), as J's targets count it: the realized "
        "cost whose discounted sum `value` predicts (null without a reinforcement)",
    )

    @classmethod
    def from_result(
        cls,
        result: PlanResult | None,
        model_error: float | None,
        with_action: bool = True,
        stage_energy: float | None = None,
    ) -> PlanResponse:
        """Translate a core `PlanResult` (None: a terminal step), with the energy of the
        stage the step received."""
        if result is None:
            return cls(
                action=None,
                plan=[],
                predicted_states=[],
                predicted_reinforcement=[],
                energy=[],
                iterations=0,
                horizon=0,
                status="terminal",
                model_error=model_error,
                solve_ms=0.0,
                stage_energy=stage_energy,
            )
        return cls(
            action=result.action.tolist() if with_action else None,
            plan=result.actions.tolist(),
            predicted_states=result.states.tolist(),
            predicted_reinforcement=result.reinforcements.tolist(),
            energy=[e if math.isfinite(e) else None for e in result.energies],
            iterations=result.iterations,
            horizon=result.horizon,
            status=result.status,
            model_error=model_error,
            solve_ms=result.solve_time * 1e3,
            value_in_energy=result.value_in_energy,
            plans=None if result.plans is None else [p.tolist() for p in result.plans],
            value=result.value,
            stage_energy=stage_energy,
        )


class BatchStepResponse(BaseModel):
    """The answer to a batched step: what `/step` answers, once per environment."""

    steps: list[PlanResponse]


class Transition(Body):
    """One recorded transition."""

    state: Vector
    action: Vector
    next_state: Vector
    reinforcement: Number | Vector
    terminal: bool = False
    truncated: bool = Field(False, description="The episode ended here by a time limit")


class TransitionBatch(Body):
    """POST /v1/agents/{agent_id}/transitions."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "transitions": [
                        {
                            "state": [0.0, 1.0, 0.0, 0.2, -0.1],
                            "action": [0.5],
                            "next_state": [0.01, 1.0, 0.0, 0.25, -0.1],
                            "reinforcement": 0.9,
                        }
                    ]
                }
            ]
        }
    )

    transitions: Annotated[list[Transition], Field(min_length=1, max_length=MAX_BATCH)]

    def to_core(self) -> Transitions:
        """The core's batch: one list per field, the rows as sent (checked by the model)."""
        rows = self.transitions
        return Transitions(
            states=[t.state for t in rows],
            actions=[t.action for t in rows],
            next_states=[t.next_state for t in rows],
            reinforcements=[as_vector(t.reinforcement) for t in rows],
            terminals=[t.terminal for t in rows],
            truncated=[t.truncated for t in rows],
        )


class TransitionsAccepted(BaseModel):
    """How a batch went."""

    accepted: int
    transitions: int
    model_error: float | None
