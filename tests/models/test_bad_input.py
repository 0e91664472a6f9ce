"""Bad input raises ValueError naming the field and the value, never a CasADi traceback."""

from __future__ import annotations

import numpy as np
import pytest

from worldplan.models import (
    InvalidArgument,
    ModelConfig,
    Objective,
    Planner,
    PlannerConfig,
    StateTerm,
    WorldModel,
)

NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"kind": "gru"}, r"kind='gru'"),
        ({"state_dim": 0}, r"state_dim=0"),
        ({"action_dim": 2.5}, r"action_dim=2.5"),
        ({"hidden_sizes": (4096,)}, r"hidden_sizes=4096: must be at most 1024"),
        ({"hidden_sizes": [32]}, r"hidden_sizes=\[32\]"),
        ({"hidden_sizes": (8,) * 5}, r"hidden_sizes"),
        ({"activation": "swish"}, r"activation='swish'"),
        ({"learning_rate": NAN}, r"learning_rate=nan: must be finite"),
        ({"window": 4}, r"window=4: must be 1 for a feed-forward model"),
        ({"batch_size": 10**6}, r"batch_size=1000000"),
    ],
    ids=[
        "kind",
        "state-dim",
        "action-dim-float",
        "hidden-too-big",
        "hidden-list",
        "too-many-layers",
        "activation",
        "nan-learning-rate",
        "mlp-window",
        "batch-too-big",
    ],
)
def test_model_config_rejects(overrides, match):
    settings = {"state_dim": 2, "action_dim": 1, **overrides}
    with pytest.raises(ValueError, match=match):
        ModelConfig(**settings)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"horizon": 0}, r"horizon=0: must be an integer >= 1"),
        ({"horizon": 10**6}, r"horizon=1000000: must be at most 256"),
        ({"iterations": -1}, r"iterations=-1"),
        ({"iterations": 10**7}, r"iterations=10000000"),
        ({"action_low": 1.0, "action_high": -1.0}, r"action_low=1.0: must not exceed"),
        ({"action_low": NAN}, r"action_low=nan"),
        ({"gradient": "adjoint"}, r"gradient='adjoint'"),
        ({"solver": "snopt"}, r"solver='snopt'"),
        ({"step_size": INF}, r"step_size=inf"),
        ({"step_rule": "newton"}, r"step_rule='newton'"),
        ({"solver": "cem", "samples": 0}, r"samples=0: must be an integer >= 1"),
        ({"solver": "cem", "samples": 10**6}, r"samples=1000000: must be at most"),
        ({"sampling_iterations": 1000}, r"sampling_iterations=1000"),
        ({"solver": "cem", "samples": 10, "elites": 11}, r"elites=11: must not exceed samples=10"),
        ({"initial_std": NAN}, r"initial_std=nan"),
        ({"momentum": 1.0}, r"momentum=1.0: must be below 1"),
        ({"temperature": 0.0}, r"temperature=0.0"),
        ({"seed": -1}, r"seed=-1"),
    ],
    ids=[
        "horizon-0",
        "horizon-huge",
        "iterations-negative",
        "iterations-huge",
        "low-above-high",
        "nan-bound",
        "gradient",
        "solver",
        "inf-step",
        "step-rule",
        "samples-0",
        "samples-huge",
        "sampling-iterations",
        "elites-above-samples",
        "nan-std",
        "momentum-1",
        "temperature-0",
        "seed",
    ],
)
def test_planner_config_rejects(overrides, match):
    with pytest.raises(ValueError, match=match):
        PlannerConfig(**overrides)


@pytest.fixture
def planner() -> Planner:
    model = WorldModel(ModelConfig(state_dim=2, action_dim=1))
    return Planner(model, PlannerConfig(horizon=3, jit=False))


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda p: p.plan([0.0, NAN]), r"state=.*finite"),
        (lambda p: p.plan([0.0, INF]), r"state=.*finite"),
        (lambda p: p.plan([0.0, 0.0, 0.0]), r"state=.*shape \(2,\)"),
        (lambda p: p.plan("abc"), r"state='abc'"),
        (lambda p: p.plan([0.0, 0.0], initial_plan=np.zeros((2, 1))), r"initial_plan=.*\(3, 1\)"),
        (lambda p: p.plan([0.0, 0.0], context=[1.0]), r"context=\[1.0\]"),
        (lambda p: p.energy_and_gradient([0.0, 0.0], np.zeros((3, 1)), mode="x"), r"mode='x'"),
        (lambda p: p.model.predict([0.0, 0.0], [NAN]), r"action=.*finite"),
        (lambda p: p.model.update([0.0, 0.0], [0.0], [0.0, INF], [1.0]), r"next_states="),
        (
            lambda p: p.model.update([[0.0, 0.0]] * 2, [[0.0]], [[0.0, 0.0]] * 2, [[1.0]] * 2),
            r"actions=.*2 rows",
        ),
        (
            lambda p: setattr(p, "objective", Objective(terms=(StateTerm((1.0,)),))),
            r"coefficients=\(1.0,\): needs 2 entries",
        ),
        (
            lambda p: setattr(p, "objective", Objective(reinforcement_target=(1.0, 1.0))),
            r"reinforcement_target=\(1.0, 1.0\)",
        ),
    ],
    ids=[
        "nan-state",
        "inf-state",
        "long-state",
        "string-state",
        "plan-shape",
        "context-on-mlp",
        "mode",
        "nan-action",
        "inf-next-state",
        "row-mismatch",
        "term-length",
        "target-length",
    ],
)
def test_planner_and_model_reject(planner, call, match):
    weights = planner.model.theta.copy()
    with pytest.raises(InvalidArgument, match=match):
        call(planner)
    np.testing.assert_array_equal(planner.model.theta, weights)  # nothing learned is lost


def test_bounds_of_the_wrong_length_are_rejected_at_planner_creation():
    model = WorldModel(ModelConfig(state_dim=2, action_dim=2))
    with pytest.raises(ValueError, match=r"action_low=\[-1.0, -1.0, -1.0\]: needs 1 or 2"):
        Planner(model, PlannerConfig(action_low=(-1.0, -1.0, -1.0), jit=False))


def test_objective_values_are_checked():
    with pytest.raises(ValueError, match=r"stage_weight_base=nan"):
        Objective(stage_weight_base=NAN)
    with pytest.raises(ValueError, match=r"reinforcement_loss='cubic'"):
        Objective(reinforcement_loss="cubic")
    with pytest.raises(ValueError, match=r"reinforcement_delta=0.0"):
        Objective(reinforcement_loss="pseudo_huber", reinforcement_delta=0.0)
    with pytest.raises(ValueError, match=r"weight=-1.0"):
        StateTerm((1.0,), weight=-1.0)
