"""The pole-balancing experiment's result file and what it learns."""

from __future__ import annotations

import json

import pytest

from worldplan.cli.main import main
from worldplan.client import PlannerClient
from worldplan.experiments.pole_balancing import Args, run, summary


@pytest.mark.slow
def test_short_experiment_writes_every_field(tmp_path, live_url):
    with PlannerClient(live_url) as planner:
        before = {agent["agent_id"] for agent in planner.list_agents()}
    results = run(
        Args(
            max_failures=3, balance_steps=300, evaluation_runs=2, baseline_runs=5, runs_dir=tmp_path
        ),
        live_url,
    )
    keys = ("failures_to_learn", "learn_steps", "eval_steps", "random_baseline_mean_steps")
    for key in (*keys, "linear_horizon"):
        assert key in results
    assert (tmp_path / "pole-balancing" / "results.json").exists()
    assert (tmp_path / "pole-balancing" / "trials.png").stat().st_size > 0
    assert len(results["eval_steps"]) == 2 and results["failures_to_learn"] <= 3
    assert all(c in ("lean", "rail", None) for c in results["eval_failures"])
    assert results["learn_steps"] == sum(results["trial_lengths"])
    assert 5 < results["random_baseline_mean_steps"] < 300
    assert summary(results).startswith(f"failures to learn: {results['failures_to_learn']} ")
    assert str(tmp_path / "pole-balancing" / "results.json") in summary(results)
    with PlannerClient(live_url) as planner:  # its agents are gone again
        assert {agent["agent_id"] for agent in planner.list_agents()} == before


@pytest.mark.slow
def test_a_short_run_balances_longer_than_the_random_baseline(tmp_path, live_url):
    """Learning from 25 failures already beats moving the cart at random by a wide margin."""
    results = run(
        Args(
            max_failures=25,
            balance_steps=2000,
            evaluation_runs=3,
            baseline_runs=20,
            runs_dir=tmp_path,
        ),
        live_url,
    )
    assert min(results["eval_steps"]) > 2 * results["random_baseline_mean_steps"]


@pytest.mark.slow
def test_the_experiment_command_writes_where_it_is_told(tmp_path, live_url, capsys):
    options = ["--max-failures", "1", "--url", live_url, "--runs-dir", str(tmp_path)]
    main(["experiment", "pole-balancing", *options, "--agent", '{"planner": {"horizon": 6}}'])
    printed = capsys.readouterr().out
    assert f"results in {tmp_path / 'pole-balancing' / 'results.json'}" in printed
    assert (tmp_path / "pole-balancing" / "trials.png").exists()
    results = json.loads((tmp_path / "pole-balancing" / "results.json").read_text())
    planner = results["args"]["agent"]["planner"]
    assert planner["horizon"] == 6  # laid over the experiment's settings, which stay
    assert planner["step_size"] == Args().agent["planner"]["step_size"]
    assert results["args"]["agent"]["model"] == Args().agent["model"]


def test_the_cartpole_experiment_refuses_agent_settings(capsys):
    with pytest.raises(SystemExit) as refused:
        main(["experiment", "cartpole", "--agent", '{"planner": {"horizon": 6}}'])
    assert refused.value.code == 2
    assert capsys.readouterr().err == (
        "worldplan experiment cartpole: --agent: the cartpole experiment's configurations "
        "set their own agents\n"
    )
