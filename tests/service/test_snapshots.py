"""Whole-agent snapshot files: exported by one server process, imported by another, the agent
takes the same next 100 actions; a bad file is refused whole, naming what is wrong."""

from __future__ import annotations

import io

import httpx
import numpy as np
import pytest

from tests.service.cartpole_runs import Run, body, step
from worldplan.cli.main import main
from worldplan.client import LocalServer, PlannerClient, PlannerError
from worldplan.service.snapshots import MEDIA_TYPE


@pytest.mark.slow
def test_a_snapshot_carries_the_agent_across_processes(tmp_path, live_url):
    first, second = Run(), Run()
    with PlannerClient(live_url) as source:
        agent = source.create_agent(**body(first.env))["agent_id"]
        for _ in range(300):  # both simulators move alike, on the source agent's actions
            state, reward, last = first.request()
            action = source.step(agent, state, reward, truncated=last).action
            first.apply(action)
            second.apply(action)
        snapshot = source.export_agent(agent)
        with LocalServer() as other_url, PlannerClient(other_url) as other:
            created = other.import_agent(snapshot)
            copy = created["agent_id"]
            assert created["statistics"]["steps"] == 300
            assert created["config"] == source.get_agent(agent)["config"]
            for _ in range(100):
                assert step(other, copy, second) == step(source, agent, first)
            assert other.get_model(copy) == source.get_model(agent)


def _refused(url: str, data: bytes) -> dict:
    with PlannerClient(url) as client:
        before = len(client.list_agents())
        with pytest.raises(PlannerError) as refused:
            client.import_agent(data)
        assert len(client.list_agents()) == before  # nothing was made
    assert refused.value.status == 422
    return refused.value.problem


def _edited(snapshot: bytes, **changes) -> bytes:
    with np.load(io.BytesIO(snapshot), allow_pickle=False) as archive:
        arrays = {name: archive[name] for name in archive.files}
    arrays.update(changes)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


@pytest.fixture(scope="module")
def snapshot(live_url) -> bytes:
    run = Run()
    with PlannerClient(live_url) as client:
        agent = client.create_agent(**body(run.env))["agent_id"]
        for _ in range(20):
            step(client, agent, run)
        return client.export_agent(agent)


def test_garbage_is_not_a_snapshot(live_url):
    assert "snapshot=" in _refused(live_url, b"PK\x03\x04 not really")["detail"]


def test_a_nan_weight_is_refused_by_name(live_url, snapshot):
    with np.load(io.BytesIO(snapshot)) as archive:
        theta = archive["agent.model.theta"].copy()
    theta[3] = np.nan
    problem = _refused(live_url, _edited(snapshot, **{"agent.model.theta": theta}))
    assert problem["detail"].startswith("snapshot.model.theta='a value': must be finite")


def test_a_wrong_shape_is_refused_by_name(live_url, snapshot):
    problem = _refused(live_url, _edited(snapshot, **{"agent.model.theta": np.zeros(3)}))
    assert "snapshot.model.theta" in problem["detail"] and "shape" in problem["detail"]


def test_settings_that_do_not_validate_are_a_422(live_url, snapshot):
    problem = _refused(live_url, _edited(snapshot, request=np.array('{"state_dim": 0}')))
    assert "snapshot.state_dim" in problem["detail"]


def test_another_format_is_refused(live_url, snapshot):
    problem = _refused(live_url, _edited(snapshot, schema=np.array(7)))
    assert "schema 7" in problem["detail"]


def test_a_snapshot_over_its_cap_is_a_413():
    with LocalServer(env={"WORLDPLAN_MAX_SNAPSHOT_BYTES": "4096"}) as url:
        reply = httpx.post(
            f"{url}/v1/agents", content=b"x" * 5000, headers={"content-type": MEDIA_TYPE}
        )
    assert reply.status_code == 413 and "exceeds 4096 bytes" in reply.json()["detail"]


def test_the_cli_exports_and_imports(tmp_path, live_url, capsys):
    with PlannerClient(live_url) as client:
        agent = client.create_agent(state_dim=2, action_dim=1)["agent_id"]
        client.step(agent, [0.1, 0.2])
    path = tmp_path / "agent.npz"
    main(["agent", "export", agent, "--url", live_url, "--output", str(path)])
    assert f"wrote {path}" in capsys.readouterr().out
    main(["agent", "import", str(path), "--url", live_url])
    imported = capsys.readouterr().out.split("imported as agent ")[1].split()[0]
    with PlannerClient(live_url) as client:
        assert client.get_agent(imported)["statistics"]["steps"] == 1
