"""The plan gradient of eq. (3): reverse mode, the forward recursion of eqs. (1), (2), (4),
and central finite differences agree."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import random_model
from worldplan.models import Objective, Planner, PlannerConfig, StateTerm
from worldplan.models.value import ValueConfig, ValueFunction

CASES = [
    ("mlp", {}),
    ("mlp", {"predict_delta": False, "activation": "logistic"}),
    ("mlp", {"binary_reinforcement": True, "activation": "softplus"}),
    ("elman", {}),
    ("elman", {"binary_reinforcement": True, "window": 3}),
    ("mlp", {"reinforcement_from_state": True, "binary_reinforcement": True}),
    ("elman", {"reinforcement_from_state": True}),
    ("elman", {"observe_change": True}),
    ("mlp", {"observe_change": True, "reinforcement_from_state": True}),
]
IDS = [
    "mlp-delta-tanh",
    "mlp-absolute-logistic",
    "mlp-binary-softplus",
    "elman",
    "elman-binary",
    "mlp-reinforcement-head",
    "elman-reinforcement-head",
    "elman-observed-change",
    "mlp-observed-change",
]


def _planner(kind: str, overrides: dict, horizon: int = 5) -> Planner:
    model = random_model(kind, seed=3, **overrides)
    objective = Objective(
        reinforcement_target=(1.0, 0.5),
        reinforcement_weight=(1.0, 2.0),
        stage_weight_base=1.3,
        terms=(StateTerm((1.0, -1.0, 0.5), target=0.2, weight=0.7, stage_weight_base=1.1),),
    )
    config = PlannerConfig(horizon=horizon, action_low=-5.0, action_high=5.0, jit=False)
    return Planner(model, config, objective)


def _central_differences(planner: Planner, state, plan, context, h: float = 1e-6) -> np.ndarray:
    grad = np.zeros_like(plan)
    for index in np.ndindex(plan.shape):
        up, down = plan.copy(), plan.copy()
        up[index] += h
        down[index] -= h
        e_up, _ = planner.energy_and_gradient(state, up, context=context)
        e_down, _ = planner.energy_and_gradient(state, down, context=context)
        grad[index] = (e_up - e_down) / (2 * h)
    return grad


@pytest.mark.parametrize(("kind", "overrides"), CASES, ids=IDS)
def test_reverse_forward_and_finite_differences_agree(kind, overrides):
    _assert_modes_agree(_planner(kind, overrides), seed=7)


def _assert_modes_agree(planner: Planner, seed: int) -> tuple[np.ndarray, ...]:
    """Reverse = forward = central differences at a random state, context and plan;
    returns (state, context, plan, reverse gradient)."""
    rng = np.random.default_rng(seed)
    state = rng.normal(size=3)
    context = rng.normal(size=planner.model.graph.arch.context_dim)
    plan = rng.normal(size=(5, 2))

    e_rev, g_rev = planner.energy_and_gradient(state, plan, mode="reverse", context=context)
    e_fwd, g_fwd = planner.energy_and_gradient(state, plan, mode="forward", context=context)
    fd = _central_differences(planner, state, plan, context)

    scale = np.abs(g_rev).max()
    assert g_rev.shape == plan.shape
    assert e_rev == pytest.approx(e_fwd, rel=1e-12)
    assert np.abs(g_rev - g_fwd).max() <= 1e-8 * scale
    assert np.abs(g_rev - fd).max() <= 1e-5 * scale
    return state, context, plan, g_rev


def test_context_changes_the_gradient_of_an_elman_model():
    planner = _planner("elman", {})
    state, plan = np.ones(3), np.zeros((5, 2))
    _, without = planner.energy_and_gradient(state, plan)
    _, with_context = planner.energy_and_gradient(
        state, plan, context=np.full(planner.model.graph.arch.context_dim, 0.5)
    )
    assert not np.allclose(without, with_context)


def test_gradient_vanishes_for_actions_outside_the_active_stages():
    planner = _planner("mlp", {})
    state, plan = np.ones(3), np.zeros((5, 2))
    inputs = planner._arrays_for(2, closed=False).values()
    energy, grad = planner.chain.gradient("forward")(
        state, np.zeros(0), plan.T, planner.gradient_theta, planner.model.norm_vector(), *inputs
    )
    grad = np.array(grad)
    assert np.all(grad[:, 2:] == 0.0)
    assert np.any(grad[:, :2] != 0.0)


@pytest.mark.parametrize(
    ("kind", "overrides"),
    [("mlp", {}), ("elman", {"observe_change": True})],
    ids=["mlp", "elman-observed-change"],
)
def test_the_pseudo_huber_loss_agrees_in_every_mode_and_is_what_it_says(kind, overrides):
    """Reverse = forward = central differences with the pseudo-Huber reinforcement loss,
    and its energy is g (sqrt(delta^2 + e^2) - delta) summed over the predictions."""
    paper = _planner(kind, overrides)
    objective = Objective(
        reinforcement_target=paper.objective.reinforcement_target,
        reinforcement_weight=paper.objective.reinforcement_weight,
        stage_weight_base=paper.objective.stage_weight_base,
        reinforcement_loss="pseudo_huber",
        reinforcement_delta=0.2,
    )
    planner = Planner(paper.model, paper.config, objective)
    state, context, plan, g_rev = _assert_modes_agree(planner, seed=8)
    _, g_paper = paper.energy_and_gradient(state, plan, context=context)
    assert not np.allclose(g_rev, g_paper)
    _, R, _ = planner.chain.rollout(
        state, context, plan.T, planner.gradient_theta, planner.model.norm_vector()
    )
    e = np.array([[1.0], [0.5]]) - np.array(R)
    g = np.outer([1.0, 2.0], 1.3 ** np.arange(1, 6))
    expected = np.sum(g * (np.sqrt(0.04 + e**2) - 0.2))
    assert planner.energy_and_gradient(state, plan, context=context)[0] == pytest.approx(
        expected, rel=1e-12
    )


@pytest.mark.parametrize(
    ("kind", "overrides"),
    [("mlp", {}), ("elman", {"observe_change": True})],
    ids=["mlp", "elman-observed-change"],
)
def test_the_cost_to_go_term_agrees_in_every_mode(kind, overrides):
    value = ValueFunction(
        ValueConfig(hidden_sizes=(6, 4), discount=0.95, weight=2.0, min_transitions=0, jit=False),
        state_dim=3,
    )
    value.phi[:] = np.random.default_rng(5).normal(0.0, 0.7, value.phi.size)
    paper = _planner(kind, overrides)
    planner = Planner(paper.model, paper.config, paper.objective, value=value)
    state, context, plan, g_rev = _assert_modes_agree(planner, seed=8)
    _, g_paper = paper.energy_and_gradient(state, plan, context=context)
    assert not np.allclose(g_rev, g_paper), "the terminal term must reach the plan"


@pytest.mark.parametrize(
    ("kind", "overrides"),
    [("mlp", {}), ("elman", {"observe_change": True})],
    ids=["mlp", "elman-observed-change"],
)
def test_the_novelty_drive_agrees_in_every_mode(kind, overrides):
    """familiarity(s_tau) of every stage through RND's two networks: reverse = forward =
    central differences, and it moves the gradient."""
    config = ValueConfig(discount=0.95, novelty_weight=3.0, min_transitions=0, jit=False)
    value = ValueFunction(config, state_dim=3)
    value.novelty.mean_error = 0.05  # as if trained: the drive is on
    paper = _planner(kind, overrides)
    planner = Planner(paper.model, paper.config, paper.objective, value=value)
    state, context, plan, g_rev = _assert_modes_agree(planner, seed=8)
    plain = Planner(paper.model, paper.config, paper.objective, value=value)
    value.novelty.mean_error = None  # off: the weights are 0
    _, g_plain = plain.energy_and_gradient(state, plan, context=context)
    assert not np.allclose(g_rev, g_plain), "the drive must reach the plan"


@pytest.mark.parametrize(("kind", "overrides"), [CASES[0], CASES[7]], ids=[IDS[0], IDS[7]])
def test_a_chain_too_large_to_expand_gives_the_same_energy_and_gradients(
    kind, overrides, monkeypatch
):
    """Past EXPAND_LIMIT the chain is a loop of MX calls instead of an expanded mapaccum:
    the same numbers, and still reverse = forward = central differences."""
    from worldplan.models import chain

    expanded = _planner(kind, overrides)
    state, context, plan, g_expanded = _assert_modes_agree(expanded, seed=9)
    monkeypatch.setattr(chain, "EXPAND_LIMIT", 0)
    chain.model_chain.cache_clear()
    try:
        looped = Planner(expanded.model, expanded.config, expanded.objective)
        assert not looped.chain.rollout.is_a("SXFunction")
        _, _, _, g_looped = _assert_modes_agree(looped, seed=9)
        e_expanded, _ = expanded.energy_and_gradient(state, plan, context=context)
        e_looped, _ = looped.energy_and_gradient(state, plan, context=context)
    finally:
        chain.model_chain.cache_clear()
    assert e_looped == pytest.approx(e_expanded, rel=1e-12)
    assert np.abs(g_looped - g_expanded).max() <= 1e-10 * np.abs(g_expanded).max()
