"""Online system identification (section 2.1), the smoothed twin (section 4), persistence."""

from __future__ import annotations

import numpy as np
import pytest

from worldplan.models import ModelConfig, Planner, PlannerConfig, WorldModel

PAPER = {"hidden_sizes": (32,), "updates_per_transition": 1}
"""The model these tests were calibrated with (the core's defaults before 64 units and 4
updates per transition)."""


def _pendulum_stream(steps: int, seed: int = 0):
    """A damped pendulum pushed by random torques; reinforcement is the cosine of its angle."""
    rng = np.random.default_rng(seed)
    s = np.array([0.5, 0.0])
    for _ in range(steps):
        a = rng.uniform(-1.0, 1.0, 1)
        s1 = np.array([s[0] + 0.05 * s[1], 0.98 * s[1] - 0.5 * np.sin(s[0]) + 0.1 * a[0]])
        yield s, a, s1, np.array([np.cos(s1[0])])
        s = s1


@pytest.mark.parametrize(("kind", "window"), [("mlp", 1), ("elman", 4)], ids=["mlp", "elman"])
@pytest.mark.slow
def test_online_learning_lowers_the_prediction_error(kind, window):
    model = WorldModel(ModelConfig(state_dim=2, action_dim=1, kind=kind, window=window, seed=1))
    errors = []
    for k, (s, a, s1, r) in enumerate(_pendulum_stream(600)):
        model.update(s, a, s1, r)
        if k % 100 == 99:
            errors.append(model.error)
    assert errors[-1] < 0.5 * errors[0]
    assert model.transitions == 600


def _hidden_velocity_episode(rng: np.random.Generator, steps: int):
    """Only the position x is observed, not the episode's constant velocity v."""
    x, v = rng.uniform(-3, 3), rng.choice([-0.5, 0.5])
    for _ in range(steps):
        a = rng.uniform(-1, 1, 1)
        yield np.array([x]), a, np.array([x + v])
        x += v


def _held_out_error(model: WorldModel, rng: np.random.Generator) -> float:
    errors = []
    for _ in range(10):
        context = None
        for s, a, s1 in _hidden_velocity_episode(rng, 10):
            prediction = model.predict(s, a, context)
            context = prediction.context if model.graph.arch.context_dim else None
            errors.append(abs(prediction.next_state[0] - s1[0]))
    return float(np.mean(errors))


def _learn_hidden_velocity(models: tuple[WorldModel, ...], episodes: int) -> None:
    """Train every model on the same hidden-velocity episodes (seed 0), side by side."""
    rng = np.random.default_rng(0)
    for _ in range(episodes):
        for s, a, s1 in _hidden_velocity_episode(rng, 10):
            for model in models:
                model.update(s, a, s1, s1)
        for model in models:
            model.reset_context()


@pytest.mark.slow
def test_elman_context_carries_what_the_state_does_not_show():
    config = {"state_dim": 1, "action_dim": 1, "learning_rate": 1e-2, "seed": 2, **PAPER}
    mlp = WorldModel(ModelConfig(**config))
    elman = WorldModel(ModelConfig(kind="elman", window=4, **config))
    _learn_hidden_velocity((mlp, elman), 120)
    assert _held_out_error(elman, np.random.default_rng(1)) < 0.7 * _held_out_error(
        mlp, np.random.default_rng(1)
    )


@pytest.mark.parametrize("kind", ["mlp", "elman"])
@pytest.mark.slow
def test_the_observed_change_shows_the_hidden_velocity(kind):
    """With the change since the previous state in its context, a model knows the velocity
    from the second step of an episode on; without, it cannot (mlp)."""
    config = {"state_dim": 1, "action_dim": 1, "learning_rate": 1e-2, "seed": 2, **PAPER}
    blind = WorldModel(ModelConfig(**config))
    seeing = WorldModel(ModelConfig(kind=kind, observe_change=True, **config))
    _learn_hidden_velocity((blind, seeing), 60)
    hidden = seeing.graph.arch.hidden_sizes[0] if kind == "elman" else 0
    assert seeing.graph.arch.context_dim == hidden + 2  # + previous state, + its flag
    error = _held_out_error(seeing, np.random.default_rng(1))
    # An episode's first step cannot show the velocity: |v| = 0.5 in 1 of 10 steps.
    assert error < 0.065
    assert error < 0.5 * _held_out_error(blind, np.random.default_rng(1))


def test_update_with_terminal_resets_the_context():
    model = WorldModel(ModelConfig(state_dim=2, action_dim=1, kind="elman", window=2))
    model.update(
        [[0.1, 0.2], [0.2, 0.1]], [[0.3], [-0.3]], [[0.2, 0.1], [0.3, 0.0]], [[1.0], [0.0]]
    )
    assert np.any(model.context != 0)
    model.update([0.2, 0.1], [0.3], [0.3, 0.0], [1.0], terminals=[True])
    np.testing.assert_array_equal(model.context, 0.0)


@pytest.mark.parametrize("kind", ["mlp", "elman"])
def test_save_and_load_round_trip_exactly(tmp_path, kind):
    config = ModelConfig(
        state_dim=2,
        action_dim=1,
        kind=kind,
        window=3 if kind == "elman" else 1,
        smoothing_weight_decay=1e-2,
        hidden_sizes=(8, 4),
        seed=5,
    )
    model = WorldModel(config)
    stream = list(_pendulum_stream(60))
    for s, a, s1, r in stream[:40]:
        model.update(s, a, s1, r)
    model.save(tmp_path / "model.npz")
    loaded = WorldModel.load(tmp_path / "model.npz")

    assert loaded.config == config
    np.testing.assert_array_equal(loaded.theta, model.theta)
    np.testing.assert_array_equal(loaded.twin_theta, model.twin_theta)
    np.testing.assert_array_equal(loaded.norm_vector(), model.norm_vector())
    np.testing.assert_array_equal(loaded.context, model.context)
    assert loaded.error == model.error
    # The same future: replay sampling, optimiser state and statistics all came back.
    for s, a, s1, r in stream[40:]:
        model.update(s, a, s1, r)
        loaded.update(s, a, s1, r)
    np.testing.assert_array_equal(loaded.theta, model.theta)
    p, q = model.predict([0.1, 0.2], [0.3]), loaded.predict([0.1, 0.2], [0.3])
    np.testing.assert_array_equal(p.next_state, q.next_state)


@pytest.mark.slow
def test_the_smoothed_twin_gives_a_gradient_where_the_sharp_model_has_none():
    """Binary reinforcement (section 4): 1 while s' < 1, 0 (failure) beyond. Far from the
    boundary the well-fitted logistic output is flat; the weight-decayed twin still points
    back."""
    config = ModelConfig(
        state_dim=1,
        action_dim=1,
        binary_reinforcement=True,
        hidden_sizes=(16,),
        learning_rate=1e-2,
        smoothing_weight_decay=0.1,
        batch_size=64,
        seed=0,
    )
    model = WorldModel(config)
    rng = np.random.default_rng(0)
    s = rng.uniform(-4, 4, (3000, 1))
    a = rng.uniform(-1, 1, (3000, 1))
    s1 = s + a
    model.update(s, a, s1, (s1 < 1.0).astype(float))

    state, plan = np.array([3.5]), np.zeros((1, 1))
    sharp = Planner(model, PlannerConfig(horizon=1, smoothed_gradients=False, jit=False))
    smooth = Planner(model, PlannerConfig(horizon=1, jit=False))
    assert model.predict(state, [0.0]).reinforcement[0] < 0.01  # correctly "failure"
    _, g_sharp = sharp.energy_and_gradient(state, plan)
    _, g_smooth = smooth.energy_and_gradient(state, plan)
    assert abs(g_sharp[0, 0]) < 1e-6
    assert g_smooth[0, 0] > 1e-2  # descent lowers the action, back toward s' < 1
