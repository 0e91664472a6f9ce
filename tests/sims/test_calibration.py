"""J against the realized cost-to-go of an episode (`sims/calibration.py`)."""

from __future__ import annotations

import numpy as np
import pytest

from worldplan.sims.calibration import TAIL, calibration

GAMMA = 0.9


def test_after_a_terminal_step_the_last_stage_repeats_forever():
    energies = [1.0] * 5
    judged = calibration([10.0] * 5, energies, GAMMA, terminal=True)
    # every state's rest is the same absorbing cost: 1 + 0.9 + 0.81 + ... = 10
    assert judged == {"value": 10.0, "realized": pytest.approx(10.0), "steps": 5}


def test_the_realized_cost_to_go_is_the_discounted_sum_of_what_followed():
    energies = [0.0, 2.0, 0.0, 1.0]
    values = [5.0, 6.0, None, 7.0]  # no J yet for s_2
    judged = calibration(values, energies, GAMMA, terminal=True)
    tail = 1.0 / (1 - GAMMA)
    realized = [GAMMA * 2 + GAMMA**3 * tail, 2 + GAMMA**2 * tail, GAMMA * tail, tail]
    assert judged["steps"] == 3
    assert judged["value"] == pytest.approx(6.0)
    assert judged["realized"] == pytest.approx(np.mean([realized[0], realized[1], realized[3]]))


def test_a_time_limit_counts_only_the_steps_whose_unseen_rest_is_negligible():
    steps = 100
    cut = [t for t in range(steps) if GAMMA ** (steps - t) < TAIL]
    assert 0 < len(cut) < steps
    judged = calibration([1.0] * steps, [1.0] * steps, GAMMA, terminal=False)
    assert judged["steps"] == len(cut)
    # the counted steps' rest is close to the infinite sum 10, and never above it
    assert 10 * (1 - TAIL) <= judged["realized"] < 10


@pytest.mark.parametrize(
    ("values", "energies", "terminal"),
    [
        ([None] * 3, [1.0] * 3, True),  # J never closed the energy
        ([1.0] * 3, [1.0, None, 1.0], True),  # a stage's energy overflowed
        ([1.0] * 3, [], True),  # no stage
        ([1.0] * 3, [1.0] * 3, False),  # too short for its time limit to be negligible
    ],
)
def test_nothing_to_judge_is_none(values, energies, terminal):
    assert calibration(values, energies, GAMMA, terminal) is None
