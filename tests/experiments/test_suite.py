"""The suite experiment: runs through the service, scores against TD-MPC2 and a random
policy, and resumes instead of running a (task, seed) twice."""

from __future__ import annotations

import json

import numpy as np
import pytest

from worldplan.experiments import suite
from worldplan.sims import runner


@pytest.mark.slow
def test_a_short_suite_writes_its_results_and_resumes(tmp_path, live_url, monkeypatch):
    args = suite.Args(
        tasks=("cartpole-balance",), seeds=(1, 0), steps=40, eval_episodes=1, runs_dir=tmp_path
    )
    results = suite.run(args, live_url)
    saved = json.loads((tmp_path / "suite" / "results.json").read_text())
    entry = saved["tasks"]["cartpole-balance"]
    assert entry["tdmpc2_100k"] == pytest.approx(997.8)
    assert list(entry["seeds"]) == ["0", "1"]  # in order, whatever order they ran in
    assert all(len(returns) == 1 and 0 < returns[0] <= 40 for returns in entry["seeds"].values())
    assert entry["score"] == pytest.approx((entry["seeds"]["0"][0] + entry["seeds"]["1"][0]) / 2)
    assert 0 < entry["random"] < 1000
    assert list(entry["eval"]) == ["0", "1"]  # the frozen agent's episode, a whole one
    assert all(len(frozen) == 1 and 0 < frozen[0] <= 1000 for frozen in entry["eval"].values())
    assert entry["eval_score"] == pytest.approx(np.mean([r[0] for r in entry["eval"].values()]))
    assert entry["hours"] == pytest.approx(sum(entry["wall_s"].values()) / 3600)
    assert entry["step_ms"] > 0 and entry["plan_ms_median"] > 0
    kept = json.loads((tmp_path / "suite/cartpole-balance/seed0/returns.json").read_text())
    (episode,) = kept["episodes"]
    assert episode["return"] == kept["returns"][0] and episode["steps"] == 40
    assert len(episode["first_state"]) == len(episode["last_state"]) == 5
    assert (tmp_path / "suite" / "curves.png").stat().st_size > 10_000
    assert "cartpole-balance" in suite.summary(results)

    def no_second_run(*_):
        raise AssertionError("a finished (task, seed) must not run again")

    monkeypatch.setattr(runner, "run", no_second_run)
    again = suite.run(args, live_url)
    assert again["tasks"]["cartpole-balance"]["seeds"] == entry["seeds"]


def test_the_table_sets_j_beside_the_cost_to_go_the_last_five_episodes_realized():
    early = [{"value": None, "realized": None}]  # before J closed the energy
    late = [{"value": 1.0 + k, "realized": 2.0 * k} for k in range(6)]
    assert suite._calibration(early + late[:4]) is None  # one of the last five has no J
    assert suite._calibration(early + late) == [4.0, 6.0]  # the means over episodes 1-5
    entry = {
        "tdmpc2_100k": 997.8,
        "random": 1.0,
        "seeds": {"0": [900.0], "1": [500.0]},
        "calibration": {"0": [4.0, 6.0], "1": [2.0, 10.0]},
    }
    suite._score(entry)
    assert entry["value_realized"] == [3.0, 8.0]
    row = suite.summary({"tasks": {"cartpole-balance": entry}, "runs_dir": "runs"})
    assert "| 3.00 / 8.00 |" in row


def test_a_setting_added_after_a_run_at_its_default_is_the_same_run():
    saved = {"steps": 100, "config": {"value": {"heads": 2}}}
    defaults = {"steps": 100, "config": {"value": {"heads": 1, "new": 0.0}}}
    assert suite._same_run(
        saved, {"steps": 100, "config": {"value": {"heads": 2, "new": 0.0}}}, defaults
    )
    assert not suite._same_run(
        saved, {"steps": 100, "config": {"value": {"heads": 2, "new": 1.0}}}, defaults
    )  # added, but not at its default: another run
    assert not suite._same_run(saved, {"steps": 100, "config": {"value": {"heads": 1}}}, defaults)
    assert not suite._same_run(saved, {"steps": 100, "config": {"value": {}}}, defaults)  # gone


def test_an_unknown_task_is_refused():
    with pytest.raises(ValueError, match=r"tasks: 'cartpole-dance' is not one of"):
        suite.Args(tasks=("cartpole-dance",))


@pytest.mark.slow
def test_a_changed_agent_setting_is_a_different_run(tmp_path, live_url):
    args = suite.Args(
        tasks=("cartpole-balance",), seeds=(0,), steps=20, eval_episodes=0, runs_dir=tmp_path
    )
    suite.run(args, live_url)
    saved = tmp_path / "suite" / "cartpole-balance" / "seed0" / "returns.json"
    before = json.loads(saved.read_text())
    assert before["settings"]["config"]["value"]["enabled"] is True  # the defaults, filled in
    other = suite.Args(
        tasks=("cartpole-balance",),
        seeds=(0,),
        steps=20,
        eval_episodes=0,
        runs_dir=tmp_path,
        agent={"value": {"enabled": False}},
    )
    suite.run(other, live_url)
    after = json.loads(saved.read_text())
    assert after["settings"]["config"]["value"]["enabled"] is False


def _invocation(seed: int, runs_dir, url: str) -> None:
    suite.run(
        suite.Args(
            tasks=("cartpole-balance",), seeds=(seed,), steps=20, eval_episodes=0, runs_dir=runs_dir
        ),
        url,
    )


@pytest.mark.slow
def test_invocations_side_by_side_keep_each_other_s_seeds(tmp_path, live_url):
    """Two invocations into one runs folder at once, one seed each, in processes of their own
    (as the suite is spread over the cores): results.json ends with both seeds."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2, multiprocessing.get_context("spawn")) as pool:
        list(pool.map(_invocation, (0, 1), (tmp_path, tmp_path), (live_url, live_url)))
    saved = json.loads((tmp_path / "suite" / "results.json").read_text())
    assert list(saved["tasks"]["cartpole-balance"]["seeds"]) == ["0", "1"]
