"""`worldplan experiment cartpole` on a tiny budget: every field, the targets judged, a plot."""

from sims.cartpole_curves import Args, run, summary


def test_a_tiny_curve_run_writes_its_table_and_plot(tmp_path, live_url):
    args = Args(runs_dir=tmp_path, configurations=[("balance", "paper", {}, 1500)])
    results = run(args, live_url)
    (row,) = results["runs"]
    assert row["end_steps"] == [1000, 1500]  # one full episode, then the budget ends
    assert len(row["returns"]) == 2 and 0 <= row["best_return"] <= 1000
    assert row["target_met"] is False  # 990 is not reached in 1500 steps from scratch
    assert "not met" in summary(results)
    assert (tmp_path / "cartpole" / "curves.png").stat().st_size > 0
    assert (tmp_path / "cartpole" / "results.json").exists()
