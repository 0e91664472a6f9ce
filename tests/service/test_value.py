"""The cost-to-go through the agent and over HTTP: it learns, it says whether it is in the
energy, it is re-fitted to a swapped objective from the replay alone, and it travels with
the model's weights."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.models.lqr import GAMMA, A, B, riccati
from tests.service.conftest import SMALL
from worldplan.models import Objective, StateTerm, Transitions
from worldplan.models.agent import Agent
from worldplan.models.value import ValueFunction
from worldplan.service.schemas import AgentCreate

VALUE = {
    "enabled": True,
    "hidden_sizes": [4],
    "activation": "square",
    "nonnegative": False,
    "discount": GAMMA,
    "learning_rate": 3e-3,
    "target_rate": 0.05,
    "min_transitions": 0,
    "refit_steps": 6000,
}


def _lqr_batch(count: int, seed: int) -> Transitions:
    _, K = riccati()
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(count, 2))
    actions = -states @ K.T
    return Transitions(
        states=states,
        actions=actions,
        next_states=states @ A.T + actions @ B.T,
        reinforcements=actions,
        terminals=np.zeros(count, dtype=bool),
        truncated=np.ones(count, dtype=bool),  # independent draws: each its own episode
    )


def _objective(weight_second: float) -> Objective:
    terms = (StateTerm((1.0, 0.0), weight=1.0), StateTerm((0.0, 1.0), weight=weight_second))
    return Objective(reinforcement_target=0.0, reinforcement_weight=0.8, terms=terms)


@pytest.mark.slow
def test_a_swapped_objective_refits_the_value_from_the_replay_alone():
    body = {**SMALL, "action_low": -10.0, "action_high": 10.0, "value": VALUE}
    agent = Agent("a", AgentCreate(**body).to_core(jit=False))
    agent.set_objective(_objective(0.1))
    assert agent.wait_refit(60)
    agent.add_transitions(_lqr_batch(2000, seed=0))
    theta, replay_total = agent.model.theta.copy(), agent.model.replay.total

    with agent.lock:
        agent.set_objective(_objective(2.0))
        assert agent.value.status == "refitting"
        # the next request waits for the re-fit: J is back wherever the fit's speed
        assert agent.plan([0.5, 0.5], None).value_in_energy, "J comes back at the next request"
    assert agent.value.status == "ready" and agent.wait_refit(120)
    np.testing.assert_array_equal(agent.model.theta, theta)  # the world model untouched
    assert agent.model.replay.total == replay_total  # and no new interaction

    scratch = ValueFunction(agent.config.value, state_dim=2)
    scratch.train(agent.model.replay, agent._norm_s(), agent._stage_arrays(), 8000)
    held_out = np.random.default_rng(1).normal(size=(200, 2))
    refit = np.array([agent.value(s, agent._norm_s()) for s in held_out])
    fresh = np.array([scratch(s, agent._norm_s()) for s in held_out])
    assert np.median(np.abs(refit - fresh) / np.abs(fresh)) < 0.10


def test_the_value_learns_online_and_reports_itself(client):
    body = {**SMALL, "value": {"enabled": True, "hidden_sizes": [8], "min_transitions": 5}}
    agent_id = client.post("/v1/agents", json=body).json()["agent_id"]
    assert client.get(f"/v1/agents/{agent_id}").json()["statistics"]["value_state"] == "learning"
    rng = np.random.default_rng(0)
    replies = [client.post(f"/v1/agents/{agent_id}/step", json={"state": [0.0, 0.0]}).json()]
    for _ in range(10):
        state = rng.uniform(-1, 1, 2).tolist()
        reply = client.post(
            f"/v1/agents/{agent_id}/step", json={"state": state, "reinforcement": 0.5}
        )
        replies.append(reply.json())
    assert not replies[0]["value_in_energy"] and replies[-1]["value_in_energy"]
    # J at each state sent once it closes the energy (a softplus: above 0), and the energy
    # of each stage received, 1/2 (1 - 0.5)^2, none with the first state
    assert [r["value"] is None for r in replies] == [not r["value_in_energy"] for r in replies]
    assert replies[-1]["value"] > 0
    assert replies[0]["stage_energy"] is None
    assert {r["stage_energy"] for r in replies[1:]} == {0.125}
    statistics = client.get(f"/v1/agents/{agent_id}").json()["statistics"]
    assert statistics["value_state"] == "ready"
    assert statistics["value_td_error"] > 0
    exposition = client.get("/metrics").text
    assert f'worldplan_value_td_error{{agent_id="{agent_id}"}}' in exposition
    state = f'worldplan_value_state{{agent_id="{agent_id}",worldplan_value_state='
    assert f'{state}"ready"}} 1.0' in exposition
    assert f'{state}"learning"}} 0.0' in exposition

    weights = client.get(f"/v1/agents/{agent_id}/model").json()
    assert len(weights["value_phi"]) == len(weights["value_phi_target"]) > 0
    changed = {**weights, "value_phi": [0.0] * len(weights["value_phi"])}
    assert client.put(f"/v1/agents/{agent_id}/model", json=changed).status_code == 200
    assert client.get(f"/v1/agents/{agent_id}/model").json()["value_phi"] == changed["value_phi"]
    fresh = client.post("/v1/agents", json=body).json()["agent_id"]  # a copy, e.g. frozen
    assert client.get(f"/v1/agents/{fresh}").json()["statistics"]["value_state"] == "learning"
    client.put(f"/v1/agents/{fresh}/model", json={**weights, "value_updates": 2})
    assert client.get(f"/v1/agents/{fresh}").json()["statistics"]["value_state"] == "learning"
    client.put(f"/v1/agents/{fresh}/model", json={**weights, "value_updates": None})
    assert client.get(f"/v1/agents/{fresh}").json()["statistics"]["value_state"] == "ready"
    client.delete(f"/v1/agents/{fresh}")

    client.delete(f"/v1/agents/{agent_id}")
    assert agent_id not in client.get("/metrics").text


def test_a_step_reports_j_at_its_state_and_the_energy_of_the_stage_it_received():
    """J in energy units (the network's average stage cost over 1 - gamma), and the stage
    energy with the objective's state terms on the state received, as the TD targets
    count it."""
    value = {"enabled": True, "hidden_sizes": [8], "min_transitions": 5, "refit_steps": 200}
    body = {**SMALL, "value": value}
    agent = Agent("a", AgentCreate(**body).to_core(jit=False))
    agent.add_transitions(_lqr_batch(40, seed=3))
    term = StateTerm(coefficients=(1.0, -2.0), target=0.5, weight=3.0)
    agent.set_objective(Objective(reinforcement_target=0.9, terms=(term,)))
    assert agent.wait_refit(60)
    state = [0.3, -0.2]
    result = agent.step(state, None, False)
    assert result.value_in_energy
    (net,) = agent.value._value(np.array(state), agent.value.phi, *agent._norm_s())
    assert result.value == pytest.approx(float(net[0, 0]) / (1 - agent.value.config.discount))
    energy = agent.stage_energy(state, [0.4])
    assert energy == pytest.approx(0.5 * (0.9 - 0.4) ** 2 + 3.0 * (0.3 + 0.4 - 0.5) ** 2)
    with pytest.raises(ValueError, match="reinforcement"):
        agent.stage_energy(state, [0.4, 0.1])
    assert np.isfinite(agent.stage_energy([1e12, -1e12], [-1e12]))  # the largest allowed


def test_model_backups_reach_the_agents_td_steps_and_its_refit():
    phis = {}
    for actions in (0, 4):
        value = {"enabled": True, "hidden_sizes": [8], "min_transitions": 5}
        body = {**SMALL, "value": {**value, "model_actions": actions, "refit_steps": 50}}
        agent = Agent("a", AgentCreate(**body).to_core(jit=False))
        agent.add_transitions(_lqr_batch(40, seed=3))
        assert agent.value.status == "ready" and np.isfinite(agent.value.td_error)
        with agent.lock:
            agent.set_objective(_objective(2.0))  # the re-fit backs up through a snapshot
        assert agent.wait_refit(60) and agent.value.status == "ready"
        assert np.all(np.isfinite(agent.value.phi))
        phis[actions] = agent.value.phi.copy()
    assert not np.array_equal(phis[0], phis[4])


def test_the_experience_networks_proposals_lead_the_agents_backups():
    """With backup_actions = "experience", once the experience network is ready its
    proposal at each replay state is the first backup action: J learns other weights than
    with uniform draws alone, from the same steps."""
    phis = {}
    for actions in ("uniform", "experience"):
        value = {"hidden_sizes": [8], "min_transitions": 5, "model_actions": 1, "refit_steps": 50}
        body = {
            **SMALL,
            "experience": {"enabled": True, "min_samples": 4},
            "value": {**value, "backup_actions": actions},
        }
        agent = Agent("a", AgentCreate(**body).to_core(jit=False))
        state = np.zeros(SMALL["state_dim"])
        for k in range(12):
            with agent.lock:
                agent.step(list(state), [0.1 * k], False)
            state = 0.1 * np.arange(1, SMALL["state_dim"] + 1) * (k + 1)
        assert agent.experience.ready and agent.value.updates > 0
        with agent.lock:
            agent.set_objective(_objective(2.0))  # the re-fit backs up through a copy
        assert agent.wait_refit(60) and agent.value.status == "ready"
        assert np.all(np.isfinite(agent.value.phi))
        phis[actions] = agent.value.phi.copy()
    assert not np.array_equal(phis["uniform"], phis["experience"])


def test_the_agents_steps_train_the_experience_network_on_j_once_j_is_ready():
    """With `value_weight`, the proposals the steps train differ from imitation alone once
    J closes the energy, and not before."""
    trained = {}
    for weight in (0.0, 1.0):
        experience = {"enabled": True, "min_samples": 4, "value_weight": weight}
        value = {"enabled": True, "hidden_sizes": [8], "min_transitions": 40}
        body = {**SMALL, "experience": experience, "value": value}
        agent = Agent("a", AgentCreate(**body).to_core(jit=False))
        rng = np.random.default_rng(0)
        agent.step([0.0, 0.0], None, False)
        phis = []
        for _ in range(30):
            agent.step(rng.uniform(-1, 1, 2).tolist(), [0.5], False)
            phis.append((agent.value.ready, agent.experience.phi.copy()))
        trained[weight] = phis
    for (ready, alone), (_, with_j) in zip(trained[0.0], trained[1.0], strict=True):
        assert np.array_equal(alone, with_j) != ready
    assert trained[0.0][-1][0], "J became ready within the run"


@pytest.mark.parametrize(
    "settings",
    [{"value": {"enabled": False}}, {"model": {"kind": "elman"}}],
    ids=["no-value", "elman"],
)
def test_a_value_term_of_the_experience_network_needs_j_and_a_model_without_context(
    client, settings
):
    experience = {"enabled": True, "value_weight": 1.0}
    response = client.post("/v1/agents", json={**SMALL, **settings, "experience": experience})
    assert response.status_code == 422
    assert "experience.value_weight=1.0: needs the cost-to-go" in response.json()["detail"]
    assert client.get("/v1/agents").json()["agents"] == []


@pytest.mark.parametrize(
    "settings",
    [{"value": {"model_actions": 1}}, {"experience": {"enabled": True}, "value": {}}],
    ids=["no-experience", "no-backups"],
)
def test_policy_backups_need_the_experience_network_and_backups(client, settings):
    value = {**settings["value"], "backup_actions": "experience"}
    response = client.post("/v1/agents", json={**SMALL, **settings, "value": value})
    assert response.status_code == 422
    assert "value.backup_actions='experience'" in response.json()["detail"]
    assert client.get("/v1/agents").json()["agents"] == []


def test_the_novelty_drive_learns_online_and_survives_a_restart(tmp_path):
    """Over HTTP with the drive on: it trains with J, its weights and e_bar travel in
    GET/PUT .../model (refused for an agent without the drive, or given by halves), and they
    come back with a stored agent."""
    from fastapi.testclient import TestClient

    from worldplan.service.app import create_app
    from worldplan.service.settings import Settings

    body = {**SMALL, "value": {"enabled": True, "hidden_sizes": [8], "min_transitions": 5}}
    body["value"]["novelty_weight"] = 0.5
    settings = Settings(jit=False, data=str(tmp_path))
    rng = np.random.default_rng(0)
    with TestClient(create_app(settings)) as client:
        agent_id = client.post("/v1/agents", json=body).json()["agent_id"]
        for _ in range(12):
            state = rng.uniform(-1, 1, 2).tolist()
            reply = client.post(
                f"/v1/agents/{agent_id}/step", json={"state": state, "reinforcement": 0.0}
            )
            assert reply.status_code == 200, reply.text
        assert reply.json()["value_in_energy"]
        statistics = client.get(f"/v1/agents/{agent_id}").json()["statistics"]
        agent = client.app.state.agents.registry.get(agent_id)
        assert statistics["novelty_error"] == agent.value.novelty.mean_error
        gauge = f'worldplan_novelty_mean_error{{agent_id="{agent_id}"}} '
        exposition = client.get("/metrics").text
        assert float(exposition.split(gauge)[1].split()[0]) == statistics["novelty_error"]
        psi, mean_error = agent.value.novelty.psi.copy(), agent.value.novelty.mean_error
        assert mean_error is not None and np.isfinite(psi).all()
        weights = client.get(f"/v1/agents/{agent_id}/model").json()
        assert weights["novelty_psi"] == psi.tolist()
        assert weights["novelty_mean_error"] == mean_error
        copy = client.post("/v1/agents", json=body).json()["agent_id"]  # a frozen copy, say
        assert client.put(f"/v1/agents/{copy}/model", json=weights).status_code == 200
        copied = client.app.state.agents.registry.get(copy).value.novelty
        np.testing.assert_array_equal(copied.chi, agent.value.novelty.chi)
        assert copied.mean_error == mean_error
        plain = client.post("/v1/agents", json=SMALL).json()["agent_id"]
        own = client.get(f"/v1/agents/{plain}/model").json()
        refused = client.put(
            f"/v1/agents/{plain}/model", json={**own, "novelty_psi": weights["novelty_psi"]}
        )
        assert refused.status_code == 422 and "novelty_psi" in refused.json()["detail"]
        half = {**weights, "novelty_chi": None}
        refused = client.put(f"/v1/agents/{copy}/model", json=half)
        assert refused.status_code == 422 and "novelty_psi" in refused.json()["detail"]
    with TestClient(create_app(settings)) as client:
        agent = client.app.state.agents.registry.get(agent_id)
        np.testing.assert_array_equal(agent.value.novelty.psi, psi)
        assert agent.value.novelty.mean_error == mean_error


def test_a_swap_over_http_says_refitting_until_the_next_step_puts_the_value_back(client):
    body = {**SMALL, "value": {"enabled": True, "hidden_sizes": [8], "min_transitions": 1}}
    agent_id = client.post("/v1/agents", json=body).json()["agent_id"]
    client.post(f"/v1/agents/{agent_id}/step", json={"state": [0.0, 0.0]})
    client.post(f"/v1/agents/{agent_id}/step", json={"state": [0.1, 0.0], "reinforcement": 1.0})
    reply = client.put(f"/v1/agents/{agent_id}/objective", json={"reinforcement_target": 0.5})
    state = reply.json()["statistics"]["value_state"]
    assert state in ("refitting", "ready")
    swapped = f'worldplan_value_state{{agent_id="{agent_id}",worldplan_value_state="{state}"}} 1.0'
    assert swapped in client.get("/metrics").text
    client.post(f"/v1/agents/{agent_id}/step", json={"state": [0.2, 0.0], "reinforcement": 1.0})
    assert client.get(f"/v1/agents/{agent_id}").json()["statistics"]["value_state"] == "ready"


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ({"discount": 1.0}, r"value.discount=1.0: Input should be less than or equal to 0.9999"),
        ({"weight": -1.0}, r"value.weight=-1.0"),
        ({"hidden_sizes": [0]}, r"value.hidden_sizes.0=0"),
        ({"target_rate": 0.0}, r"value.target_rate=0.0"),
        ({"refit_steps": 10**7}, r"value.refit_steps=10000000"),
        ({"n_step": 0}, r"value.n_step=0"),
        ({"activation": "relu"}, r"value.activation='relu'"),
        ({"enabled": "yes"}, r"value.enabled='yes'"),
        ({"novelty_weight": -0.5}, r"value.novelty_weight=-0.5"),
        ({"novelty_learning_rate": 0.0}, r"value.novelty_learning_rate=0.0"),
        ({"initial_cost": -1}, r"value.initial_cost=-1"),
        ({"model_actions": 65}, r"value.model_actions=65"),
        ({"model_actions": 2.5}, r"value.model_actions=2.5"),
        ({"backup_margin": -0.01}, r"value.backup_margin=-0.01"),
        ({"backup_actions": "greedy"}, r"value.backup_actions='greedy'"),
    ],
    ids=[
        "discount-1",
        "negative-weight",
        "no-units",
        "target-rate-0",
        "refit-cap",
        "n-step-0",
        "relu",
        "str",
        "negative-drive",
        "drive-rate-0",
        "negative-start",
        "backups-cap",
        "backups-float",
        "negative-margin",
        "backup-actions",
    ],
)
def test_bad_value_settings_get_a_problem_naming_them(client, value, match):
    response = client.post("/v1/agents", json={**SMALL, "value": value})
    assert response.status_code == 422
    assert response.headers["content-type"].startswith("application/problem+json")
    assert __import__("re").search(match, response.json()["detail"]), response.json()["detail"]
    assert client.get("/v1/agents").json()["agents"] == []


def test_model_backups_need_a_model_without_context(client):
    body = {**SMALL, "model": {"kind": "elman"}, "value": {"model_actions": 4}}
    response = client.post("/v1/agents", json=body)
    assert response.status_code == 422
    assert "value.model_actions=4" in response.json()["detail"]
    assert "feed-forward" in response.json()["detail"]
    assert client.get("/v1/agents").json()["agents"] == []


def test_value_weights_for_an_agent_without_one_are_refused(client, agent_id):
    weights = client.get(f"/v1/agents/{agent_id}/model").json()
    response = client.put(f"/v1/agents/{agent_id}/model", json={**weights, "value_phi": [0.0]})
    assert response.status_code == 422
    assert "value_phi" in response.json()["detail"]


def test_the_paper_preset_is_the_papers_planner(client):
    info = client.post("/v1/agents", json={**SMALL, "preset": "paper"}).json()["config"]
    assert info["planner"]["step_rule"] == "fixed"
    assert (info["planner"]["horizon"], info["planner"]["iterations"]) == (4, 10)
    assert info["value"]["enabled"] is False
    own = client.post("/v1/agents", json={**SMALL, "preset": "paper", "planner": {"horizon": 6}})
    assert own.json()["config"]["planner"]["horizon"] == 6
    assert own.json()["config"]["planner"]["step_rule"] == "fixed"


def test_a_superseded_refit_stops_and_only_the_newest_lands():
    import threading

    body = {**SMALL, "action_low": -10.0, "action_high": 10.0}
    body["value"] = {**VALUE, "refit_steps": 100_000}  # minutes each, if none stopped
    agent = Agent("a", AgentCreate(**body).to_core(jit=False))
    agent.add_transitions(_lqr_batch(500, seed=0))
    for weight in (0.1, 0.5, 1.0, 2.0):
        with agent.lock:
            agent.set_objective(_objective(weight))
    newest = agent._refit.thread
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # superseded re-fits stop within REFIT_CHUNK steps
        running = [t for t in threading.enumerate() if t.name == "refit-a"]
        if running == [newest]:
            break
        time.sleep(0.05)
    assert running == [newest]
    agent.retire()  # and deleting the agent stops the newest one too
    newest.join(60)
    assert not newest.is_alive()


@pytest.mark.slow
def test_where_j_comes_back_after_a_swap_does_not_depend_on_how_fast_it_was_fitted():
    """One agent steps at once after the swap, its twin only once the fit has long ended:
    both put J back at that step, and go on alike, bit for bit."""
    body = {**SMALL, "action_low": -10.0, "action_high": 10.0, "value": VALUE}
    runs = []
    for wait in (False, True):
        agent = Agent("a", AgentCreate(**body).to_core(jit=False))
        agent.add_transitions(_lqr_batch(300, seed=0))
        with agent.lock:
            agent.set_objective(_objective(2.0))
            if wait:
                agent._refit.thread.join(120)
            states = np.random.default_rng(1).uniform(-1, 1, (5, 2))
            plans = [agent.step(s.tolist(), [0.5], False).actions.tolist() for s in states]
        assert agent.value.status == "ready"
        runs.append((plans, agent.value.phi.copy(), agent.model.theta.copy()))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    np.testing.assert_array_equal(runs[0][2], runs[1][2])
