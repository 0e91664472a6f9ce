"""The streams of an agent: what each environment of a batched step, and the frozen agent's
evaluation, keeps between its steps (its previous step, shifted plan, recurrent context and
place in the replay)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from worldplan.models.replay import NONE

MAX_STREAMS = 64
"""Environments one batched step may carry."""
EVALUATION = MAX_STREAMS
"""The stream of evaluation steps (`Agent.step` with `evaluate`): its own previous step,
shifted plan and context, so that evaluating never touches a learning episode."""


@dataclass(slots=True)
class Stream:
    """What one environment of a batched step keeps between its steps."""

    previous: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    """The state it was in and the action it was sent (None at an episode's start)."""
    next_plan: NDArray[np.float64] | None = None
    """Its previous plan, shifted: the warm start of its next one."""
    context: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    """The recurrent model's running context."""
    cursor: tuple[int, int] = (NONE, NONE)
    """Its place in the replay (`ReplayBuffer.cursor`)."""


def stream_state(stream: Stream) -> dict[str, NDArray]:
    state = {"context": stream.context, "cursor": np.array(stream.cursor, dtype=np.int64)}
    if stream.next_plan is not None:
        state["next_plan"] = stream.next_plan
    if stream.previous is not None:
        state["previous_state"], state["previous_action"] = stream.previous
    return state


def stream_from(state: dict[str, NDArray]) -> Stream:
    previous = (
        (state["previous_state"], state["previous_action"]) if "previous_state" in state else None
    )
    cursor = tuple(int(v) for v in state["cursor"])
    return Stream(previous, state.get("next_plan"), np.asarray(state["context"]), cursor)
