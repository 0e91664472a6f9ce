"""Gymnasium environments behind dm_env's interface, run by the runner through the service."""

from __future__ import annotations

import json

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

from worldplan.cli.main import main
from worldplan.sims.gym_env import GymEnvironment
from worldplan.sims.runner import Args, run


class Corridor(gymnasium.Env):
    """Walk right along a line: a Dict observation, reward -|x - 3|, terminated at x >= 3,
    truncated after 6 steps."""

    observation_space = spaces.Dict(
        {"x": spaces.Box(-10, 10, (1,)), "steps": spaces.Box(0, 10, (2,))}
    )
    action_space = spaces.Box(-1.0, 1.0, (1,))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = float(self.np_random.uniform(0, 0.1)), 0
        return self._observation(), {}

    def step(self, action):
        self.x, self.t = self.x + float(action[0]), self.t + 1
        reward = -abs(self.x - 3.0)
        return self._observation(), reward, self.x >= 3.0, self.t >= 6, {}

    def _observation(self):
        return {"steps": np.array([self.t, 0.0]), "x": np.array([self.x])}


def test_terminated_and_truncated_map_to_discount_zero_and_one():
    env = GymEnvironment(Corridor(), seed=4)
    first = env.reset()
    assert first.first() and first.observation["observation"].shape == (3,)
    assert env.observation_spec()["observation"].shape == (3,)
    assert env.action_spec().minimum.tolist() == [-1.0]
    steps = [env.step([1.0]) for _ in range(3)]  # x reaches 3 at the third step
    assert [s.last() for s in steps] == [False, False, True] and steps[-1].discount == 0.0
    assert steps[0].reward == pytest.approx(-(3.0 - 1.0 - first.observation["observation"][2]))
    env.reset()
    for _ in range(5):
        assert not env.step([0.0]).last()
    timed_out = env.step([0.0])
    assert timed_out.last() and timed_out.discount == 1.0  # the time limit: truncated
    assert env.step([0.0]).first()  # stepping a finished episode starts the next, as dm_env


def test_the_first_reset_is_seeded():
    def first(seed):
        return GymEnvironment(Corridor(), seed=seed).reset().observation["observation"][2]

    assert first(5) == first(5) != first(6)


@pytest.mark.parametrize(
    "space, message",
    [(spaces.Discrete(2), "not a Box"), (spaces.Box(-np.inf, np.inf, (1,)), "unbounded")],
)
def test_actions_must_be_a_bounded_box(space, message):
    env = Corridor()
    env.action_space = space
    with pytest.raises(ValueError, match=f"action_space: .*{message}"):
        GymEnvironment(env)


def test_an_unknown_id_is_a_value_error():
    with pytest.raises(ValueError, match="gym:NoSuchEnv-v0: .*doesn't exist"):
        GymEnvironment.make("NoSuchEnv-v0")


@pytest.mark.slow
def test_the_runner_drives_pendulum_with_scaled_rewards(tmp_path, live_url):
    args = Args(
        "gym:Pendulum-v1",
        steps=60,
        seed=2,
        url=live_url,
        runs_dir=tmp_path,
        reward_range=(-16.3, 0.0),
    )
    results = run(args)
    saved = json.loads((tmp_path / "gym-Pendulum-v1" / "results.json").read_text())
    assert saved["environment_steps"] == 60 and saved["statistics"]["transitions"] == 60
    assert saved["agent_config"]["state_dim"] == 3
    assert saved["agent_config"]["action_low"] == [-2.0]
    assert -60 * 16.3 <= results["episodes"][0]["return"] < 0  # the environment's own reward
    assert saved["random_return"] < 0
    assert run(args)["episodes"][0]["return"] == results["episodes"][0]["return"]  # seeded


def test_reward_range_is_checked():
    with pytest.raises(ValueError, match=r"reward_range=\(1.0, 1.0\)"):
        Args("gym:Pendulum-v1", reward_range=(1.0, 1.0))
    with pytest.raises(ValueError, match="task='swingup'"):
        Args("gym:Pendulum-v1", "swingup")
    with pytest.raises(ValueError, match="task=None"):
        Args("cartpole")
    assert Args("gym:X-v0", reward_range=(-2.0, 0.0)).reinforcement([-1.0, -2.0]) == 0.25


def test_the_cli_gives_one_line_errors_for_gym_ids(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["run", "gym:NoSuchEnv-v0", "--steps", "5"])
    assert exit_.value.code == 2
    error = capsys.readouterr().err
    assert error.startswith("worldplan run: gym:NoSuchEnv-v0:") and "Traceback" not in error
    with pytest.raises(SystemExit):
        main(["run", "gym:Pendulum-v1", "--reward-range", "low,high"])
    assert "is not LOW,HIGH" in capsys.readouterr().err
