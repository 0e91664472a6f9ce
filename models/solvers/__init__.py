"""Plan solvers behind one seam (`Solver.solve(initial, problem) -> Outcome`), chosen by name.

Each is a file: `descent` (the paper's gradient descent, fixed or Adam steps), `ipopt` (for
comparison), `cem` and `mppi` (sampling), and `refined` (either sampler, then the descent).
"""

from __future__ import annotations

from worldplan.models.solvers.base import Outcome, PlanningProblem, Solver
from worldplan.models.solvers.cem import CrossEntropy
from worldplan.models.solvers.descent import GradientDescent
from worldplan.models.solvers.ipopt import IpoptSolver
from worldplan.models.solvers.mppi import PathIntegral
from worldplan.models.solvers.refined import Refined
from worldplan.models.solvers.settings import DescentSettings, IpoptSettings, SamplingSettings

SOLVERS: dict[str, type[Solver]] = {
    "gradient": GradientDescent,
    "ipopt": IpoptSolver,
    "cem": CrossEntropy,
    "mppi": PathIntegral,
    "cem+gradient": Refined,
    "mppi+gradient": Refined,
}
"""Each name's solver; "SAMPLER+gradient" is the sampler refined by the descent."""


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
    if name.endswith("+gradient"):
        sampler = SOLVERS[name.removesuffix("+gradient")]
        return Refined(chain, sampler, sampling, descent)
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
