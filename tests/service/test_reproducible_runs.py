"""One seed, one run: 2,000 steps of a dm-control cartpole through real servers give the same
actions and the same agent, bit for bit, whether the kernels run interpreted, compile during
the run from a cold cache, come from a warm cache, or the server is killed and restarted."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from tests.service.cartpole_runs import Run, step
from worldplan.client import LocalServer, PlannerClient
from worldplan.service.store import decode_state
from worldplan.sims.runner import agent_body

pytestmark = pytest.mark.slow

STEPS = 2000
KILL_AT = 1000
TIMING = ("last_plan_ms", "created")
"""Statistics that are clock readings, not numbers of the run."""


def run(env: dict[str, str], kill_at: int | None = None) -> tuple[list, dict]:
    """Actions of STEPS steps of the default agent, and its snapshot's arrays at the end
    (the clock readings left out)."""
    cartpole, actions = Run(), []
    server = LocalServer(env=env)
    client = PlannerClient(server.start())
    try:
        agent = client.create_agent(**agent_body(cartpole.env, 0, {}))["agent_id"]
        for t in range(STEPS):
            if t == kill_at:  # between two acknowledged steps
                server.kill()
                client.close()
                server = LocalServer(port=server.port, env=env)
                client = PlannerClient(server.start())
            actions.append(step(client, agent, cartpole))
        state = decode_state(client.export_agent(agent))
    finally:
        client.close()
        server.stop()
    stats = json.loads(str(state.pop("agent.stats")))
    return actions, {**state, "stats": {k: v for k, v in stats.items() if k not in TIMING}}


def both(first: Callable[[], tuple], second: Callable[[], tuple]) -> tuple[tuple, tuple]:
    """Two runs side by side (each server is its own process)."""
    results: dict[int, tuple] = {}
    threads = [
        threading.Thread(target=lambda k=k, f=f: results.__setitem__(k, f()))
        for k, f in enumerate((first, second))
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=900)
    assert set(results) == {0, 1}, "a run failed (its traceback is above)"
    return results[0], results[1]


def without_jit(value):
    """A snapshot entry with the settings' "jit" switch left out (the one setting that differs
    between the runs, on purpose)."""
    if isinstance(value, np.ndarray) and value.dtype.kind == "U":
        value = str(value)
        if value.startswith("{") and '"jit"' in value:
            return without_jit(json.loads(value))
    if isinstance(value, dict):
        return {k: without_jit(v) for k, v in value.items() if k != "jit"}
    return value


def same(a: tuple[list, dict], b: tuple[list, dict]) -> None:
    first = next((t for t, (x, y) in enumerate(zip(a[0], b[0], strict=True)) if x != y), None)
    assert first is None, f"the runs part at step {first}"
    assert a[1].keys() == b[1].keys()
    for name in a[1]:
        x, y = without_jit(a[1][name]), without_jit(b[1][name])
        if isinstance(x, np.ndarray):
            assert np.array_equal(x, y), name
        else:
            assert x == y, name


def test_interpreted_compiling_cached_and_restarted_runs_are_one_run(tmp_path: Path):
    cold, data = str(tmp_path / "cache"), str(tmp_path / "data")
    second_cold = str(tmp_path / "cache-of-the-killed-run")
    interpreted, compiling = both(
        lambda: run({"WORLDPLAN_JIT": "0"}),
        lambda: run({"WORLDPLAN_JIT": "1", "WORLDPLAN_CACHE_DIR": cold}),
    )
    assert list(Path(cold).glob("*.so")), "the cold run compiled its kernels"
    cached, restarted = both(
        lambda: run({"WORLDPLAN_JIT": "1", "WORLDPLAN_CACHE_DIR": cold}),
        lambda: run(
            {"WORLDPLAN_JIT": "1", "WORLDPLAN_CACHE_DIR": second_cold, "WORLDPLAN_DATA": data},
            kill_at=KILL_AT,
        ),
    )
    assert interpreted[1]["stats"]["steps"] == STEPS
    assert len(interpreted[1]["agent.value.phi"]) > 0, "the default agent learns J too"
    for other in (compiling, cached, restarted):
        same(interpreted, other)
