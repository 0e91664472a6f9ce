"""The learned cost-to-go: TD recovers the discounted Riccati value of a linear system, and
with that value a short plan on the exact model takes the infinite-horizon LQR action."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import linear_model
from tests.models.lqr import GAMMA, Q_TERMS, R_COST, A, B, q, riccati
from worldplan.models import Objective, Planner, PlannerConfig, StateTerm
from worldplan.models.replay import ReplayBuffer
from worldplan.models.value import Backup, ValueConfig, ValueFunction


def _objective() -> Objective:
    terms = tuple(StateTerm(c, target=0.0, weight=w) for c, w in Q_TERMS)
    return Objective(reinforcement_target=0.0, reinforcement_weight=2 * R_COST, terms=terms)


def _exact_model():
    """s' = A s + B a and r = a, exactly."""
    return linear_model(A, B, np.zeros((1, 2)), np.ones((1, 1)))


def _value(**overrides) -> ValueFunction:
    settings = {
        "hidden_sizes": (4,),
        "activation": "square",
        "nonnegative": False,  # the square units hold s' P s exactly, with no softplus
        "discount": GAMMA,
        "jit": False,
    }
    return ValueFunction(ValueConfig(**{**settings, **overrides}), state_dim=2)


def _set_quadratic(value: ValueFunction, P: np.ndarray) -> None:
    """net(s) = (1 - gamma) s^T P s through the square units: P = sum lambda v v^T."""
    network = value.graph.network
    (w1, b1), (w2, b2) = network.layers(np.arange(network.n_weights))
    phi = np.zeros(network.n_weights)
    eigenvalues, vectors = np.linalg.eigh(P)
    first = np.zeros((4, 2))
    first[:2] = np.sqrt(eigenvalues)[:, None] * vectors.T
    phi[np.array(w1).astype(int).ravel(order="F")] = first.ravel(order="F")
    phi[np.array(w2).astype(int).ravel(order="F")] = [1 - GAMMA] * 2 + [0.0, 0.0]
    value.phi[:] = phi


def _closed_loop_replay(K: np.ndarray, count: int, seed: int) -> ReplayBuffer:
    """Transitions of the LQR policy from states drawn across the plane."""
    replay = ReplayBuffer(
        count, {"states": 2, "actions": 1, "next_states": 2, "reinforcements": 1, "contexts": 0}
    )
    rng = np.random.default_rng(seed)
    for s in rng.normal(size=(count, 2)):
        a = -K @ s
        transition = {
            "states": s,
            "actions": a,
            "next_states": A @ s + B @ a,
            "reinforcements": a,
            "contexts": np.zeros(0),
        }
        replay.append(transition, terminal=True, absorbing=False)  # each its own episode
    return replay


NORM = (np.zeros(2), np.ones(2))


def test_td_recovers_the_discounted_riccati_value():
    P, K = riccati()
    value = _value(learning_rate=3e-3, target_rate=0.05)
    replay = _closed_loop_replay(K, 2000, seed=0)
    stage = _objective().stage_arrays(2, 1, 2)
    value.train(replay, NORM, stage, steps=6000)
    held_out = np.random.default_rng(1).normal(size=(200, 2))
    exact = np.einsum("ki,ij,kj->k", held_out, P, held_out)
    learned = np.array([value(s, NORM) for s in held_out])
    assert np.median(np.abs(learned - exact) / exact) < 0.05
    assert value.td_error is not None and value.td_error < 0.05 * np.mean(exact)


@pytest.mark.parametrize("horizon", [1, 3])
def test_with_the_exact_value_a_short_plan_takes_the_lqr_action(horizon):
    P, K = riccati()
    value = _value(min_transitions=0)
    _set_quadratic(value, P)
    state = np.array([0.7, -0.4])
    assert value(state, NORM) == pytest.approx(state @ P @ state, rel=1e-12)
    config = PlannerConfig(
        horizon=horizon,
        solver="ipopt",
        iterations=200,
        action_low=-10.0,
        action_high=10.0,
        jit=False,
    )
    planner = Planner(_exact_model(), config, _objective(), value=value)
    for state in (np.array([0.7, -0.4]), np.array([-1.5, 2.0])):
        result = planner.plan(state)
        np.testing.assert_allclose(result.actions[0], -K @ state, atol=1e-3)
        assert result.energy == pytest.approx(state @ P @ state, rel=1e-6)


def test_without_a_ready_value_the_energy_is_the_papers():
    P, _ = riccati()
    value = _value(min_transitions=10)
    _set_quadratic(value, P)
    config = PlannerConfig(horizon=2, jit=False)
    closed = Planner(_exact_model(), config, _objective(), value=value)
    paper = Planner(_exact_model(), config, _objective())
    state, plan = np.array([0.3, 0.2]), np.array([[0.1], [-0.2]])
    assert not closed.value_ready
    assert closed.energy_and_gradient(state, plan)[0] == paper.energy_and_gradient(state, plan)[0]
    value.updates = 10
    assert closed.value_ready
    assert closed.energy_and_gradient(state, plan)[0] > paper.energy_and_gradient(state, plan)[0]


@pytest.mark.parametrize(
    ("nonnegative", "cost"), [(True, 0.0), (True, 0.25), (False, -0.0), (False, 3.0)]
)
def test_the_initial_cost_is_js_value_at_every_state_before_td(nonnegative, cost):
    value = _value(activation="tanh", nonnegative=nonnegative, initial_cost=cost)
    states = np.random.default_rng(4).normal(scale=5.0, size=(20, 2))
    start = max(cost, 1e-3) if nonnegative else cost
    for state in states:
        assert value(state, NORM) * (1 - GAMMA) == pytest.approx(start, rel=1e-12)
    replay = _closed_loop_replay(riccati()[1], 64, seed=5)
    value.train(replay, NORM, _objective().stage_arrays(2, 1, 2), steps=50)
    assert len({round(value(state, NORM), 12) for state in states}) > 1  # it learns from there


@pytest.mark.parametrize("cost", [-0.1, float("nan"), 1e7, "0"])
def test_a_bad_initial_cost_is_refused_naming_it(cost):
    with pytest.raises(ValueError, match="initial_cost"):
        ValueConfig(initial_cost=cost)


def test_an_overflowing_cost_leaves_no_nan_in_the_value():
    value = _value(min_transitions=0)
    replay = _closed_loop_replay(riccati()[1], 64, seed=3)
    replay.data["reinforcements"][:5] = 1e200  # its stage energy overflows to inf
    before = value.phi.copy()
    value.train(replay, NORM, _objective().stage_arrays(2, 1, 2), steps=20)
    assert np.all(np.isfinite(value.phi)) and np.all(np.isfinite(value.phi_target))
    assert value.skipped == 20  # every batch of 64 drew one of the five
    np.testing.assert_array_equal(value.phi, before)


@pytest.mark.parametrize(
    ("loss", "cost"),
    [
        ("squared", lambda r: r**2),
        ("pseudo_huber", lambda r: 2 * (np.sqrt(0.3**2 + r**2) - 0.3)),
    ],
)
def test_the_n_step_target_stops_at_absorbing_states_and_bootstraps_at_cuts(loss, cost):
    # Stage costs cost(r) (target 0, weight 2); gamma 0.5; nu_target = 0.5 everywhere, nu = 0.
    value = ValueFunction(
        ValueConfig(
            hidden_sizes=(2,), nonnegative=False, discount=0.5, n_step=3, batch_size=4, jit=False
        ),
        state_dim=1,
    )
    value.phi[:] = 0.0
    value.phi_target[:] = 0.0
    value.phi_target[-1] = 0.5  # the output bias
    replay = ReplayBuffer(
        8, {"states": 1, "actions": 1, "next_states": 1, "reinforcements": 1, "contexts": 0}
    )

    def add(r: float, terminal: bool, absorbing: bool) -> None:
        replay.append(
            {
                "states": [0.0],
                "actions": [0.0],
                "next_states": [0.0],
                "reinforcements": [r],
                "contexts": np.zeros(0),
            },
            terminal,
            absorbing,
        )

    add(1.0, False, False)  # episode A: costs 1, 4, 9, the last absorbing
    add(2.0, False, False)
    add(3.0, True, True)
    add(1.0, False, False)  # episode B: costs 1, 1, cut by a time limit
    add(1.0, True, False)
    objective = Objective(
        reinforcement_target=0.0,
        reinforcement_weight=2.0,
        reinforcement_loss=loss,
        reinforcement_delta=0.3,
    )
    stage = objective.stage_arrays(1, 1, 0)
    errors = value.td_errors(replay, (np.zeros(1), np.ones(1)), stage, np.array([0, 1, 3, 4]))
    c1, c2, c3 = cost(1.0), cost(2.0), cost(3.0)
    expected = [
        0.5 * c1 + 0.5 * 0.5 * c2 + 0.25 * c3,  # A0: two stages, then absorbed: gamma^2 c
        0.5 * c2 + 0.5 * c3,  # A1: absorbed at its second transition
        0.5 * c1 + 0.5 * 0.5 * c1 + 0.25 * 0.5,  # B0: two stages, then bootstrap gamma^2 nu
        0.5 * c1 + 0.5 * 0.5,  # B1: cut at once: bootstrap gamma nu
    ]
    np.testing.assert_allclose(-errors, expected, rtol=1e-12)


def _backup(low: float = -3.0, high: float = 3.0) -> Backup:
    model = _exact_model()
    return Backup(
        model.graph.step, model.theta, model.norm_vector(), np.array([low]), np.array([high])
    )


def _stage_cost(s: np.ndarray, a: float) -> float:
    """R a^2 + s'^T Q s' of one step of the linear system."""
    s1 = A @ s + B[:, 0] * a
    return R_COST * a**2 + s1 @ q() @ s1


def test_the_backup_target_is_the_lowest_of_the_observed_and_each_drawn_actions():
    P, K = riccati()
    value = _value(model_actions=5, batch_size=8)
    _set_quadratic(value, P)
    value.phi_target[:] = value.phi
    value.phi[:] = 0.0  # net(s) = 0: the errors are minus the targets
    replay = _closed_loop_replay(np.zeros_like(K), 8, seed=6)  # a = 0: a poor behaviour
    stage, starts = _objective().stage_arrays(2, 1, 2), np.arange(8)
    draws = np.random.default_rng()
    draws.bit_generator.state = value._actions_rng.bit_generator.state
    errors = value.td_errors(replay, NORM, stage, starts, _backup())
    actions = -3.0 + 6.0 * draws.random((1, 5 * 8))
    observed = value.td_errors(replay, NORM, stage, starts)  # without the model
    nu = lambda s: (1 - GAMMA) * s @ P @ s  # noqa: E731
    for k in range(8):
        s = replay.data["states"][k]
        backed = [
            (1 - GAMMA) * _stage_cost(s, a) + GAMMA * nu(A @ s + B[:, 0] * a)
            for a in actions[0, 5 * k : 5 * (k + 1)]
        ]
        assert -errors[k] == pytest.approx(min(-observed[k], *backed), rel=1e-10)
    assert np.all(-errors <= -observed) and np.any(-errors < -observed - 1e-6)
    replay.data["terminals"][:] = True  # absorbing: the failure's cost, whatever the model says
    absorbed = value.td_errors(replay, NORM, stage, starts, _backup())
    np.testing.assert_array_equal(absorbed, value.td_errors(replay, NORM, stage, starts))


@pytest.mark.slow
def test_model_backups_learn_the_optimal_value_from_a_behaviour_that_does_nothing():
    P, K = riccati()
    replay = _closed_loop_replay(np.zeros_like(K), 2000, seed=0)  # every action 0
    stage = _objective().stage_arrays(2, 1, 2)
    held_out = np.random.default_rng(1).normal(size=(200, 2))
    exact = np.einsum("ki,ij,kj->k", held_out, P, held_out)
    errors = {}
    for actions in (0, 16):
        value = _value(learning_rate=3e-3, target_rate=0.05, model_actions=actions)
        value.train(replay, NORM, stage, steps=6000, backup=_backup())
        learned = np.array([value(s, NORM) for s in held_out])
        errors[actions] = np.mean(np.abs(learned - exact)) / np.mean(exact)
    assert errors[0] > 1.0  # the observed targets: the cost of doing nothing, not the optimum
    assert errors[16] < 0.15


def test_a_policys_proposal_leads_each_states_backup_actions():
    """backup_actions = "experience": the first of each state's K actions is the policy's
    (here the optimal gain's), the others the same draws as without it."""
    P, K = riccati()
    value = _value(model_actions=3, batch_size=8)
    _set_quadratic(value, P)
    value.phi_target[:] = value.phi
    value.phi[:] = 0.0
    replay = _closed_loop_replay(np.zeros_like(K), 8, seed=6)
    stage, starts = _objective().stage_arrays(2, 1, 2), np.arange(8)
    draws = np.random.default_rng()
    draws.bit_generator.state = value._actions_rng.bit_generator.state
    policy = lambda states: -K @ states  # noqa: E731
    uniform = _backup()
    led = Backup(uniform.step, uniform.theta, uniform.norm, uniform.low, uniform.high, policy)
    errors = value.td_errors(replay, NORM, stage, starts, led)
    actions = -3.0 + 6.0 * draws.random((1, 3 * 8))
    observed = value.td_errors(replay, NORM, stage, starts)
    nu = lambda s: (1 - GAMMA) * s @ P @ s  # noqa: E731
    for k in range(8):
        s = replay.data["states"][k]
        tried = [float(-K[0] @ s), *actions[0, 3 * k + 1 : 3 * (k + 1)]]
        backed = [(1 - GAMMA) * _stage_cost(s, a) + GAMMA * nu(A @ s + B[:, 0] * a) for a in tried]
        assert -errors[k] == pytest.approx(min(-observed[k], *backed), rel=1e-10)
    # the optimal action's backup is the optimal cost-to-go itself: no drawn action beats it
    optimal = [(1 - GAMMA) * s @ P @ s for s in replay.data["states"][:8]]
    np.testing.assert_allclose(-errors, np.minimum(-observed, optimal), rtol=1e-9)


def test_a_restored_value_draws_the_same_backup_actions():
    replay = _closed_loop_replay(np.zeros((1, 2)), 64, seed=2)
    stage = _objective().stage_arrays(2, 1, 2)
    first = _value(model_actions=4, activation="tanh", nonnegative=True)
    first.train(replay, NORM, stage, steps=5, backup=_backup())
    second = _value(model_actions=4, activation="tanh", nonnegative=True)
    second.load_state_dict(first.state_dict())
    for value in (first, second):
        value.train(replay, NORM, stage, steps=5, backup=_backup())
    np.testing.assert_array_equal(first.phi, second.phi)


def test_the_margin_raises_every_backup_before_the_comparison():
    P, K = riccati()
    stage, starts = _objective().stage_arrays(2, 1, 2), np.arange(8)
    replay = _closed_loop_replay(np.zeros_like(K), 8, seed=6)
    targets = {}
    for margin in (0.0, 0.05):
        value = _value(model_actions=5, batch_size=8, backup_margin=margin)
        _set_quadratic(value, P)
        value.phi_target[:] = value.phi
        value.phi[:] = 0.0
        observed = -value.td_errors(replay, NORM, stage, starts)
        targets[margin] = -value.td_errors(replay, NORM, stage, starts, _backup())
    np.testing.assert_allclose(targets[0.05], np.minimum(observed, targets[0.0] + 0.05))
    assert np.any(targets[0.05] < observed) and np.any(targets[0.05] > targets[0.0])


@pytest.mark.parametrize("margin", [-0.1, float("inf"), "0.1"])
def test_a_bad_backup_margin_is_refused_naming_it(margin):
    with pytest.raises(ValueError, match="backup_margin"):
        ValueConfig(backup_margin=margin)


def test_a_bad_backup_actions_is_refused_naming_it():
    with pytest.raises(ValueError, match="backup_actions"):
        ValueConfig(backup_actions="policy")


@pytest.mark.parametrize("actions", [-1, 65, 2.5, "8", True])
def test_a_bad_model_actions_is_refused_naming_it(actions):
    with pytest.raises(ValueError, match="model_actions"):
        ValueConfig(model_actions=actions)


def _n_step_replay() -> ReplayBuffer:
    """One episode of three transitions from state 0, reinforcements 1, 2, 3, cut by a time
    limit (not absorbing)."""
    replay = ReplayBuffer(
        8, {"states": 1, "actions": 1, "next_states": 1, "reinforcements": 1, "contexts": 0}
    )
    for k, r in enumerate((1.0, 2.0, 3.0)):
        transition = {"states": [0.0], "actions": [0.0], "next_states": [0.0]}
        replay.append({**transition, "reinforcements": [r], "contexts": np.zeros(0)}, k == 2, False)
    return replay


def _heads(biases: tuple[float, ...], targets: tuple[float, ...]) -> ValueFunction:
    """J of len(biases) heads whose every weight is 0 but the output biases."""
    value = ValueFunction(
        ValueConfig(
            hidden_sizes=(2,),
            nonnegative=False,
            discount=0.5,
            n_step=3,
            batch_size=1,
            heads=len(biases),
            jit=False,
        ),
        state_dim=1,
    )
    n = value.graph.network.n_weights
    value.phi[:], value.phi_target[:] = 0.0, 0.0
    for head, (bias, target) in enumerate(zip(biases, targets, strict=True)):
        value.phi[(head + 1) * n - 1], value.phi_target[(head + 1) * n - 1] = bias, target
    return value


def test_an_ensemble_plans_with_its_heads_mean_and_bootstraps_from_the_highest():
    value = _heads((0.2, 0.6), (0.5, 0.9))
    assert value(np.zeros(1), (np.zeros(1), np.ones(1))) == pytest.approx(0.4 / 0.5, rel=1e-12)
    objective = Objective(reinforcement_target=0.0, reinforcement_weight=2.0)  # cost r^2
    stage = objective.stage_arrays(1, 1, 0)
    replay = _n_step_replay()
    errors = value.td_errors(replay, (np.zeros(1), np.ones(1)), stage, np.array([0]))
    # three stages (costs 1, 4, 9), then the cut bootstraps gamma^3 from the higher target
    target = 0.5 * 1 + 0.5 * 0.5 * 4 + 0.25 * 0.5 * 9 + 0.125 * 0.9
    np.testing.assert_allclose(errors, [0.4 - target], rtol=1e-12)  # the mean head's error
    one = _heads((0.2,), (0.9,))
    (alone,) = one.td_errors(replay, (np.zeros(1), np.ones(1)), stage, np.array([0]))
    assert alone == pytest.approx(0.2 - target, rel=1e-12)


def test_the_ensemble_s_td_gradient_is_the_central_difference_of_its_loss():
    value = ValueFunction(
        ValueConfig(hidden_sizes=(3,), discount=0.9, n_step=2, batch_size=4, heads=2, jit=False),
        state_dim=2,
    )
    rng = np.random.default_rng(3)
    phi, phi_target = rng.normal(0, 0.5, value.phi.size), rng.normal(0, 0.5, value.phi.size)
    loss = value.graph.td_loss(4, 1, 0, 2)  # batch 4, one reinforcement, no terms, 2 steps
    inputs = {
        "phi_target": phi_target,
        "s_mean": np.zeros(2),
        "s_std": np.ones(2),
        "S": rng.normal(size=(2, 4)),
        "S1": rng.normal(size=(2, 8)),
        "R": rng.normal(size=(1, 8)),
        "done": np.zeros((1, 8)),
        "valid": np.ones((1, 8)),
        "explore": np.zeros((1, 8)),
        **dict(
            zip(
                ("reinf_target", "g", "C", "targets", "w", "reinf_delta"),
                Objective(reinforcement_target=0.5).stage_arrays(2, 1, 0),
                strict=True,
            )
        ),
        "gamma": 0.9,
    }

    def at(weights):
        out = loss(phi=weights, **inputs)
        return float(out["loss"]), np.ravel(out["grad"])

    _, gradient = at(phi)
    h = 1e-6
    central = [(at(phi + h * e)[0] - at(phi - h * e)[0]) / (2 * h) for e in np.eye(phi.size)]
    np.testing.assert_allclose(gradient, central, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("heads", [0, 9, 1.5])
def test_a_bad_number_of_heads_is_refused_naming_it(heads):
    with pytest.raises(ValueError, match=r"heads"):
        ValueConfig(heads=heads)
