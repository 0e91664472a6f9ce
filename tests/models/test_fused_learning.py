"""Learning in fused kernels: several gradient steps of the world model, or TD steps of J,
with their optimiser steps and J's target copy, in one compiled call, equal to the same
steps taken one at a time as they were before (a loss and gradient from CasADi, the step
in numpy) on the same replay, bit for bit: weights, optimiser moments, target copy."""

from __future__ import annotations

import numpy as np
import pytest

from worldplan.models import ModelConfig, Objective, StateTerm, WorldModel
from worldplan.models.replay import columns
from worldplan.models.value import Backup, ValueConfig, ValueFunction

UPDATES = 1000


def _one_at_a_time(model: WorldModel, starts: np.ndarray) -> None:
    """The world model's gradient steps one by one: `training_loss`, then `Optimizer.step`."""
    arch = model.graph.arch
    for newest in starts:
        drawn = model.replay.random_starts(model.rng, arch.batch_size)
        drawn[0] = newest
        batch = model.replay.windows(drawn, arch.window)
        inputs = [
            columns(batch.states),
            columns(batch.actions),
            columns(batch.next_states),
            columns(batch.reinforcements),
            batch.contexts.T,
            batch.mask.reshape(1, -1),
        ]
        thetas = [model.theta] if model.twin_theta is None else [model.theta, model.twin_theta]
        decays = (0.0, model.config.smoothing_weight_decay)
        for theta, optimizer, decay in zip(thetas, model.optimizers, decays, strict=False):
            _, gradient = model.graph.training_loss(theta, model.norm_vector(), *inputs)
            gradient = np.asarray(gradient).ravel()
            if decay:
                gradient = gradient + decay * model.decay_mask * theta
            if not optimizer.step(theta, gradient):
                model.skipped += 1


def _transitions(rng: np.random.Generator, n: int, state_dim: int = 3):
    return (
        rng.normal(size=(n, state_dim)),
        rng.uniform(-1, 1, (n, 1)),
        rng.normal(size=(n, state_dim)),
        rng.uniform(0, 1, (n, 1)),
    )


def _numbers(state: dict) -> dict:
    return {k: v for k, v in state.items() if np.asarray(v).dtype.kind == "f"}


@pytest.mark.parametrize(
    "settings",
    [
        {},
        {"optimizer": "momentum"},
        {"smoothing_weight_decay": 1e-3, "binary_reinforcement": True},
        {"kind": "elman", "hidden_sizes": (8,), "window": 3, "batch_size": 8},
    ],
    ids=["adam", "momentum", "twin", "elman"],
)
def test_fused_model_steps_equal_the_steps_one_at_a_time(settings):
    config = ModelConfig(state_dim=3, action_dim=1, jit=False, **settings)
    fused, single = WorldModel(config), WorldModel(config)
    rng = np.random.default_rng(1)
    updates = UPDATES if not settings else 200  # the other learners, more briefly
    for _ in range(updates // config.updates_per_transition):
        batch = (*_transitions(rng, 1), rng.uniform(size=1) < 0.05)
        starts = fused.record(*batch)
        assert np.array_equal(starts, single.record(*batch))
        fused.train(starts)
        _one_at_a_time(single, starts)
    assert not np.array_equal(fused.theta, WorldModel(config).theta)  # it learned
    ours, theirs = _numbers(fused.state_dict()), _numbers(single.state_dict())
    assert ours.keys() == theirs.keys() and ("opt0.m" in ours or "opt0.velocity" in ours)
    for key in ours:
        assert np.array_equal(ours[key], theirs[key], equal_nan=True), key


def test_four_steps_in_one_call_learn_what_four_calls_of_one_step_learn():
    four = WorldModel(ModelConfig(state_dim=3, action_dim=1, jit=False))
    one = WorldModel(ModelConfig(state_dim=3, action_dim=1, updates_per_transition=1, jit=False))
    rng = np.random.default_rng(2)
    for _ in range(20):
        batch = _transitions(rng, 1)
        four.record(*batch)
        one.record(*batch)
        newest = np.repeat(four.replay.total - 1, 4)
        four.train(newest)
        one.train(newest)  # four calls of a one-step kernel
    np.testing.assert_array_equal(four.theta, one.theta)
    np.testing.assert_array_equal(four.optimizers[0].m, one.optimizers[0].m)


def _td_one_at_a_time(value: ValueFunction, replay, norm_s, stage, steps, backup=None) -> None:
    """J's TD steps one by one: `td_loss`, `Adam.step`, then the target copy's move."""
    config = value.config
    names = ("reinf_target", "g", "C", "targets", "w", "reinf_delta")
    actions = config.model_actions if backup is not None else 0
    loss = value.graph.td_loss(
        config.batch_size, 1, stage[2].shape[1], config.n_step, backup and backup.step, actions
    )
    for _ in range(steps):
        drawn = value.rng.integers(replay.oldest, replay.total, config.batch_size)
        rows, valid = replay.sequences(drawn, config.n_step)
        inputs = {
            "phi": value.phi,
            "phi_target": value.phi_target,
            "s_mean": norm_s[0],
            "s_std": norm_s[1],
            "S": rows["states"][:, 0, :].T,
            "S1": columns(rows["next_states"]),
            "R": columns(rows["reinforcements"]),
            "done": columns(rows["terminals"]),
            "valid": valid.reshape(1, -1),
            "explore": np.zeros((1, valid.size)),
            "gamma": config.discount,
            **dict(zip(names, stage, strict=True)),
        }
        if actions:
            fraction = value._actions_rng.random((1, actions * config.batch_size))
            inputs["A"] = backup.low[:, None] + fraction * (backup.high - backup.low)[:, None]
            inputs["theta"], inputs["norm"] = backup.theta, backup.norm
        out = loss(**inputs)
        td_loss, gradient = float(out["loss"]), np.asarray(out["grad"]).ravel()
        if not (np.isfinite(td_loss) and value.optimizer.step(value.phi, gradient)):
            value.skipped += 1
            continue
        value.phi_target += config.target_rate * (value.phi - value.phi_target)
        rms = float(np.sqrt(2 * td_loss)) / (1 - config.discount)
        value.td_error = rms if value.td_error is None else 0.95 * value.td_error + 0.05 * rms
        value.updates += 1


@pytest.mark.slow
@pytest.mark.parametrize(
    "settings",
    [{}, {"model_actions": 3, "n_step": 1}, {"heads": 2}],
    ids=["observed", "model-backups", "ensemble"],
)
def test_fused_td_steps_equal_the_steps_one_at_a_time(settings):
    model = WorldModel(ModelConfig(state_dim=3, action_dim=1, jit=False))
    rng = np.random.default_rng(3)
    model.record(*_transitions(rng, 400), rng.uniform(size=400) < 0.05)
    norm_s = tuple(model.graph.split_norm(model.norm_vector())[:2])
    stage = Objective(terms=(StateTerm((1.0, 0.0, 0.0), weight=0.1),)).stage_arrays(3, 1, 4)
    backup = None
    if "model_actions" in settings:
        backup = Backup(model.graph.step, model.theta, model.norm_vector(), -np.ones(1), np.ones(1))
    config = ValueConfig(jit=False, **settings)
    fused, single = ValueFunction(config, 3), ValueFunction(config, 3)
    steps = 200 if "model_actions" in settings else UPDATES
    for _ in range(steps // 4):
        fused.train(model.replay, norm_s, stage, 4, backup)
        _td_one_at_a_time(single, model.replay, norm_s, stage, 4, backup)
    assert fused.updates == single.updates == steps and fused.td_error == single.td_error
    for key, value in _numbers(fused.state_dict()).items():
        assert np.array_equal(value, single.state_dict()[key]), key
