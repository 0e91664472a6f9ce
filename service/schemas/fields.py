"""The caps on what one request may ask for, the field types every body shares, and the
tie to the core's configs: their defaults, docstrings and choice lists."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import textwrap
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from worldplan.models.chain import MODES
from worldplan.models.networks import ACTIVATIONS
from worldplan.models.objective import LOSSES
from worldplan.models.optimizers import OPTIMIZERS
from worldplan.models.solvers import SOLVERS
from worldplan.models.solvers.descent import STEP_RULES
from worldplan.models.validation import MAX_VALUE
from worldplan.models.value import BACKUP_ACTIONS
from worldplan.models.world_model import KINDS
from worldplan.models.world_model import MAX_HIDDEN_LAYERS as MAX_CORE_LAYERS

# What one HTTP request may ask for. Each lies within the core's cap of the same name
# (tests/service/test_defaults.py); where it is tighter, it bounds what the core's caps do
# not: the seconds and memory it takes to build a requested agent, before the step-cost
# and replay-memory caps bound its steps.
MAX_DIM = 64
MAX_HIDDEN_UNITS = 256
MAX_HIDDEN_LAYERS = MAX_CORE_LAYERS
MAX_HORIZON = 128
MAX_ITERATIONS = 1000
MAX_BATCH = 5000
MAX_TERMS = 16
MAX_REPLAY = 200_000
MAX_SAMPLES = 4096
MAX_AGENT_BYTES = 256 * 2**20
"""Cap on the replay memory one agent may hold."""
MAX_RECORDED = 100_000
"""Cap on the numbers of the recorded plans one reply may carry: (iterations + 1) x horizon x
action_dim, with `planner.record_plans`."""


class Body(BaseModel):
    """Strict JSON: unknown fields, non-finite numbers (NaN, Infinity) and values of the wrong
    type (a boolean for a number, say) are rejected."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


Number = Annotated[float, Field(ge=-MAX_VALUE, le=MAX_VALUE)]
"""A number that enters learning: finite, and small enough that its squares and sums cannot
overflow (`models.validation.MAX_VALUE`)."""
Vector = Annotated[list[Number], Field(min_length=1, max_length=MAX_DIM)]
RequestId = Annotated[str, Field(pattern=r"^[A-Za-z0-9._:-]{1,64}$")]
REQUEST_ID = (
    "The client's id of this step (1-64 letters, digits, . _ : -; a UUID, say): sent again "
    "with the id of the agent's last step, it gets that step's answer and is not applied "
    "again, so a step whose reply was lost (a timeout, a crash) can be retried safely; "
    "the last step's id with a different body is refused (422)"
)
Bound = Number | Vector
Hidden = Annotated[
    list[Annotated[int, Field(ge=1, le=MAX_HIDDEN_UNITS)]],
    Field(min_length=1, max_length=MAX_HIDDEN_LAYERS),
]


# Every choice a setting offers, as the core lists it: the contract's enums are the core's.
Kind = Literal[KINDS]
Activation = Literal[tuple(ACTIVATIONS)]
OptimizerName = Literal[tuple(OPTIMIZERS)]
StepRule = Literal[tuple(STEP_RULES)]
GradientMode = Literal[tuple(MODES)]
Solver = Literal[tuple(SOLVERS)]
Loss = Literal[LOSSES]
BackupActions = Literal[BACKUP_ACTIONS]


def core(config: type, name: str) -> Any:
    """The default of the core config's field `name`: the one source of every default the
    schema shows (tuples as the lists JSON has)."""
    field = next(f for f in dataclasses.fields(config) if f.name == name)
    value = field.default
    if value is dataclasses.MISSING:
        value = field.default_factory()
    return list(value) if isinstance(value, tuple) else value


def core_docs(config: type) -> dict[str, str]:
    """The docstrings under the core config's fields (PEP 257's attribute docstrings): the
    one source of the descriptions the schema shows for the core's settings."""
    body = ast.parse(textwrap.dedent(inspect.getsource(config))).body[0].body
    return {
        field.target.id: " ".join(doc.value.value.split())
        for field, doc in zip(body, body[1:], strict=False)
        if isinstance(field, ast.AnnAssign)
        and isinstance(doc, ast.Expr)
        and isinstance(doc.value, ast.Constant)
        and isinstance(doc.value.value, str)
    }


def described_by(config: type):
    """Give every field of the decorated schema that has no description of its own the core
    config's docstring of the same field."""

    def describe(schema: type[BaseModel]) -> type[BaseModel]:
        docs = core_docs(config)
        for name, field in schema.model_fields.items():
            if field.description is None and name in docs:
                field.description = docs[name]
        schema.model_rebuild(force=True)
        return schema

    return describe


def as_vector(value: float | list[float] | None) -> list[float] | None:
    """A reinforcement given as one number or as a list, as a list (None stays None)."""
    return [value] if isinstance(value, float | int) else value


def as_tuple(value: float | list[float]) -> float | tuple[float, ...]:
    return tuple(value) if isinstance(value, list) else value
