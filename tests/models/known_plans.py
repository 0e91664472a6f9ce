"""A planning problem whose optimal plan is known in closed form: the energy of a linear
model is a sum of squared affine residuals of the plan."""

from __future__ import annotations

import numpy as np

from worldplan.models import Objective, StateTerm, WorldModel

HORIZON = 4
# Reinforcement is the next position; target 1 and a velocity penalty make the energy a
# strictly convex quadratic in the plan.
OBJECTIVE = Objective(
    reinforcement_target=1.0, terms=(StateTerm((0.0, 1.0), target=0.0, weight=0.5),)
)


def least_squares_plan(model: WorldModel, state: np.ndarray) -> tuple[np.ndarray, float]:
    """The optimal plan in closed form: the energy is a sum of squared affine residuals."""
    graph = model.graph
    ns = graph.arch.state_dim

    def residuals(plan: np.ndarray) -> np.ndarray:
        s, out = state, []
        for a in plan:
            s_next, r, _ = (
                np.array(v).ravel() for v in graph.step(s, a, [], model.theta, model.norm_vector())
            )
            out += [np.sqrt(0.5) * (1.0 - r[0]), np.sqrt(0.5) * s_next[1]]
            s = s_next
        return np.array(out)

    base = residuals(np.zeros((HORIZON, 1)))
    jacobian = np.column_stack(
        [residuals(np.eye(HORIZON)[k][:, None]) - base for k in range(HORIZON)]
    )
    plan, *_ = np.linalg.lstsq(jacobian, -base, rcond=None)
    assert ns == 2
    return plan[:, None], float(np.sum((base + jacobian @ plan) ** 2))
