"""The dm-control runner drives a suite task through the real service on loopback."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from worldplan.cli.main import main
from worldplan.sims.runner import Args, flatten, merged, run


@pytest.mark.slow
def test_runner_steps_a_suite_task_through_the_service(tmp_path, live_url):
    args = Args(
        domain="cartpole",
        task="balance",
        episodes=2,
        steps=150,
        seed=1,
        url=live_url,
        runs_dir=tmp_path,
    )
    results = run(args)
    folder = tmp_path / "cartpole-balance"
    saved = json.loads((folder / "results.json").read_text())
    assert saved["environment_steps"] == 150 == results["environment_steps"]
    assert (folder / "learning.png").stat().st_size > 10_000
    episode = saved["episodes"][0]
    assert episode["steps"] == 150 and 0 < episode["return"] <= 150  # rewards lie in [0, 1]
    assert len(episode["first_state"]) == len(episode["last_state"]) == 5  # cartpole's state
    assert episode["first_state"] != episode["last_state"]
    assert 0 < episode["mean_abs_action"] <= 1  # inside the action bounds, and not all zero
    stats = saved["statistics"]
    assert stats["transitions"] == 150 and stats["steps"] == 151
    assert stats["model_error"] is not None
    assert len(saved["trace"]["plan_ms"]) == 150


@pytest.mark.slow
def test_evaluation_episodes_follow_the_learning_and_learn_nothing(tmp_path, live_url):
    args = Args("cartpole", "balance", steps=300, eval_episodes=1, url=live_url, runs_dir=tmp_path)
    results = run(args)
    (frozen,) = results["evaluation"]
    assert frozen["steps"] == 1000 and 0 < frozen["return"] <= 1000  # a whole episode
    stats = results["statistics"]
    assert (stats["transitions"], stats["evaluation_steps"]) == (300, 1001)
    assert len(results["trace"]["plan_ms"]) == 300  # the learning steps' only
    # J (ready after 64 transitions) beside the cost-to-go the frozen episode realized; the
    # learning episode, cut after 300 steps, has no step whose unseen rest is negligible
    assert frozen["value"] > 0 and frozen["realized"] > 0
    assert results["episodes"][0]["value"] is None is results["episodes"][0]["realized"]


def test_a_bad_number_of_evaluation_episodes_is_refused():
    with pytest.raises(ValueError, match=r"eval_episodes=-1: must be an integer 0-1000"):
        Args("cartpole", "balance", eval_episodes=-1)


@pytest.mark.slow
def test_runner_is_reproducible_from_the_seed(tmp_path, live_url):
    first = run(Args("cartpole", "swingup", steps=40, seed=3, url=live_url, runs_dir=tmp_path))
    again = run(Args("cartpole", "swingup", steps=40, seed=3, url=live_url, runs_dir=tmp_path))
    assert first["episodes"][0]["return"] == again["episodes"][0]["return"]


def test_flatten_keeps_the_key_order():
    assert flatten({"position": [1.0, 2.0], "velocity": 3.0}) == [1.0, 2.0, 3.0]


@pytest.mark.slow
def test_the_agent_learns_its_world_model_while_it_runs(tmp_path, live_url):
    """A few hundred steps of the pendulum: the model's prediction error falls."""
    args = Args(
        "pendulum",
        "swingup",
        steps=400,
        seed=0,
        url=live_url,
        runs_dir=tmp_path,
        agent={"model": {"learning_rate": 3e-3}},
    )
    errors = np.array(run(args)["trace"]["model_error"], dtype=float)
    assert np.nanmean(errors[-100:]) < 0.5 * np.nanmean(errors[:100])


def test_the_run_command_ends_with_its_summary(tmp_path, live_url, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # runs/ lands here
    main(["run", "cartpole", "balance", "--steps", "30", "--url", live_url, "--name", "cli"])
    printed = capsys.readouterr().out
    returns_line, summary = printed.rstrip().splitlines()[-2:]
    assert returns_line.startswith("returns per episode: [")
    assert returns_line.endswith(f"results and plots in {Path('runs') / 'cli'}")
    assert re.fullmatch(
        r"best -?\d+\.\d, last three -?\d+\.\d; random actions \d+\.\d on average", summary
    )
    assert (tmp_path / "runs" / "cli" / "results.json").exists()


def test_extra_settings_are_laid_over_section_by_section():
    base = {"planner": {"horizon": 4, "iterations": 10}, "objective": {"terms": []}, "seed": 1}
    extra = {"planner": {"horizon": 100}, "seed": 2, "experience": {"enabled": True}}
    assert merged(base, extra) == {
        "planner": {"horizon": 100, "iterations": 10},
        "objective": {"terms": []},
        "seed": 2,
        "experience": {"enabled": True},
    }
    assert base["planner"]["horizon"] == 4  # untouched


def test_bad_agent_settings_end_the_command_with_the_services_message(
    tmp_path, live_url, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    bad = ["--url", live_url, "--agent", '{"planner": {"horizon": 0}}']
    with pytest.raises(SystemExit) as stopped:
        main(["run", "cartpole", "balance", "--steps", "5", "--name", "bad", *bad])
    assert stopped.value.code == 2
    assert "422: planner.horizon=0" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["5", "{bad"])
def test_an_agent_value_that_is_no_json_object_is_refused(value, capsys):
    with pytest.raises(SystemExit) as stopped:
        main(["experiment", "arm-ball", "--agent", value])
    assert stopped.value.code == 2
    assert "argument --agent" in capsys.readouterr().err


def test_an_action_repeat_holds_each_action_and_counts_simulator_steps(tmp_path, live_url):
    args = Args(
        "cartpole", "balance", steps=120, seed=1, url=live_url, runs_dir=tmp_path, action_repeat=3
    )
    results = run(args)
    assert results["environment_steps"] == 120
    assert results["statistics"]["transitions"] == 40  # one per action held 3 steps
    assert results["args"]["action_repeat"] == 3
    assert 0 < results["episodes"][0]["return"] <= 120  # simulator rewards, summed


def test_an_action_repeat_outside_its_range_is_refused():
    with pytest.raises(ValueError, match=r"action_repeat=0: must be an integer 1-100"):
        Args("cartpole", "balance", action_repeat=0)


@pytest.mark.parametrize(
    ("domain", "task", "dims"), [("arm_ball", "reach", 6), ("pole", "balance", 5)]
)
def test_the_paper_s_own_tasks_run_as_the_suite_s_do(tmp_path, live_url, domain, task, dims):
    results = run(Args(domain, task, steps=30, url=live_url, runs_dir=tmp_path))
    (episode,) = results["episodes"]
    assert episode["steps"] == 30 and len(episode["first_state"]) == dims
    assert results["statistics"]["transitions"] == 30
