"""An episode cut by a time limit ends like a terminal one, but its last state is not
absorbing: the cost-to-go bootstraps there."""

from __future__ import annotations

import numpy as np

from worldplan.models import ModelConfig, WorldModel


def test_truncated_transitions_end_the_episode_but_do_not_absorb():
    model = WorldModel(ModelConfig(state_dim=1, action_dim=1, jit=False))
    states = np.array([[0.0], [1.0], [2.0]])
    model.record(
        states,
        np.zeros((3, 1)),
        states + 1,
        np.zeros((3, 1)),
        terminals=[False, True, False],
        truncated=[False, False, True],
    )
    rows = model.replay.transitions(np.arange(3))
    np.testing.assert_array_equal(rows["terminals"].ravel(), [0.0, 1.0, 0.0])
    assert model.replay.episode_start[2] == 2  # the terminal ended the first episode
    assert model.replay.cursor == (-1, -1)  # and the truncation the second
