"""How well J foresaw what an episode cost: the cost-to-go the agent reported at each state
beside the discounted sum of the stage energies that followed it.

A learned J that underestimates the cost of the states where the agent fails plans towards
them; this is the measurement that shows it (`value` well below `realized` in the episodes
that failed).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

TAIL = 0.01
"""Of an episode cut short by its time limit, the steps counted are those whose unseen rest
weighs less than this in the discounted sum (gamma^(T - t) < TAIL)."""


def calibration(
    values: Sequence[float | None],
    energies: Sequence[float | None],
    discount: float,
    terminal: bool,
) -> dict[str, float | int] | None:
    """J against the realized cost-to-go over one episode of T steps.

    `values[t]` is J(s_t) as the step that sent s_t answered (None before J closed the
    energy), `energies[t]` the stage energy received with s_(t+1), both in energy units.
    The realized cost-to-go from s_t is sum_k gamma^k energies[t + k]; after a `terminal`
    step the last stage's energy repeats forever (an absorbing state, as J's targets count
    it), and after a time limit the sum stops where the episode did, so only steps whose
    unseen rest weighs less than `TAIL` count. Returns the mean J and the mean realized
    cost-to-go over the steps counted and their number, or None if no step counts.
    """
    steps = len(energies)
    if steps == 0 or any(e is None for e in energies):
        return None
    realized = np.empty(steps)
    tail = energies[-1] / (1 - discount) if terminal else energies[-1]
    realized[-1] = tail
    for t in range(steps - 2, -1, -1):
        realized[t] = energies[t] + discount * realized[t + 1]
    counted = [
        t
        for t in range(steps)
        if t < len(values)
        and values[t] is not None
        and (terminal or discount ** (steps - t) < TAIL)
    ]
    if not counted:
        return None
    return {
        "value": float(np.mean([values[t] for t in counted])),
        "realized": float(np.mean(realized[counted])),
        "steps": len(counted),
    }
