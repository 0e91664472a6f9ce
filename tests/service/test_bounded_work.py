"""Work a request can ask for is bounded: a compilation over its memory limit leaves the
agent on the interpreted graph with a warning, and the agent keeps answering."""

from __future__ import annotations

import shutil

import pytest
from fastapi.testclient import TestClient

from tests.service.conftest import SMALL
from worldplan.service.app import create_app
from worldplan.service.settings import Settings


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_a_failed_compilation_is_a_warning_and_the_agent_steps_on(monkeypatch, tmp_path):
    monkeypatch.setenv("WORLDPLAN_JIT", "1")
    monkeypatch.setenv("WORLDPLAN_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("WORLDPLAN_JIT_MEMORY_MB", "16")
    with TestClient(create_app(Settings(jit=True))) as client:
        body = {**SMALL, "planner": {"horizon": 3}}  # shapes no other test compiles
        agent = client.post("/v1/agents", json=body).json()["agent_id"]
        for k in range(200):
            reply = client.post(f"/v1/agents/{agent}/step", json={"state": [0.1 * k, 0.0]})
            assert reply.status_code == 200
            statistics = client.get(f"/v1/agents/{agent}").json()["statistics"]
            if not statistics["jit_pending"]:
                break
        assert not statistics["jit_pending"] and not statistics["compiled"]
        assert statistics["warnings"] and all(
            "failed" in warning and "interpreted" in warning for warning in statistics["warnings"]
        )
        assert (
            client.post(f"/v1/agents/{agent}/step", json={"state": [0.0, 0.0]}).status_code == 200
        )


@pytest.mark.slow
def test_the_graphs_of_a_shape_go_with_its_last_agent():
    import gc

    from worldplan.models.chain import model_chain

    with TestClient(create_app(Settings(jit=False))) as client:
        horizons = range(11, 21)  # shapes no other test plans with
        agents = [
            client.post("/v1/agents", json={**SMALL, "planner": {"horizon": h}}).json()
            for h in horizons
        ]
        alive = {chain.horizon for chain in model_chain.cache.values()}
        assert set(horizons) <= alive
        keep = agents[0]["agent_id"]
        for agent in agents[1:]:
            assert client.delete(f"/v1/agents/{agent['agent_id']}").status_code == 204
        gc.collect()
        alive = {chain.horizon for chain in model_chain.cache.values()}
        assert 11 in alive and not set(horizons[1:]) & alive
        assert client.post(f"/v1/agents/{keep}/step", json={"state": [0.0, 0.0]}).status_code == 200


def test_concurrent_creations_of_one_shape_share_one_set_of_graphs():
    from concurrent.futures import ThreadPoolExecutor

    from worldplan.models.agent import Agent
    from worldplan.service.schemas import AgentCreate

    config = AgentCreate(**{**SMALL, "planner": {"horizon": 23}}).to_core(jit=False)
    with ThreadPoolExecutor(4) as pool:
        agents = list(pool.map(lambda k: Agent(str(k), config), range(4)))
    assert len({id(agent.planner.chain) for agent in agents}) == 1
    assert len({id(agent.planner.solver.kernel.function) for agent in agents}) == 1


def test_a_batch_of_transitions_too_costly_to_learn_from_is_refused_with_the_size_that_fits():
    from worldplan.service.step_time import MAX_BATCH_SECONDS

    body = {**SMALL, "model": {"hidden_sizes": [256, 256], "updates_per_transition": 4}}
    body["planner"] = {"horizon": 2}
    with TestClient(create_app(Settings(jit=False))) as client:
        agent = client.post("/v1/agents", json=body).json()["agent_id"]
        row = {"state": [0.0, 0.0], "action": [0.0], "next_state": [0.1, 0.0], "reinforcement": 1}
        reply = client.post(f"/v1/agents/{agent}/transitions", json={"transitions": [row] * 5000})
        assert reply.status_code == 422
        detail = reply.json()["detail"]
        assert f"over the {MAX_BATCH_SECONDS:g} s cap: send at most" in detail
        fits = int(detail.rsplit("send at most ", 1)[1].split()[0])
        assert 1 <= fits < 5000
        assert client.get(f"/v1/agents/{agent}").json()["statistics"]["transitions"] == 0


def test_the_step_time_counts_the_experience_networks_start():
    """With `experience_start`, each plan also rolls the network's plan through the chain and
    takes the energies of two starts: the plan's part of the step time grows by those."""
    from worldplan.service.schemas import AgentCreate
    from worldplan.service.step_time import ROLLOUT_SECONDS, mlp_weights

    experience = {"enabled": True, "hidden_sizes": [16]}
    times = {}
    for start in (False, True):
        request = AgentCreate(**SMALL, experience=experience, planner={"experience_start": start})
        core = request.to_core(jit=False)
        times[start] = request.step_time(core.model.architecture, core.planner)
    model_weights, horizon = core.model.architecture.n_weights, core.planner.horizon
    network = mlp_weights([SMALL["state_dim"], 16, SMALL["action_dim"]])
    added = ROLLOUT_SECONDS * horizon * (2 * model_weights + model_weights + network)
    assert times[True].plan - times[False].plan == pytest.approx(added)
    assert times[True].model_training == times[False].model_training
