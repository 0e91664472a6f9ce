"""How long a look-ahead pole balancing needs: the linear case of section 4's experiment.

dm-control's cartpole, linearised at upright by central differences of one control step
(0.01 s) of MuJoCo, controlled by a receding-horizon plan of N steps through the exact
linear model on a cost quadratic in cart position, lean and their velocities, without cross
terms: what a smoothed failure signal amounts to near the centre. The closed loop's
spectral radius per step tells whether any such cost can hold the cart on its rail at that
N (below 1) or lets it run off (above 1: the divergence grows by that factor every step).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

HORIZONS = (1, 4, 10, 25, 50, 100, 200)
LEAN_ONLY = "lean only"
"""The weighting without the cart: it cannot pull the cart back, at any horizon."""
WEIGHTINGS = {
    "cart 1, lean 1": (1.0, 1.0, 0.0, 0.0),
    "cart 1, lean 10": (1.0, 10.0, 0.0, 0.0),
    "cart 1, lean 100": (1.0, 100.0, 0.0, 0.0),
    "cart 0.1, lean 1": (0.1, 1.0, 0.0, 0.0),
    "cart 1, lean 10, velocities 1": (1.0, 10.0, 1.0, 1.0),
    "all 1": (1.0, 1.0, 1.0, 1.0),
    LEAN_ONLY: (0.0, 1.0, 0.0, 0.0),
}
"""Diagonal costs on (cart position, lean, cart velocity, lean rate)."""
CONTROL_WEIGHT = 1e-6
"""A vanishing force cost, which only keeps the Riccati recursion well posed."""


def linearise(physics: Any, substeps: int, h: float = 1e-5) -> tuple[NDArray, NDArray]:
    """(A, B) of x' = A x + B u over one control step of `substeps` physics steps, at
    upright; x = (cart position, lean, their velocities)."""

    def step(x: NDArray, u: float) -> NDArray:
        with physics.reset_context():
            physics.data.qpos[:] = x[:2]
            physics.data.qvel[:] = x[2:]
        physics.set_control([u])
        for _ in range(substeps):
            physics.step()
        return np.concatenate([physics.data.qpos, physics.data.qvel])

    zero = np.zeros(4)
    a = np.column_stack([(step(h * e, 0.0) - step(-h * e, 0.0)) / (2 * h) for e in np.eye(4)])
    b = ((step(zero, h) - step(zero, -h)) / (2 * h))[:, None]
    return a, b


def receding_gain(a: NDArray, b: NDArray, cost: NDArray, horizon: int) -> NDArray:
    """Feedback gain of the first action of an optimal `horizon`-step plan (Riccati)."""
    r = np.array([[CONTROL_WEIGHT]])
    p = cost.copy()
    for _ in range(horizon):
        gain = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = cost + a.T @ p @ (a - b @ gain)
    return gain


def analysis(env: Any) -> dict[str, Any]:
    """Closed-loop spectral radius per step, for every weighting and horizon, on the
    cartpole environment `env`."""
    substeps = round(env.control_timestep() / env.physics.timestep())
    a, b = linearise(env.physics, substeps)

    def spectral_radius(weights: tuple[float, ...], horizon: int) -> float:
        closed_loop = a - b @ receding_gain(a, b, np.diag(weights), horizon)
        return float(np.abs(np.linalg.eigvals(closed_loop)).max())

    radius = {
        name: {str(n): spectral_radius(w, n) for n in HORIZONS} for name, w in WEIGHTINGS.items()
    }
    separable = [row for name, row in radius.items() if name != LEAN_ONLY]
    stable = [n for n in HORIZONS if all(row[str(n)] < 1 for row in separable)]
    return {
        "control_step_s": float(env.control_timestep()),
        "spectral_radius": radius,
        "shortest_horizon_stable_for_all": stable[0] if stable else None,
    }


def summary(linear: dict[str, Any]) -> str:
    """What the linear case says of the paper's N = 4."""
    rows = [row for name, row in linear["spectral_radius"].items() if name != LEAN_ONLY]
    low, high = min(row["4"] for row in rows), max(row["4"] for row in rows)
    return (
        f"linear case: at N = 4 every cart-and-lean cost lets the cart run off (spectral "
        f"radius {low:.4f}-{high:.4f} per step); from N = "
        f"{linear['shortest_horizon_stable_for_all']} every one holds it"
    )
