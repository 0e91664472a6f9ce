"""The paper's experiments, the suite against TD-MPC2, and the yardsticks that bound them.

Each runs real simulators (`sims`) against the service through the client, and writes its
results and figures under runs/.

Every experiment is one module with `Args` (its settings), `args_from(flags)` (them from
`worldplan experiment`'s flags), `run(args, url)` and `summary(results)`; EXPERIMENTS names
them for the command line, which imports only the one it runs.
"""

from __future__ import annotations

import importlib
from types import ModuleType

EXPERIMENTS = {
    "pole-balancing": "pole_balancing",
    "arm-ball": "arm_ball_experiment",
    "cartpole": "cartpole_curves",
    "suite": "suite",
    "probes": "plan_probes",
}
"""`worldplan experiment NAME` -> the module under experiments/ that runs it."""


def load(name: str) -> ModuleType:
    """The module of experiment `name` (one of EXPERIMENTS)."""
    return importlib.import_module(f"worldplan.experiments.{EXPERIMENTS[name]}")
