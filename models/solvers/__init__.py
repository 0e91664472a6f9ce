"""Plan solvers behind one seam (`Solver.solve(initial, problem) -> Outcome`), chosen by name.

Each is a file: `descent` (the paper's gradient descent, fixed or Adam steps), `ipopt` (for
comparison), `cem` and `mppi` (sampling), and `cem_gradient` (CEM refined by the descent).
"""

from __future__ import annotations

from models.solvers.base import Outcome, PlanningProblem, Solver
from models.solvers.cem import CrossEntropy
from models.solvers.cem_gradient import CrossEntropyGradient
from models.solvers.descent import GradientDescent
from models.solvers.ipopt import IpoptSolver
from models.solvers.mppi import PathIntegral
from models.solvers.settings import DescentSettings, IpoptSettings, SamplingSettings

SOLVERS: dict[str, type[Solver]] = {
    "gradient": GradientDescent,
    "ipopt": IpoptSolver,
    "cem": CrossEntropy,
    "mppi": PathIntegral,
    "cem+gradient": CrossEntropyGradient,
}


def make_solver(
    name: str,
    chain,
    descent: DescentSettings,
    sampling: SamplingSettings,
    ipopt: IpoptSettings,
) -> Solver:
    """The solver `name` (one of SOLVERS) over `chain`, given the settings it takes."""
    if name == "gradient":
        return GradientDescent(chain, descent)
    if name == "ipopt":
        return IpoptSolver(chain, ipopt)
    if name == "cem+gradient":
        return CrossEntropyGradient(chain, sampling, descent)
    return SOLVERS[name](chain, sampling)


__all__ = [
    "SOLVERS",
    "DescentSettings",
    "IpoptSettings",
    "Outcome",
    "PlanningProblem",
    "SamplingSettings",
    "Solver",
    "make_solver",
]
