"""Shared fixtures: small world models with known weights."""

from __future__ import annotations

import os
from collections.abc import Iterator

import numpy as np
import pytest

from worldplan.client import LocalServer, PlannerClient
from worldplan.models import ModelConfig, WorldModel

# Unit tests run the interpreted graphs; tests of the compiled kernels switch this back on.
os.environ.setdefault("WORLDPLAN_JIT", "0")
# Apps and servers keep their agents in memory; the durability tests name a folder.
os.environ.setdefault("WORLDPLAN_DATA", ":memory:")


def linear_model(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> WorldModel:
    """A world model that is exactly s' = A s + B a, r = C s + D a.

    Linear hidden units copy the (unnormalised, as no data was seen) input; the output
    layer holds [A B; C D].
    """
    ns, na = B.shape
    nr = C.shape[0]
    config = ModelConfig(
        state_dim=ns,
        action_dim=na,
        reinforcement_dim=nr,
        hidden_sizes=(ns + na,),
        activation="linear",
        predict_delta=False,
    )
    model = WorldModel(config)
    network = model.graph.network
    theta = np.zeros(network.n_weights)
    w1 = np.eye(ns + na)
    w2 = np.block([[A, B], [C, D]])
    first, second = network.offsets[0], network.offsets[1]
    theta[first : first + w1.size] = w1.ravel(order="F")
    theta[second : second + w2.size] = w2.ravel(order="F")
    model.theta[:] = theta
    return model


@pytest.fixture
def double_integrator() -> WorldModel:
    """Position and velocity driven by a force; reinforcement is the next position."""
    dt = 0.5
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt**2], [dt]])
    C = np.array([[1.0, dt]])
    D = np.array([[0.5 * dt**2]])
    return linear_model(A, B, C, D)


def random_model(kind: str, seed: int = 0, **overrides) -> WorldModel:
    """A model with random weights and random normalisation statistics."""
    config = ModelConfig(
        state_dim=3,
        action_dim=2,
        reinforcement_dim=2,
        kind=kind,
        hidden_sizes=(7, 5),
        seed=seed,
        **overrides,
    )
    model = WorldModel(config)
    rng = np.random.default_rng(seed)
    model.theta[:] = rng.normal(0.0, 0.6, model.theta.size)
    data = rng.normal(size=(20, 3))
    model.normalizers["s"].observe(data)
    model.normalizers["a"].observe(rng.normal(size=(20, 2)))
    model.normalizers["y"].observe(0.3 * data)
    model.normalizers["r"].observe(rng.normal(size=(20, 2)))
    model.invalidate_norm()
    return model


@pytest.fixture(scope="session")
def live_url() -> Iterator[str]:
    with LocalServer(env={"WORLDPLAN_JIT": "0"}) as url:
        yield url


@pytest.fixture
def planner_client(live_url: str) -> Iterator[PlannerClient]:
    with PlannerClient(live_url) as http:
        yield http
