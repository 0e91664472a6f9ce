"""`worldplan bench store`: what durable agents cost in disk and in recovery time.

The small agent of `worldplan bench service` (state 5, action 1), its kernels compiled,
steps 100,999 times through the durable registry on a real SQLite file (WAL, synchronous
NORMAL, the default snapshot every 1,000 logged requests), fed a damped point mass. It
reports the store's size as it grows, the snapshot's size beside the replay it holds, and
the time a new registry takes to bring the agent back (as after a crash: no shutdown
snapshot, so it loads the latest snapshot and replays the log after it). A second agent
with snapshots off shows what replaying a whole log costs per step.

Then agents on demand: a store of STORED agents (the same agent under new ids), a real
`worldplan serve` on it, the seconds until /healthz answers, and the server's resident
memory after IN_USE of them have each stepped IN_USE_STEPS times over HTTP (the others stay
in the store). The bound named for it is MEMORY_BOUND_MIB.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from worldplan.bench.report import print_table, write_json
from worldplan.bench.service import AGENT
from worldplan.client import LocalServer, PlannerClient
from worldplan.service.registry import DurableRegistry, new_id
from worldplan.service.schemas import AgentCreate
from worldplan.service.store import FILE_NAME, SqliteStore, encode_state

STEPS = int(os.environ.get("WORLDPLAN_BENCH_STORE_STEPS", 100_000))
CHECKPOINTS = tuple(sorted({STEPS // 10, STEPS // 2, STEPS}))
SNAPSHOT_EVERY = 1000
"""The service's default."""
FULL_LOG = 10_000
"""Steps of the agent without snapshots, whose whole log a recovery replays."""
STORED, IN_USE, IN_USE_STEPS = 1000, 10, 200
HEALTHZ_TARGET_SECONDS = 5.0
MEMORY_BOUND_MIB = 512
"""The server's resident memory with IN_USE agents loaded, whatever the store holds: the
process with its libraries (about 300 MiB) and each loaded agent's replay and graphs."""


def _build(request: dict):
    return AgentCreate.model_validate(request).to_core(jit=True)


def _registry(folder: Path, every: int) -> DurableRegistry:
    registry = DurableRegistry(4, lambda: SqliteStore(folder), _build, snapshot_every=every)
    registry.open()
    return registry


def _drive(agent, steps: int, on_step=None) -> None:
    rng = np.random.default_rng(0)
    state = rng.normal(size=5)
    reinforcement = None
    for t in range(1, steps + 1):
        with agent.lock:
            result = agent.step(state.tolist(), reinforcement, False, truncated=t % 1000 == 0)
        if result is None:
            state, reinforcement = rng.normal(size=5), None
        else:
            push = np.zeros(5)
            push[1] = result.action[0]
            state = 0.95 * state + 0.05 * push + 0.01 * rng.normal(size=5)
            reinforcement = [float(np.exp(-np.sum(state**2)))]
        if on_step is not None:
            on_step(t)


def _on_demand(folder: Path, request: dict) -> dict:
    """STORED agents in a store, a server on it: how soon it answers, and its memory while
    IN_USE of them step."""
    registry = _registry(folder, every=SNAPSHOT_EVERY)
    registry.stored_limit = STORED
    first = registry.create(_build(request), request)
    state = encode_state(first.state_dict())
    for _ in range(STORED - 1):  # the same agent under new ids: what a rebuild reads
        registry.store.add_agent(new_id(), request, state)
    registry.close()
    server = LocalServer(env={"WORLDPLAN_DATA": str(folder), "WORLDPLAN_MAX_AGENTS": str(STORED)})
    start = time.perf_counter()
    url = server.start()
    healthz = time.perf_counter() - start
    try:
        with PlannerClient(url) as client:
            listed = [agent["agent_id"] for agent in client.list_agents()]
            rng = np.random.default_rng(0)
            for agent_id in listed[:IN_USE]:
                reinforcement = None
                for _ in range(IN_USE_STEPS):
                    client.step(agent_id, rng.normal(size=5).tolist(), reinforcement)
                    reinforcement = float(rng.uniform())
            loaded = sum(agent["loaded"] for agent in client.list_agents())
        resident = _resident_mib(server.pid)
    finally:
        server.stop()
    return {
        "stored_agents": len(listed),
        "healthz_seconds": healthz,
        "healthz_target_met": healthz < HEALTHZ_TARGET_SECONDS,
        "loaded_agents": loaded,
        "server_resident_mib": resident,
        "memory_bound_mib": MEMORY_BOUND_MIB,
        "memory_bound_met": resident <= MEMORY_BOUND_MIB,
    }


def _resident_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for process {pid}")


def _bytes(folder: Path) -> int:
    return sum(f.stat().st_size for f in folder.glob(FILE_NAME + "*"))


def _default_log(folder: Path, request: dict) -> tuple[list, dict, float]:
    """The default agent stepped to just before a snapshot is due (so that recovery replays
    the longest log it can): the store's growth on the way, the snapshot's size against the
    replay's, and the seconds a new registry takes to bring the agent back."""
    registry = _registry(folder, every=SNAPSHOT_EVERY)
    agent = registry.create(_build(request), request)
    agent.wait_compiled()
    growth, started = [], time.perf_counter()

    def checkpoint(t: int) -> None:
        if t in CHECKPOINTS:
            growth.append(
                {
                    "steps": t,
                    "file_bytes": _bytes(folder),
                    "pages_in_use_bytes": registry.store.size_bytes(),
                    "seconds": time.perf_counter() - started,
                }
            )

    _drive(agent, STEPS + SNAPSHOT_EVERY - 1, checkpoint)
    stored = registry.store.agent(agent.id)
    replay = sum(v.nbytes for k, v in agent.state_dict().items() if k.startswith("model.replay"))
    sizes = {
        "snapshot_bytes": len(stored.state),
        "replay_bytes_in_memory": replay,
        "log_entries_after_snapshot": len(stored.log),
    }
    start = time.perf_counter()
    # no close(): the registry is opened again as after a crash
    again = _registry(folder, every=SNAPSHOT_EVERY).get(agent.id)
    recovery = time.perf_counter() - start
    assert again.stats.steps == agent.stats.steps
    return growth, sizes, recovery


def main(output: Path) -> dict:
    """Run the benchmark, print the tables, write JSON to `output`."""
    request = AgentCreate.model_validate(AGENT).model_dump()
    with tempfile.TemporaryDirectory() as tmp:
        growth, sizes, default_recovery = _default_log(Path(tmp) / "default", request)
        full = Path(tmp) / "full-log"
        registry = _registry(full, every=10**9)
        unsnapshotted = registry.create(_build(request), request)
        unsnapshotted.wait_compiled()
        _drive(unsnapshotted, FULL_LOG)
        start = time.perf_counter()
        _registry(full, every=10**9).get(unsnapshotted.id)
        full_recovery = time.perf_counter() - start
        on_demand = _on_demand(Path(tmp) / "many", request)
    recovery = [
        {
            "case": f"{STEPS + SNAPSHOT_EVERY - 1:,} steps, snapshot every 1,000 (the default)",
            "replayed_steps": sizes["log_entries_after_snapshot"],
            "seconds": default_recovery,
            "target_met": default_recovery < 10,
        },
        {
            "case": f"{FULL_LOG:,} steps, no snapshot: the whole log replayed",
            "replayed_steps": FULL_LOG,
            "seconds": full_recovery,
            "target_met": None,
        },
    ]
    print_table("Store size as the agent steps", growth, list(growth[0]))
    print_table("The latest snapshot against the replay it holds", [sizes], list(sizes))
    print_table("Recovery (a new registry on the file)", recovery, list(recovery[0]))
    print_table(
        f"Agents on demand: {STORED:,} stored, {IN_USE} stepped over HTTP",
        [on_demand],
        list(on_demand),
    )
    result = {
        "agent": AGENT,
        "growth": growth,
        "snapshot": sizes,
        "recovery": recovery,
        "on_demand": on_demand,
    }
    write_json(output, result)
    print(f"wrote {output}")
    return result
