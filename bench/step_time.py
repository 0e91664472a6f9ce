"""`worldplan bench step-time`: the step-time model of `service.step_time` against steps.

Each case runs in a child process of its own (so that its peak memory is its own): build
the agent as the service would on its slowest path (the interpreted graph, `jit` off),
step it 60 times on random states, then time 15 more steps. The table gives the model's
prediction, the measured median step and their ratio (below 1: the cap is conservative),
creation time and peak memory. The last cases lie near the cap (a
predicted second).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from worldplan.bench.report import print_table, write_json

CASES: dict[str, dict] = {
    "default (state 5, action 1)": {"state_dim": 5, "action_dim": 1},
    "default, cheetah size (17, 6)": {"state_dim": 17, "action_dim": 6},
    "hidden 128, N 32": {
        "state_dim": 5,
        "action_dim": 1,
        "model": {"hidden_sizes": [128]},
        "planner": {"horizon": 32},
    },
    "cem 500 x 5, N 8": {
        "state_dim": 5,
        "action_dim": 1,
        "planner": {"solver": "cem", "horizon": 8},
    },
    "near the cap: hidden 256 x 256, N 12": {
        "state_dim": 8,
        "action_dim": 2,
        "model": {"hidden_sizes": [256, 256], "updates_per_transition": 1},
        "planner": {"horizon": 12, "iterations": 10},
    },
    "near the cap: hidden 32, N 128, 200 it.": {
        "state_dim": 5,
        "action_dim": 1,
        "model": {"hidden_sizes": [32], "updates_per_transition": 1},
        "planner": {"horizon": 128, "iterations": 200},
    },
    "near the cap: elman 128, window 16, batch 48": {
        "state_dim": 8,
        "action_dim": 2,
        "model": {
            "kind": "elman",
            "hidden_sizes": [128],
            "window": 16,
            "batch_size": 48,
            "updates_per_transition": 1,
        },
        "planner": {"horizon": 16},
    },
}

CHILD = """
import json, resource, statistics, sys, time
import numpy as np
from worldplan.models.agent import Agent
from worldplan.service.schemas import AgentCreate
body = json.loads(sys.argv[1])
request = AgentCreate(**body)
core = request.to_core(jit=False)
predicted = request.step_time(core.model.architecture, core.planner)
started = time.perf_counter()
agent = Agent("bench", core)
created = time.perf_counter() - started
rng = np.random.default_rng(0)
n = body["state_dim"]
times, finite = [], True
for k in range(75):
    state = rng.normal(size=n).tolist()
    started = time.perf_counter()
    result = agent.step(state, None if k == 0 else [float(rng.uniform())], False)
    agent.train_pending()
    times.append(time.perf_counter() - started)
    numbers = np.concatenate([np.ravel(result.energies), np.ravel(result.actions)])
    finite = finite and bool(np.isfinite(numbers).all())
print(json.dumps({
    "predicted_s": predicted.total,
    "predicted_parts": predicted.parts(),
    "step_p50_s": statistics.median(times[60:]),
    "created_s": created,
    "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    "finite": finite,
}))
"""


def measure(body: dict) -> dict:
    """One case in a child process: prediction, median step, creation time, peak memory."""
    done = subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps(body)],
        capture_output=True,
        text=True,
        check=True,
        timeout=900,
    )
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result["ratio"] = result["step_p50_s"] / result["predicted_s"]
    return result


def main(output: Path) -> None:
    """Measure every case, print the table, write the JSON."""
    rows = []
    for name, body in CASES.items():
        row = {"case": name, "body": body, **measure(body)}
        rows.append(row)
        print(f"{name}: {row['step_p50_s'] * 1e3:.1f} ms", file=sys.stderr)
    print_table(
        "Step time, interpreted (the slowest path): the model's prediction against the median",
        [
            {
                **row,
                "predicted ms": row["predicted_s"] * 1e3,
                "measured ms": row["step_p50_s"] * 1e3,
                "measured / predicted": row["ratio"],
                "created s": row["created_s"],
                "peak MB": row["peak_mb"],
            }
            for row in rows
        ],
        ["case", "predicted ms", "measured ms", "measured / predicted", "created s", "peak MB"],
    )
    write_json(output, {"cases": rows})
