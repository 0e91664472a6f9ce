"""Who may do what, against real servers on loopback: bearer tokens on every route and the
WebSocket (walked from the OpenAPI spec, so that a route added later is covered), one
tenant's agents hidden from another (404, as for none at all) and shown to `admin`, after a
restart and for imported snapshots; TLS with a certificate the test makes; no token in a
log, a problem or a metric; and `worldplan serve` refusing to open what it cannot guard."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from websockets.exceptions import ConnectionClosed

from worldplan.client import LocalServer, PlannerClient, PlannerError
from worldplan.service.auth import Tokens, load_tokens

ROOT = Path(__file__).parents[2]
SPEC = json.loads((ROOT / "openapi" / "openapi.json").read_text())
TOKENS = {
    "alice": "alice-token-0123456789abcdef",
    "bob": "bob-token-0123456789abcdef",
    "admin": "admin-token-0123456789abcdef",
}
WRONG = "wrong-token-0123456789abcdef"
OPERATIONS = [
    (method, path)
    for path, item in SPEC["paths"].items()
    for method in item
    if path.startswith("/v1/")
]


@pytest.fixture(scope="module")
def tokens_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("auth") / "tokens"
    lines = [f"{tenant} {token}  # a comment" for tenant, token in TOKENS.items()]
    path.write_text("# tenants and their tokens\n\n" + "\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def guarded(tokens_file, tmp_path_factory):
    """A durable server that checks tokens, with its output kept to grep for tokens."""
    log = tmp_path_factory.mktemp("auth-log") / "server.log"
    data = tmp_path_factory.mktemp("auth-data")
    env = {
        "WORLDPLAN_TOKENS": str(tokens_file),
        "WORLDPLAN_DATA": str(data),
        "WORLDPLAN_JIT": "0",
        "WORLDPLAN_LOG_LEVEL": "info",  # uvicorn logs every request: none may show a token
    }
    server = LocalServer(env=env, output=log)
    with server as url:
        yield url, server, log, data


def client(url: str, tenant: str | None, token: str | None = None, **kwargs) -> PlannerClient:
    """A client with `tenant`'s token (`token` instead, if given; none for None)."""
    token = token if token is not None else (TOKENS[tenant] if tenant else "")
    return PlannerClient(url, token=token, **kwargs)


def _concrete(path: str, agent_id: str) -> str:
    return re.sub(r"\{[^}]+\}", agent_id, path)


def test_every_route_refuses_a_missing_or_wrong_token_and_hides_other_tenants_agents(guarded):
    url, *_ = guarded
    with client(url, "alice") as alice:
        agent = alice.create_agent(state_dim=2, action_dim=1)["agent_id"]
        for method, path in OPERATIONS:
            target = url + _concrete(path, agent)
            for headers in ({}, {"authorization": f"Bearer {WRONG}"}, {"authorization": "Basic x"}):
                refused = httpx.request(method, target, headers=headers, json={})
                assert refused.status_code == 401, (method, path, headers)
                assert refused.headers["www-authenticate"] == 'Bearer realm="worldplan"'
                problem = refused.json()
                assert problem["status"] == 401 and problem["instance"] == _concrete(path, agent)
                assert refused.headers["content-type"] == "application/problem+json"
            if "{agent_id}" in path:  # bob hears what he would of an agent that is not there
                bob = {"authorization": f"Bearer {TOKENS['bob']}"}
                hidden = httpx.request(method, target, headers=bob, json={})
                assert hidden.status_code == 404, (method, path)
                assert hidden.json()["detail"] == f"agent {agent!r} not found"
        assert httpx.get(f"{url}/healthz").status_code == 200  # open: liveness and metrics
        assert httpx.get(f"{url}/metrics").status_code == 200
        alice.delete_agent(agent)


def test_each_tenant_lists_and_uses_its_own_agents_and_admin_sees_all(guarded):
    url, *_ = guarded
    with client(url, "alice") as alice, client(url, "bob") as bob, client(url, "admin") as admin:
        mine = alice.create_agent(state_dim=2, action_dim=1)["agent_id"]
        theirs = bob.create_agent(state_dim=2, action_dim=1)
        assert theirs["owner"] == "bob"
        theirs = theirs["agent_id"]
        assert [a["agent_id"] for a in alice.list_agents()] == [mine]
        assert [a["agent_id"] for a in bob.list_agents()] == [theirs]
        assert {a["agent_id"] for a in admin.list_agents()} >= {mine, theirs}
        assert alice.step(mine, [0.1, 0.2]).action is not None
        with pytest.raises(PlannerError) as hidden:
            alice.step(theirs, [0.1, 0.2])
        assert hidden.value.status == 404
        with pytest.raises(PlannerError) as hidden:
            alice.delete_agent(theirs)
        assert hidden.value.status == 404
        assert admin.get_agent(theirs)["owner"] == "bob"  # admin reaches every agent
        admin.step(theirs, [0.3, 0.1])
        imported = alice.import_agent(bob.export_agent(theirs))  # a copy is its importer's
        assert imported["owner"] == "alice"
        assert [a["agent_id"] for a in bob.list_agents()] == [theirs]
        for agent, owner in ((mine, alice), (imported["agent_id"], alice), (theirs, bob)):
            owner.delete_agent(agent)


def test_the_websocket_closes_on_a_missing_token_and_hides_other_tenants_agents(guarded):
    url, *_ = guarded
    with client(url, "alice") as alice, client(url, "bob") as bob, client(url, None) as nobody:
        agent = alice.create_agent(state_dim=2, action_dim=1)["agent_id"]
        with alice.stream(agent) as stream:
            assert stream.step([0.1, 0.2]).action is not None
        for refused in (nobody, client(url, None, token=WRONG)):
            with refused.stream(agent) as stream, pytest.raises(ConnectionClosed) as closed:
                stream.step([0.1, 0.2])
            assert closed.value.rcvd.code == 1008  # policy violation, before any message
        with pytest.raises(PlannerError) as hidden:
            bob.stream(agent)
        assert hidden.value.status == 404
        alice.delete_agent(agent)


def test_ownership_survives_a_restart(tokens_file, tmp_path):
    env = {
        "WORLDPLAN_TOKENS": str(tokens_file),
        "WORLDPLAN_DATA": str(tmp_path),
        "WORLDPLAN_JIT": "0",
    }
    with LocalServer(env=env) as url, client(url, "alice") as alice:
        agent = alice.create_agent(state_dim=2, action_dim=1)["agent_id"]
        alice.step(agent, [0.1, 0.2])
    with LocalServer(env=env) as url, client(url, "alice") as alice, client(url, "bob") as bob:
        assert [a["agent_id"] for a in alice.list_agents()] == [agent]
        assert bob.list_agents() == []
        with pytest.raises(PlannerError) as hidden:
            bob.get_agent(agent)
        assert hidden.value.status == 404
        assert alice.get_agent(agent)["statistics"]["steps"] == 1


@pytest.mark.slow
def test_ownership_holds_in_postgresql_across_a_restart(tokens_file, postgres_url):
    env = {
        "WORLDPLAN_TOKENS": str(tokens_file),
        "WORLDPLAN_DATABASE": postgres_url,
        "WORLDPLAN_JIT": "0",
    }
    with LocalServer(env=env) as url, client(url, "bob") as bob:
        agent = bob.create_agent(state_dim=2, action_dim=1)["agent_id"]
    with LocalServer(env=env) as url, client(url, "alice") as alice, client(url, "bob") as bob:
        assert alice.list_agents() == [] and [a["agent_id"] for a in bob.list_agents()] == [agent]
        with pytest.raises(PlannerError) as hidden:
            alice.step(agent, [0.1, 0.2])
        assert hidden.value.status == 404
        bob.delete_agent(agent)


def test_no_token_reaches_a_log_a_problem_or_a_metric(guarded):
    url, server, log, _ = guarded
    with client(url, "alice") as alice:
        agent = alice.create_agent(state_dim=2, action_dim=1)["agent_id"]
        alice.step(agent, [0.1, 0.2])
        bodies = [httpx.get(f"{url}/v1/agents", headers={"authorization": f"Bearer {WRONG}"}).text]
        with pytest.raises(PlannerError) as bad:
            alice.step(agent, [1.0, 2.0, 3.0])
        bodies.append(json.dumps(bad.value.problem))
        bodies.append(httpx.get(f"{url}/metrics").text)
        alice.delete_agent(agent)
    printed = log.read_text()
    assert "alice" not in bodies[0]
    for secret in (*TOKENS.values(), WRONG):
        assert secret not in printed and all(secret not in body for body in bodies)


def test_tls_with_a_certificate_the_test_makes(tokens_file, tmp_path):
    trustme = pytest.importorskip("trustme")
    authority = trustme.CA()
    certificate = authority.issue_cert("127.0.0.1", "localhost")
    certificate.private_key_pem.write_to_path(key := tmp_path / "key.pem")
    certificate.cert_chain_pems[0].write_to_path(chain := tmp_path / "cert.pem")
    authority.cert_pem.write_to_path(bundle := tmp_path / "ca.pem")
    env = {
        "WORLDPLAN_TOKENS": str(tokens_file),
        "WORLDPLAN_SSL_CERTFILE": str(chain),
        "WORLDPLAN_SSL_KEYFILE": str(key),
        "WORLDPLAN_JIT": "0",
    }
    server = LocalServer(env=env, ca_bundle=str(bundle))
    url = server.start()
    assert url.startswith("https://")
    try:
        with client(url, "alice", ca_bundle=str(bundle)) as alice:
            agent = alice.create_agent(state_dim=2, action_dim=1)["agent_id"]
            assert alice.step(agent, [0.1, 0.2]).action is not None
            with alice.stream(agent) as stream:  # wss:// with the same authority
                assert stream.step([0.2, 0.1], 0.5).action is not None
            alice.delete_agent(agent)
        with pytest.raises(httpx.ConnectError):  # a client that does not trust it
            client(url, "alice").list_agents()
    finally:
        server.stop()


def _serve(*flags: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "worldplan.cli.main", "serve", "--data", ":memory:", *flags],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )


def test_serve_refuses_to_open_what_it_cannot_guard(tmp_path):
    exposed = _serve("--host", "0.0.0.0", "--port", "1")
    assert exposed.returncode != 0
    assert "--host 0.0.0.0 without --tokens" in exposed.stderr and "--insecure" in exposed.stderr
    clustered = _serve("--ray")
    assert clustered.returncode != 0 and "--ray without --tokens" in clustered.stderr
    bad = tmp_path / "tokens"
    bad.write_text("alice s3cr3t-sh0rt\n")
    refused = _serve("--tokens", str(bad))
    assert refused.returncode != 0
    assert "line 1: the token is shorter than 16" in refused.stderr
    assert "s3cr3t-sh0rt" not in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1


def test_tokens_parse_and_compare():
    tokens = Tokens.parse("alice aaaaaaaaaaaaaaaa\nbob bbbbbbbbbbbbbbbb # hers\n", "t")
    assert tokens.tenant(b"aaaaaaaaaaaaaaaa") == "alice"
    assert tokens.tenant(b"bbbbbbbbbbbbbbbb") == "bob"
    assert tokens.tenant(b"cccccccccccccccc") is None and tokens.tenant(b"") is None
    with pytest.raises(ValueError, match="line 2 is not TENANT TOKEN"):
        Tokens.parse("alice aaaaaaaaaaaaaaaa\nbob\n", "t")
    with pytest.raises(ValueError, match="line 2: the token is given twice"):
        Tokens.parse("alice aaaaaaaaaaaaaaaa\nbob aaaaaaaaaaaaaaaa\n", "t")
    listed = load_tokens(None, "alice aaaaaaaaaaaaaaaa;bob bbbbbbbbbbbbbbbb")
    assert listed.tenant(b"bbbbbbbbbbbbbbbb") == "bob"
    assert load_tokens(None, None) is None
