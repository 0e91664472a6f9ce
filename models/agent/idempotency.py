"""What makes a step safe to send twice: the agent's last answer to a client's `request_id`,
with the fingerprint of the step's body, kept and stored with the agent."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from worldplan.models.planner import PlanResult


@dataclass(frozen=True, slots=True)
class Answered:
    """The agent's last step (or batched step) that came with a client's `request_id`: what
    it answered, so that the same request sent again gets the same answer and is not
    applied twice (a retry after a lost reply, a timeout or a crash)."""

    request_id: str
    results: list[PlanResult | None]
    model_error: float | None
    fingerprint: str | None = None
    """SHA-256 of the step's body as logged (`fingerprint`); None in snapshots written
    before it was kept, whose repeats are not compared."""

    def to_json(self) -> str:
        results = [None if r is None else result_json(r) for r in self.results]
        return json.dumps(
            {
                "request_id": self.request_id,
                "results": results,
                "model_error": self.model_error,
                "fingerprint": self.fingerprint,
            }
        )

    @classmethod
    def from_json(cls, text: str) -> Answered:
        data = json.loads(text)
        results = [None if r is None else result_from(r) for r in data["results"]]
        return cls(str(data["request_id"]), results, data["model_error"], data.get("fingerprint"))


def fingerprint(kind: str, body: dict) -> str:
    """What identifies a step's content: the hash of its kind and its body as logged (the
    validated values, so that a step replayed from the log hashes as it did when sent)."""
    text = json.dumps([kind, body], sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


RESULT_ARRAYS = ("actions", "states", "reinforcements", "contexts", "initial_plan")


def result_json(result: PlanResult) -> dict:
    """A kept answer as JSON: every field of the plan result, arrays as lists with their
    shapes."""
    data = {name: getattr(result, name) for name in PlanResult.__dataclass_fields__}
    data.update({name: data[name].tolist() for name in RESULT_ARRAYS})
    data["shapes"] = {name: list(getattr(result, name).shape) for name in RESULT_ARRAYS}
    data["plans"] = None  # intermediate plans are not part of an answer
    if result.executed is not None:
        data["executed"] = result.executed.tolist()
    return data


def result_from(data: dict) -> PlanResult:
    """The plan result `result_json` wrote (answers kept before `executed` existed have the
    sent action as the plan's first)."""
    shapes = data.pop("shapes")
    for name in RESULT_ARRAYS:
        data[name] = np.asarray(data[name], dtype=np.float64).reshape(shapes[name])
    if data.get("executed") is not None:
        data["executed"] = np.asarray(data["executed"], dtype=np.float64)
    return PlanResult(**data)
