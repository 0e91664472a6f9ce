"""The drive towards unvisited states: RND's familiarity is high where the replay has been
and low where it has not, and it gives a cost-to-go whose reward is flat a slope towards
where the agent has not been."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import linear_model
from worldplan.models import Objective, Planner, PlannerConfig
from worldplan.models.errors import InvalidArgument
from worldplan.models.replay import ReplayBuffer
from worldplan.models.value import ValueConfig, ValueFunction

NORM = (np.zeros(2), np.ones(2))
VISITED = np.array([-1.0, 0.0])
UNVISITED = np.array([1.0, 0.0])


def _replay(count: int = 600, seed: int = 0) -> ReplayBuffer:
    """A flat reward (always 0) on random walks that start at VISITED: the replay is densest
    there and thins out around it."""
    replay = ReplayBuffer(
        count, {"states": 2, "actions": 1, "next_states": 2, "reinforcements": 1, "contexts": 0}
    )
    rng = np.random.default_rng(seed)
    s = VISITED.copy()
    for k in range(count):
        s1 = s + 0.06 * rng.normal(size=2)
        transition = {
            "states": s,
            "actions": np.zeros(1),
            "next_states": s1,
            "reinforcements": np.zeros(1),
            "contexts": np.zeros(0),
        }
        replay.append(transition, terminal=k % 50 == 49, absorbing=False)
        s = VISITED.copy() if k % 50 == 49 else s1
    return replay


def _stage():
    return Objective(reinforcement_target=1.0).stage_arrays(2, 1, 2)


def _trained(novelty_weight: float) -> ValueFunction:
    config = ValueConfig(discount=0.9, novelty_weight=novelty_weight, jit=False)
    value = ValueFunction(config, state_dim=2)
    value.train(_replay(), NORM, _stage(), steps=1500)
    return value


def _probe(value: ValueFunction, centre: np.ndarray) -> float:
    """Mean J over states around `centre`."""
    points = centre + 0.1 * np.random.default_rng(5).normal(size=(20, 2))
    return float(np.mean([value(p, NORM) for p in points]))


@pytest.mark.slow
def test_familiarity_is_high_on_the_replay_and_low_away_from_it():
    value = _trained(novelty_weight=0.5)
    novelty, kernel = value.novelty, value._novelty
    visited = VISITED[:, None] + 0.05 * np.random.default_rng(3).normal(size=(2, 320))
    unvisited = UNVISITED[:, None] + 0.15 * np.random.default_rng(4).normal(size=(2, 320))
    batch = visited[:, :64]
    near = novelty.familiarity(kernel, NORM, visited, batch, learn=False)
    far = novelty.familiarity(kernel, NORM, unvisited, batch, learn=False)
    assert np.all((near >= 0) & (near <= 1)) and np.all((far >= 0) & (far <= 1))
    assert np.median(near) > 0.2 and np.median(far) < 0.5 * np.median(near)


@pytest.mark.slow
def test_the_drive_enters_the_td_targets_at_its_weight():
    """On a flat reward, J with the drive exceeds J without it by about beta * the mean
    familiarity of the successors / (1 - gamma) where the probe is: the drive is a stage
    cost."""
    driven, plain = _trained(novelty_weight=0.5), _trained(novelty_weight=0.0)
    successors = VISITED[:, None] + 0.12 * np.random.default_rng(6).normal(size=(2, 320))
    familiar = driven.novelty.familiarity(
        driven._novelty, NORM, successors, successors[:, :64], learn=False
    )
    expected = 0.5 * float(np.mean(familiar)) / (1 - 0.9)
    assert _probe(driven, VISITED) - _probe(plain, VISITED) == pytest.approx(expected, rel=0.15)


@pytest.mark.slow
def test_on_a_flat_reward_the_plan_heads_for_unvisited_states():
    """Without the drive the flat reward leaves the plan about where it started (J's slope
    is noise); with it, the plan's predicted states leave the replay's dense centre."""
    model = linear_model(np.eye(2), np.array([[0.3], [0.0]]), np.zeros((1, 2)), np.zeros((1, 1)))
    config = PlannerConfig(horizon=4, iterations=20, jit=False)
    objective = Objective(reinforcement_target=1.0)
    driven = Planner(model, config, objective, value=_trained(novelty_weight=0.5))
    plain = Planner(model, config, objective, value=_trained(novelty_weight=0.0))
    start = VISITED.copy()
    still = abs(plain.plan(start).states[-1, 0] - VISITED[0])
    result = driven.plan(start)
    moved = abs(result.states[-1, 0] - VISITED[0])
    assert moved > 0.3 and moved > 3 * still
    assert result.energy < result.energies[0]


@pytest.mark.slow
def test_the_drive_saves_and_loads_with_j():
    value = _trained(novelty_weight=0.5)
    twin = value.copy()
    for name in ("psi", "chi"):
        assert np.array_equal(getattr(twin.novelty, name), getattr(value.novelty, name))
    assert twin.novelty.mean_error == value.novelty.mean_error
    assert twin(UNVISITED, NORM) == value(UNVISITED, NORM)


@pytest.mark.parametrize(
    ("field", "value"),
    [("novelty_weight", -1.0), ("novelty_weight", float("nan")), ("novelty_learning_rate", 1e9)],
)
def test_bad_novelty_settings_name_the_field(field, value):
    with pytest.raises(InvalidArgument, match=field):
        ValueConfig(**{field: value})
    assert issubclass(InvalidArgument, ValueError)
