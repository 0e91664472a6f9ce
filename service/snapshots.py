"""Whole-agent snapshots as portable files: `GET /v1/agents/{id}/snapshot` writes one,
`POST /v1/agents` with this media type makes an agent from one (`worldplan agent export` and
`import`). Beyond `/model`'s weights, a snapshot holds everything `Agent.state_dict` does:
optimiser moments, normalisers, replay, random generators, counters, the shifted plan, the
recurrent context, the cost-to-go and the experience network, with the agent's settings.

The file is an .npz archive (no pickles). An import is checked against a fresh agent of the
snapshot's settings: the same arrays, of the same kinds and shapes (the replay's rows up to
its capacity), every number finite and within the bounds the agent accepts, before anything
is loaded; a snapshot that fails is refused whole, naming the array.
"""

from __future__ import annotations

import json
import zipfile

import numpy as np
from numpy.typing import NDArray

from worldplan.models.agent import EVALUATION
from worldplan.models.errors import InvalidArgument
from worldplan.models.persistence import prefixed, section
from worldplan.models.validation import MAX_VALUE
from worldplan.service.agent import ServedAgent
from worldplan.service.limits import SNAPSHOT_TYPE
from worldplan.service.store import SCHEMA_VERSION, decode_state, encode_state

MEDIA_TYPE = SNAPSHOT_TYPE
FORMAT = "worldplan-agent"


def export_snapshot(agent: ServedAgent) -> bytes:
    """The agent as a portable file (the caller holds its lock)."""
    return encode_state(
        {
            "format": np.array(FORMAT),
            "schema": np.array(SCHEMA_VERSION),
            "request": np.array(json.dumps(agent.request)),
            **prefixed("agent.", agent.state_dict()),
        }
    )


def read_snapshot(data: bytes) -> tuple[dict, dict[str, NDArray]]:
    """The settings and the state in a snapshot file, or InvalidArgument saying why not."""
    try:
        archive = decode_state(data)
        kind, schema = str(archive["format"]), int(archive["schema"])
        request = json.loads(str(archive["request"]))
    except (ValueError, KeyError, OSError, TypeError, EOFError, zipfile.BadZipFile) as exc:
        raise InvalidArgument(
            "snapshot", f"{len(data)} bytes", f"not a snapshot file ({exc})"
        ) from None
    if kind != FORMAT or schema != SCHEMA_VERSION:
        raise InvalidArgument(
            "snapshot",
            f"{kind} schema {schema}",
            f"this worldplan reads {FORMAT} schema {SCHEMA_VERSION}",
        )
    if not isinstance(request, dict):
        raise InvalidArgument("snapshot.request", type(request).__name__, "must be an object")
    return request, section(archive, "agent.")


def load_checked(agent: ServedAgent, state: dict[str, NDArray]) -> None:
    """Load `state` into the fresh `agent` if it fits it exactly, else InvalidArgument."""
    arch = agent.model.graph.arch
    template = {
        **agent.state_dict(),  # a fresh agent has no plan to shift and no previous step yet
        "next_plan": np.zeros((agent.config.planner.horizon, arch.action_dim)),
        "previous_state": np.zeros(arch.state_dim),
        "previous_action": np.zeros(arch.action_dim),
        "answered": np.array("{}"),
    }
    optional = {"next_plan", "previous_state", "previous_action", "answered"}
    if "previous_state" in state or "previous_action" in state:
        optional -= {"previous_state", "previous_action"}  # both or neither
    links = {f"model.replay.{name}" for name in ("successor", "predecessor", "last")}
    if not links & set(state):
        optional |= links  # a snapshot from before the streams: the links are rebuilt
    template = {k: v for k, v in template.items() if k in state or k not in optional}
    template.update(_stream_template(agent, template, state))
    if set(state) != set(template):
        extra, missing = sorted(set(state) - set(template)), sorted(set(template) - set(state))
        raise InvalidArgument(
            "snapshot", f"extra {extra[:3]}, missing {missing[:3]}", "does not fit"
        )
    for name, expected in template.items():
        value = state[name]
        field = f"snapshot.{name}"
        if value.dtype.kind != expected.dtype.kind:
            raise InvalidArgument(field, str(value.dtype), f"must be {expected.dtype}")
        limit = _row_limit(agent, name)
        rows = expected.ndim >= 1 and limit is not None
        if rows and (
            value.ndim != expected.ndim
            or value.shape[1:] != expected.shape[1:]
            or len(value) > limit
        ):
            raise InvalidArgument(
                field, value.shape, f"must be (up to {limit},) + {expected.shape[1:]}"
            )
        if not rows and value.shape != expected.shape:
            raise InvalidArgument(field, value.shape, f"must have shape {expected.shape}")
        unmeasured = expected.dtype.kind == "f" and expected.ndim == 0 and np.isnan(expected)
        numbers = value[~np.isnan(value)] if unmeasured else value  # an error not yet measured
        if value.dtype.kind == "f" and not (
            np.all(np.isfinite(numbers)) and np.all(np.abs(numbers) <= MAX_VALUE)
        ):
            raise InvalidArgument(field, "a value", f"must be finite and within +-{MAX_VALUE:g}")
    try:
        agent.load_state_dict(state)
    except (ValueError, KeyError, TypeError, IndexError) as exc:
        raise InvalidArgument("snapshot", "its contents", f"cannot be loaded ({exc})") from None


def _row_limit(agent: ServedAgent, name: str) -> int | None:
    """How many rows an array of variable length may have (None: its shape is fixed): the
    replays' up to their capacities, a plan up to the horizon."""
    if name.startswith("model.replay."):
        return agent.config.model.replay_capacity
    if name in ("experience.inputs", "experience.targets"):
        return agent.config.experience.replay_capacity
    if name == "next_plan" or name.endswith(".next_plan"):
        return agent.config.planner.horizon
    return None


def _stream_template(agent: ServedAgent, template: dict, state: dict) -> dict[str, NDArray]:
    """What each parked stream of batched steps in `state` must hold (`Agent.state_dict`)."""
    streams = {name.split(".")[1] for name in state if name.startswith("streams.")}
    context = agent.model.context
    expected = {}
    for k in sorted(streams):
        if not (k.isdigit() and 0 < int(k) <= EVALUATION):
            raise InvalidArgument("snapshot", f"streams.{k}", f"streams are 1 to {EVALUATION}")
        prefix = f"streams.{k}."
        expected[prefix + "context"] = context
        expected[prefix + "cursor"] = np.zeros(2, dtype=np.int64)
        for name in ("next_plan", "previous_state", "previous_action"):
            if prefix + name in state:
                expected[prefix + name] = template.get(name, _OPTIONAL[name](agent))
    return expected


_OPTIONAL = {
    "next_plan": lambda a: np.zeros((a.config.planner.horizon, a.model.graph.arch.action_dim)),
    "previous_state": lambda a: np.zeros(a.model.graph.arch.state_dim),
    "previous_action": lambda a: np.zeros(a.model.graph.arch.action_dim),
}
