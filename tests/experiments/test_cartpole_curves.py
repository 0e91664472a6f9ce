"""`worldplan experiment cartpole` on a tiny budget: every field, the targets judged, a plot."""

import pytest

from worldplan.experiments.cartpole_curves import Args, run, summary


@pytest.mark.slow
def test_a_tiny_curve_run_writes_its_table_and_plot(tmp_path, live_url):
    configurations = [("balance", "paper", {}, 1500, (0,)), ("balance", "short", {}, 400, (1,))]
    results = run(Args(seed=3, runs_dir=tmp_path, configurations=configurations), live_url)
    row, other = results["runs"]
    assert row["end_steps"] == [1000, 1500]  # one full episode, then the budget ends
    assert len(row["returns"]) == 2 and 0 <= row["best_return"] <= 1000
    assert row["target_met"] is False  # 990 is not reached in 1500 steps from scratch
    assert (row["seed"], other["seed"]) == (3, 4)  # seeds are offsets from Args.seed
    assert other["end_steps"] == [400]
    assert "not met" in summary(results) and "seed 4" in summary(results)
    assert str(tmp_path / "cartpole" / "results.json") in summary(results)
    assert (tmp_path / "cartpole" / "curves.png").stat().st_size > 0
    assert (tmp_path / "cartpole" / "results.json").exists()
    assert (tmp_path / "cartpole" / "balance-1-seed4" / "results.json").exists()
