"""Five seeds in one command: per-seed rows, the mean with its interval, the targets."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from worldplan.experiments import arm_ball_seeds
from worldplan.experiments.arm_ball_experiment import Args


def _results(greedy, planning, bound, above=0.9, default=0.0, balls=None) -> dict:
    """A run's results: the episodes that took 200 steps timed out, each ball ending at
    `balls[k]` (default: mid-table)."""
    balls = balls or [[0.5, 0.0]] * len(bound)
    return {
        "greedy_steps": greedy,
        "planning_steps": planning,
        "greedy_reached": [s < 200 for s in greedy],
        "planning_reached": [s < 200 for s in planning],
        "min_steps": bound,
        "from_above_fraction": above,
        "default_above_fraction": default,
        "trajectories": {
            who: [{"ball": [[0.5, 0.0], ball]} for ball in balls] for who in ("greedy", "planning")
        },
    }


def test_an_entry_measures_each_strategy_against_the_bound():
    e = arm_ball_seeds.entry(3, _results([10, 20, 30, 9], [10, 14, 31, 9], [10, 12, 20, None]))
    assert e["seed"] == 3 and e["bound_mean"] == pytest.approx(14.0)  # the reachable three
    assert e["greedy_excess"] == pytest.approx((0 + 8 + 10) / 3)
    assert e["planning_excess"] == pytest.approx((0 + 2 + 11) / 3)
    assert (e["greedy_at_bound"], e["planning_at_bound"]) == (1, 1)
    assert (e["greedy_stalls"], e["planning_stalls"]) == (1, 1)  # 30 > 1.5 x 20, 31 too
    assert e["greedy_timeouts"] == e["planning_timeouts"] == 0


def test_time_outs_are_counted_and_so_are_those_with_the_ball_at_the_table_s_edge():
    balls = [[0.5, 0.0], [0.6, -0.398], [0.5, 0.1]]  # y's range ends at -0.4: the second
    e = arm_ball_seeds.entry(0, _results([200, 200, 30], [200, 20, 200], [10, 12, 20], balls=balls))
    assert (e["greedy_timeouts"], e["planning_timeouts"]) == (2, 2)
    assert (e["greedy_timeouts_at_edge"], e["planning_timeouts_at_edge"]) == (1, 0)


def test_the_mean_over_seeds_has_student_s_interval_and_the_targets_are_judged():
    entries = [
        arm_ball_seeds.entry(s, _results([20] * 4, [12 + s] * 4, [10] * 4, 0.8 + 0.05 * s))
        for s in range(3)
    ]
    stats = arm_ball_seeds.over_seeds(entries)
    assert stats["mean"]["planning_excess"] == pytest.approx(3.0)
    assert stats["interval"]["planning_excess"] == pytest.approx(4.303 * 1.0 / math.sqrt(3))
    table = arm_ball_seeds.judged(entries, stats["mean"])
    assert not table["planning within 2 steps of the bound"]  # 3 steps over it
    assert table["planning no worse than greedy"]  # 3 against 10
    assert table["from above at least 70 % on every seed"]
    assert table["at most 1 planning stall in 30 episodes on every seed"]
    bowl = arm_ball_seeds.judged(entries, stats["mean"], "bowl")
    assert bowl["planning's excess over the bound at most half of greedy's"]  # 3 <= 5
    assert bowl["planning's excess below greedy's on 4 of 5 seeds"]  # 3 of 3
    level = [{**e, "planning_excess": e["greedy_excess"]} for e in entries[:2]] + entries[2:]
    assert not arm_ball_seeds.judged(level, stats["mean"], "bowl")[
        "planning's excess below greedy's on 4 of 5 seeds"
    ]  # 1 of 3, where 4 of 5 asks for 3


@pytest.mark.slow
def test_a_short_run_of_two_seeds_writes_one_table(tmp_path, live_url):
    rows = {"paper": arm_ball_seeds.ROWS["paper"]}
    args = Args(learn_episodes=1, eval_episodes=2, runs_dir=tmp_path)
    table = arm_ball_seeds.run_seeds(args, (0, 1), live_url, rows=rows)
    stored = json.loads((tmp_path / "arm-ball" / "results.json").read_text())
    assert stored["rows"]["paper"]["seeds"][1]["seed"] == 1
    for e in stored["rows"]["paper"]["seeds"]:
        assert len(e["greedy_steps"]) == len(e["planning_steps"]) == len(e["min_steps"]) == 2
        assert 0 <= e["from_above_fraction"] <= 1 and 0 <= e["default_above_fraction"] <= 1
    first, second = stored["rows"]["paper"]["seeds"]
    assert (
        first["min_steps"] != second["min_steps"] or first["greedy_steps"] != second["greedy_steps"]
    )  # each seed its own evaluation episodes
    assert np.isfinite(table["rows"]["paper"]["interval"]["greedy_mean"])
    text = (tmp_path / "arm-ball" / "seeds.md").read_text()
    assert "| paper | mean ± 95 % |" in text and "all targets met by" in text
    assert (tmp_path / "arm-ball" / "paper" / "seed1" / "results.json").exists()


@pytest.mark.slow
def test_the_second_row_runs_and_a_second_invocation_reads_it_back(tmp_path, live_url, monkeypatch):
    rows = {"target-2": arm_ball_seeds.ROWS["target-2"]}
    args = Args(learn_episodes=1, eval_episodes=2, runs_dir=tmp_path)
    monkeypatch.setitem(arm_ball_seeds.LEARN_EPISODES, "target-2", 2)  # a row's own count
    first = arm_ball_seeds.run_seeds(args, (0,), live_url, rows=rows)
    stored = tmp_path / "arm-ball" / "target-2" / "seed0" / "results.json"
    assert len(json.loads(stored.read_text())["learning"]) == 2
    stamp = stored.stat().st_mtime_ns
    again = arm_ball_seeds.run_seeds(args, (0,), live_url, rows=rows)
    assert stored.stat().st_mtime_ns == stamp  # read back, not run again
    assert again["rows"]["target-2"]["seeds"] == first["rows"]["target-2"]["seeds"]
    other = {"planner": {"iterations": 3}}  # other settings: refused, the run kept
    with pytest.raises(ValueError, match="holds a run with other settings"):
        arm_ball_seeds.run_seeds(args, (0,), live_url, overrides=other, rows=rows)
    assert stored.stat().st_mtime_ns == stamp
    assert first["rows"]["target-2"]["agent"]["objective"]["reinforcement_target"] == 2


@pytest.mark.slow
def test_seeds_run_side_by_side_give_what_one_after_the_other_gives(tmp_path):
    """Two worker processes, each with its own server, give the runs of one process."""
    rows = {"paper": arm_ball_seeds.ROWS["paper"]}
    args = Args(learn_episodes=1, eval_episodes=2, runs_dir=tmp_path / "one")
    one = arm_ball_seeds.run_seeds(args, (0, 1), None, rows=rows, workers=1)
    args = dataclasses.replace(args, runs_dir=tmp_path / "two")
    two = arm_ball_seeds.run_seeds(args, (0, 1), None, rows=rows, workers=2)
    assert two["rows"]["paper"]["seeds"] == one["rows"]["paper"]["seeds"]
    assert (tmp_path / "two" / "arm-ball" / "paper" / "seed1" / "results.json").exists()


def test_every_setting_runs_the_paper_s_row_and_a_row_that_exists_by_default():
    from worldplan.sims.arm_ball import SETTINGS

    assert set(arm_ball_seeds.DEFAULT_ROWS) == set(SETTINGS) == set(arm_ball_seeds.TARGETS)
    for rows in arm_ball_seeds.DEFAULT_ROWS.values():
        assert rows[0] == "paper" and set(rows) <= set(arm_ball_seeds.ROWS)
