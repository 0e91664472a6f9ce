"""`worldplan bench load`, small: two clients against a server in process and one with Ray,
over real HTTP; every step a client sent is counted by its agent, and none failed."""

from __future__ import annotations

import pytest

from worldplan.bench import load

pytest.importorskip("ray")
pytestmark = pytest.mark.xdist_group("ray")  # beside test_ray's, on one worker


@pytest.mark.slow
def test_two_clients_against_both_servers_count_every_step():
    results = load.measure(2, 2.0, ray=True, lead=8.0)
    assert set(results) == {"in process", "ray"}
    for summary in results.values():
        assert summary["errors"] == 0 and summary["counts_match"]
        assert summary["steps_per_second"] > 5
        assert summary["p50_ms"] <= summary["p99_ms"] <= summary["max_ms"]
        assert summary["memory_end_mb"] > 50 and summary["server_cpu_ms_per_step"] > 0
    assert results["ray"]["memory_start_mb"] > results["in process"]["memory_start_mb"]


@pytest.mark.parametrize(("agents", "seconds"), [(0, 5.0), (65, 5.0), (2, 0.5), (2, 601.0)])
def test_a_run_beyond_its_bounds_is_refused(agents, seconds):
    with pytest.raises(ValueError, match="agents=|seconds="):
        load.measure(agents, seconds, ray=False)
