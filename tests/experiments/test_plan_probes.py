"""The probes experiment: twins on the same server score the learner's plans with the
learner's own energy, and the table splits failed episodes from the others."""

from __future__ import annotations

import json

import numpy as np
import pytest

from worldplan.experiments import plan_probes

FAST = {"value": {"min_transitions": 8}}
"""J in the energy after 8 TD steps, so that a run of a few dozen steps has probes."""


def _short(runs_dir, steps: int, seed: int = 0, every: int = 40) -> plan_probes.Args:
    """One short episode of cartpole balance."""
    return plan_probes.Args(
        task="cartpole-balance",
        seeds=(seed,),
        episodes=1,
        steps=steps,
        every=every,
        agent=FAST,
        runs_dir=runs_dir,
    )


@pytest.mark.slow
def test_probes_score_the_learners_plan_with_its_own_energy(tmp_path, live_url):
    table = plan_probes.run(_short(tmp_path, 120), live_url)
    out = json.loads((tmp_path / "probes/cartpole-balance/seed0/probes.json").read_text())
    probes = out["probes"]
    assert [p["step"] for p in probes] == [20, 60, 100]  # every 40 steps, from the 20th
    for probe in probes:
        energies = probe["energies"]
        assert set(energies) == set(plan_probes.PLANS)
        assert all(np.isfinite(list(energies.values())))
        # the scorer holds the learner's weights: its energy of the learner's plan is the
        # one the learner chose that plan by
        assert energies["learner"] == pytest.approx(probe["reported"], rel=1e-9)
        gap, spread = plan_probes.measures(probe)
        assert spread >= max(0.0, gap)
    (row,) = table["rows"]  # one episode: failed or not
    assert row["probes"] == 3 and row["count"] == 1
    assert "cartpole-balance" in plan_probes.summary(table)
    saved = json.loads((tmp_path / "probes/cartpole-balance/summary.json").read_text())
    assert saved["rows"] == table["rows"]


@pytest.mark.slow
def test_a_finished_seed_is_read_back_not_run_again(tmp_path, live_url, monkeypatch):
    from worldplan.sims import runner

    args = _short(tmp_path, 60)
    first = plan_probes.run(args, live_url)

    def no_second_run(*_, **__):
        raise AssertionError("a finished seed must not run again")

    monkeypatch.setattr(runner, "run", no_second_run)
    assert plan_probes.run(args, live_url) == first
    monkeypatch.undo()
    other = _short(tmp_path, 60, every=20)  # other settings: run again
    assert first["rows"][0]["probes"] == 2  # steps 20 and 60
    assert plan_probes.run(other, live_url)["rows"][0]["probes"] == 3  # 10, 30 and 50


@pytest.mark.slow
def test_the_twins_are_deleted(tmp_path, live_url):
    from worldplan.client import PlannerClient

    with PlannerClient(live_url) as client:
        before = {a["agent_id"] for a in client.list_agents()}
        plan_probes.run(
            _short(tmp_path, 30, seed=1),
            live_url,
        )
        assert {a["agent_id"] for a in client.list_agents()} == before


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("task", "pendulum", r"task='pendulum': not a dm-control task; give DOMAIN-TASK"),
        ("task", "pendulum-dance", r"task='pendulum-dance': not a dm-control task"),
        ("episodes", 0, r"episodes=0: must be at least 1"),
        ("every", 0, r"every=0: must be at least 1"),
        ("start", 5, r"start=5: must be in 0\.\.4"),
    ],
)
def test_bad_settings_name_the_field(field, value, message):
    settings = {"episodes": 5, field: value}
    with pytest.raises(ValueError, match=message):
        plan_probes.Args(**settings)
