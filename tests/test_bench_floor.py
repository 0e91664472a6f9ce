"""The service benchmark's framework floor answers like a step route, without working."""

from __future__ import annotations

import importlib

from fastapi.testclient import TestClient


def test_floor_routes_parse_a_step_and_send_the_given_reply(monkeypatch):
    monkeypatch.setenv("WORLDPLAN_FLOOR_REPLY", '{"action": [0.25]}')
    from worldplan.bench import floor_app

    floor = importlib.reload(floor_app)
    with TestClient(floor.app) as client:
        for route in ("sync", "async"):
            reply = client.post(f"/v1/agents/{route}/step", json={"state": [0.1, 0.2]})
            assert reply.status_code == 200 and reply.json() == {"action": [0.25]}
            assert client.post(f"/v1/agents/{route}/step", json={"state": "x"}).status_code == 422
        assert client.get("/healthz").json() == {"status": "ok"}
        with client.websocket_connect("/v1/agents/echo/stream") as ws:
            ws.send_text('{"state": [0.1, 0.2]}')
            assert ws.receive_json() == {"action": [0.25]}


def test_the_floor_server_runs_under_the_services_uvicorn_options():
    import httpx

    from worldplan.bench.service import FloorServer

    with FloorServer(env={"WORLDPLAN_FLOOR_REPLY": '{"action": [0.5]}'}) as url:
        reply = httpx.post(f"{url}/v1/agents/sync/step", json={"state": [0.1]})
        assert reply.status_code == 200 and reply.json() == {"action": [0.5]}


def test_the_latency_rule_compares_each_route_with_its_floor_plus_its_own_work():
    from worldplan.bench.service import LATENCY_RULE, latency_rule

    names = {name for rule in LATENCY_RULE for name in rule}
    rows = [{"endpoint": name, "p50_us": 100.0} for name in names]
    rows = [{**row, "p50_us": 400.0} if row["endpoint"] == "/step" else row for row in rows]
    checks = {check["route"]: check for check in latency_rule(rows)}
    assert checks["/step"]["bound_us"] == 220.0 and not checks["/step"]["met"]
    assert checks["/plan"]["met"] and checks["ws step"]["met"]


def test_batching_compares_environment_steps_per_second_with_single_steps():
    from worldplan.bench.service import K, batching

    p50 = {
        "/step": 3000.0,
        "ws step": 2000.0,
        f"/steps, {K} environments": 12000.0,  # 750 per environment: 4x
        f"ws steps, {K} environments": 16000.0,  # 1000 per environment: 2x
        f"in-process steps, {K} environments, per environment": 1000.0,
    }
    checks = {
        c["route"]: c for c in batching([{"endpoint": k, "p50_us": v} for k, v in p50.items()])
    }
    http, ws = checks[f"/steps, {K} environments"], checks[f"ws steps, {K} environments"]
    assert http["speedup"] == 4.0 and http["met"] and http["ceiling"] == 3.0
    assert ws["speedup"] == 2.0 and not ws["met"] and ws["per_environment_us"] == 1000.0
