"""The learned numbers as JSON (`GET`/`PUT .../model`), checked as data."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from worldplan.models.validation import MAX_WEIGHT
from worldplan.service.schemas.fields import (
    Body,
    Number,
)

Weights = Annotated[
    list[Annotated[float, Field(ge=-MAX_WEIGHT, le=MAX_WEIGHT)]], Field(max_length=5_000_000)
]


class NormalizerState(Body):
    """Running statistics of one normaliser: `count` vectors seen, their `mean` and their sum
    of squared deviations `m2` (Welford's), which cannot be negative."""

    count: int = Field(ge=0, le=2**53, description="Exact as a float up to 2^53")
    mean: Annotated[list[Number], Field(max_length=1024)]
    m2: Annotated[list[Annotated[float, Field(ge=0)]], Field(max_length=1024)]


class ModelWeights(Body):
    """GET/PUT /v1/agents/{agent_id}/model: the learned numbers as JSON."""

    theta: Weights
    twin_theta: Weights | None = None
    normalizers: dict[Literal["s", "a", "y", "r"], NormalizerState]
    experience_phi: Weights | None = None
    experience_normalizer: NormalizerState | None = None
    value_phi: Weights | None = Field(None, description="The cost-to-go's weights")
    value_phi_target: Weights | None = Field(None, description="Its target copy")
    value_updates: int | None = Field(
        None,
        ge=0,
        le=10**12,
        description="TD steps J has taken (it is in the energy from min_transitions on); "
        "weights given without it count as trained",
    )
    novelty_psi: Weights | None = Field(None, description="The novelty drive's RND predictor")
    novelty_chi: Weights | None = Field(None, description="Its fixed random target network")
    novelty_mean_error: float | None = Field(
        None,
        ge=0,
        le=1e300,
        description="e_bar, the running mean of the predictor's error (null: not yet trained, "
        "the drive is off)",
    )
