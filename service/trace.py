"""What an agent's recent steps looked like, for the live view (`GET /ui`): a bounded record
kept in memory beside the agent, never learned from, stored or replayed, so that it changes
nothing a run computes.

Each step taken with learning notes the reinforcement it brought (the mean over its
components; None at an episode's start), the model's and the cost-to-go's errors after it,
the plan's time and the agent's whole time on the request. Episodes are summed per stream
(a batched step's environment k is stream k), and an episode's return is noted when it ends
(`terminal` or `truncated`) or when the stream starts a new one.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

CAPACITY = 2000
"""Steps and episodes kept; older ones drop out."""
FIELDS = ("step", "reinforcement", "model_error", "td_error", "plan_ms", "step_ms")
RETURN_FIELDS = ("episode", "stream", "return", "steps")


@dataclass(slots=True)
class Trace:
    steps: deque = field(default_factory=lambda: deque(maxlen=CAPACITY))
    """(step, reinforcement, model_error, td_error, plan_ms, step_ms) tuples."""
    returns: deque = field(default_factory=lambda: deque(maxlen=CAPACITY))
    """(episode, stream, return, steps) tuples."""
    recorded: int = 0
    """Steps noted so far: the next step's number."""
    ended: int = 0
    """Episodes ended so far: the next episode's number."""
    _open: dict[int, list[float]] = field(default_factory=dict)
    """Per stream: the running return and step count of its episode."""

    def record(
        self,
        stream: int,
        reinforcement: list[float] | None,
        ended: bool,
        model_error: float | None,
        td_error: float | None,
        plan_ms: float | None,
        step_ms: float,
    ) -> None:
        """Note one step of `stream`."""
        r = None if reinforcement is None else sum(reinforcement) / len(reinforcement)
        if r is None:
            self._close(stream)  # a new episode starts: the last one ended unannounced
        else:
            running = self._open.setdefault(stream, [0.0, 0])
            running[0] += r
            running[1] += 1
        if ended:
            self._close(stream)
        self.steps.append((self.recorded, r, model_error, td_error, plan_ms, step_ms))
        self.recorded += 1

    def since(self, step: int, episode: int) -> dict:
        """What was noted from step number `step` and episode number `episode` on (what a
        poller has not seen yet), as JSON-ready columns."""
        steps = [row for row in self.steps if row[0] >= step]
        returns = [row for row in self.returns if row[0] >= episode]
        return {
            "next_step": self.recorded,
            "next_episode": self.ended,
            "steps": {name: [row[k] for row in steps] for k, name in enumerate(FIELDS)},
            "returns": {name: [row[k] for row in returns] for k, name in enumerate(RETURN_FIELDS)},
        }

    def _close(self, stream: int) -> None:
        running = self._open.pop(stream, None)
        if running is not None and running[1]:
            self.returns.append((self.ended, stream, running[0], running[1]))
            self.ended += 1
