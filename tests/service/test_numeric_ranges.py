"""No number a client sends, however large, can leave NaN in an agent: what the arithmetic
cannot carry is refused with a 422 naming the field, and the agent stays as it was."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from worldplan.models import validation as check
from worldplan.models.errors import InvalidArgument
from worldplan.models.optimizers import Adam, Momentum
from worldplan.models.world_model import ModelConfig, WorldModel


def _finite(value) -> bool:
    """Every number in a JSON reply is finite and none is null."""
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    return value is not None and math.isfinite(value)


def _step(client, agent, state, reinforcement=None):
    return client.post(
        f"/v1/agents/{agent}/step", json={"state": state, "reinforcement": reinforcement}
    )


def _unchanged(client, agent, before):
    assert client.get(f"/v1/agents/{agent}/model").json() == before


@pytest.mark.parametrize("route", ["step", "transitions", "plan"])
def test_a_huge_finite_state_is_refused_and_the_agent_stays_finite(client, agent_id, route):
    _step(client, agent_id, [0.0, 0.0])
    _step(client, agent_id, [0.1, 0.0], 0.5)
    before = client.get(f"/v1/agents/{agent_id}/model").json()
    body = {
        "step": {"state": [1e308, 0.0], "reinforcement": 0.5},
        "plan": {"state": [1e308, 0.0]},
        "transitions": {
            "transitions": [
                {"state": [0, 0], "action": [0], "next_state": [1e308, 0], "reinforcement": 1}
            ]
        },
    }[route]
    reply = client.post(f"/v1/agents/{agent_id}/{route}", json=body)
    assert reply.status_code == 422, reply.text
    assert reply.headers["content-type"] == "application/problem+json"
    assert "1e+308" in reply.json()["detail"] and "state" in reply.json()["detail"]
    _unchanged(client, agent_id, before)
    ok = _step(client, agent_id, [0.2, 0.0], 0.5)
    assert ok.status_code == 200 and ok.json()["status"] != "diverged"
    assert _finite({k: ok.json()[k] for k in ("plan", "predicted_reinforcement", "energy")})


def test_the_largest_allowed_numbers_leave_every_reply_finite(client, agent_id):
    big = check.MAX_VALUE
    for k in range(6):
        state = [big * (-1) ** k, -big] if k % 2 else [0.1 * k, 0.0]
        reply = _step(client, agent_id, state, big if k % 3 else -big)
        assert reply.status_code == 200, reply.text
    reply = _step(client, agent_id, [0.3, 0.1], 0.5)
    assert reply.status_code == 200  # the descent may climb on such data ("diverged"), but
    assert _finite({k: reply.json()[k] for k in ("plan", "predicted_reinforcement", "energy")})
    weights = client.get(f"/v1/agents/{agent_id}/model")
    present = {k: v for k, v in weights.json().items() if v is not None}  # absent parts: null
    assert weights.status_code == 200 and _finite(present) and "theta" in present


def _put_model(client, agent, change):
    weights = client.get(f"/v1/agents/{agent}/model").json()
    change(weights)
    return client.put(
        f"/v1/agents/{agent}/model",
        content=json.dumps(weights),
        headers={"content-type": "application/json"},
    )


BAD_WEIGHTS = {
    "count-beyond-float": (lambda w: w["normalizers"]["s"].update(count=10**400), "count"),
    "count-beyond-2^53": (lambda w: w["normalizers"]["s"].update(count=2**53 + 1), "count"),
    "negative-m2": (lambda w: w["normalizers"]["y"].update(m2=[-1.0, 0.0]), "m2"),
    "huge-theta": (lambda w: w.update(theta=[1e200] * len(w["theta"])), "theta"),
    "huge-mean": (lambda w: w["normalizers"]["a"].update(mean=[1e300]), "mean"),
    "twin-without-twin": (lambda w: w.update(twin_theta=w["theta"]), "twin_theta"),
    "experience-without-network": (lambda w: w.update(experience_phi=[0.0]), "experience_phi"),
    "experience-normalizer-without-network": (
        lambda w: w.update(experience_normalizer={"count": 0, "mean": [0.0], "m2": [0.0]}),
        "experience_normalizer",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_WEIGHTS))
def test_a_weights_import_is_checked_as_data_and_refused_whole(client, agent_id, case):
    change, field = BAD_WEIGHTS[case]
    _step(client, agent_id, [0.0, 0.0])
    _step(client, agent_id, [0.1, 0.0], 0.5)
    before = client.get(f"/v1/agents/{agent_id}/model").json()
    reply = _put_model(client, agent_id, change)
    assert reply.status_code == 422, reply.text
    assert field in reply.json()["detail"]
    _unchanged(client, agent_id, before)
    ok = _step(client, agent_id, [0.2, 0.0], 0.5)
    assert ok.status_code == 200 and _finite(ok.json()["energy"])


def test_a_weights_round_trip_still_applies(client, agent_id):
    _step(client, agent_id, [0.0, 0.0])
    _step(client, agent_id, [0.1, 0.0], 0.5)
    before = client.get(f"/v1/agents/{agent_id}/model").json()
    assert _put_model(client, agent_id, lambda w: None).status_code == 200
    _unchanged(client, agent_id, before)


@pytest.mark.parametrize("kind", [Adam, Momentum])
@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e200])
def test_an_optimiser_refuses_a_gradient_it_cannot_square(kind, bad):
    optimizer, theta = kind(3, 1e-3), np.ones(3)
    state = json.dumps({k: v.tolist() for k, v in optimizer.state_dict().items()})
    assert optimizer.step(theta, np.array([0.0, bad, 0.0])) is False
    assert np.array_equal(theta, np.ones(3))
    assert json.dumps({k: v.tolist() for k, v in optimizer.state_dict().items()}) == state
    assert optimizer.step(theta, np.array([0.0, 1.0, 0.0])) is True and theta[1] < 1


def test_a_batch_that_would_overflow_the_statistics_is_refused_before_anything_is_stored():
    model = WorldModel(ModelConfig(state_dim=2, action_dim=1, hidden_sizes=(4,), jit=False))
    model.update([[0.0, 0.0]], [[0.0]], [[0.1, 0.0]], [[0.5]])
    model.normalizers["s"].mean[:] = 1.5e308  # past the first line's checks, by hand
    before = (model.replay.total, model.transitions, model.normalizers["s"].count)
    with pytest.raises(InvalidArgument, match="states=.*overflows the statistics"):
        model.record([[-1e12, 0.0]], [[0.0]], [[0.1, 0.0]], [[0.5]])
    assert (model.replay.total, model.transitions, model.normalizers["s"].count) == before


@pytest.mark.parametrize(
    ("value", "reason"),
    [(1e13, "within"), (-1e300, "within"), (float("nan"), "finite"), (10**400, "within")],
)
def test_core_checks_name_the_field_and_the_bound(value, reason):
    with pytest.raises(InvalidArgument, match=f"state.*{reason}"):
        check.finite_float("state", value)
    if not isinstance(value, int):
        with pytest.raises(InvalidArgument, match=f"state.*{reason}"):
            check.array("state", [0.0, value], (2,))
