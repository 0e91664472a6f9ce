"""The linear case of pole balancing: the linearisation is MuJoCo's step, and the horizon
at which a receding-horizon plan holds the cart."""

from __future__ import annotations

import numpy as np

from worldplan.experiments.pole_balancing import environment
from worldplan.experiments.pole_horizon import LEAN_ONLY, analysis, linearise, summary


def test_the_linearisation_predicts_a_small_step_of_the_physics():
    physics = environment(0).physics
    a, b = linearise(physics, substeps=1)
    x, u = np.array([0.01, -0.004, 0.02, 0.01]), 0.05
    with physics.reset_context():
        physics.data.qpos[:] = x[:2]
        physics.data.qvel[:] = x[2:]
    physics.set_control([u])
    physics.step()
    stepped = np.concatenate([physics.data.qpos, physics.data.qvel])
    linear = a @ x + b[:, 0] * u
    assert np.abs(stepped - linear).max() < 1e-3 * np.abs(stepped - x).max()


def test_a_short_look_ahead_lets_the_cart_run_off_and_a_long_one_holds_it():
    linear = analysis(environment(0))
    assert linear["control_step_s"] == 0.01
    for name, radius in linear["spectral_radius"].items():
        if name == LEAN_ONLY:  # without the cart in the cost nothing pulls it back
            assert all(abs(r - 1.0) < 1e-6 for r in radius.values())
        else:
            assert radius["4"] > 1.0 and radius["200"] < 1.0
    assert linear["shortest_horizon_stable_for_all"] == 100
    assert summary(linear).startswith("linear case: at N = 4 every cart-and-lean cost")
