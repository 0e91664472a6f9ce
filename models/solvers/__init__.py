"""Plan solvers behind one seam (`Solver.solve(initial, problem) -> Outcome`), chosen by name.

Each is a file: `descent` (the paper's gradient descent, fixed or Adam steps), `ipopt` (for
comparison), `cem` and `mppi` (sampling), and `cem_gradient` (CEM refined by the descent).
"""

from __future__ import annotations

from models.solvers.base import Outcome, Problem, Solver
from models.solvers.cem import CrossEntropy
from models.solvers.cem_gradient import CrossEntropyGradient
from models.solvers.descent import GradientDescent
from models.solvers.ipopt import IpoptSolver
from models.solvers.mppi import PathIntegral

SOLVERS: dict[str, type[Solver]] = {
    "gradient": GradientDescent,
    "ipopt": IpoptSolver,
    "cem": CrossEntropy,
    "mppi": PathIntegral,
    "cem+gradient": CrossEntropyGradient,
}


def make_solver(chain, config) -> Solver:
    """The solver `config.solver` names, over `chain`."""
    return SOLVERS[config.solver](chain, config)


__all__ = ["SOLVERS", "Outcome", "Problem", "Solver", "make_solver"]
