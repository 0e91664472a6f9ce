"""IPOPT over the chain of models, for comparison with gradient descent (section 2.2)."""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from worldplan.models.chain import ModelChain
from worldplan.models.solvers.base import Outcome, PlanningProblem, Solver
from worldplan.models.solvers.settings import IpoptSettings


class IpoptSolver(Solver):
    """Minimises the chain's energy over the plan, with the action bounds as box constraints;
    `iterations` is IPOPT's iteration limit and `max_wall_time` its time limit."""

    def __init__(self, chain: ModelChain, config: IpoptSettings) -> None:
        super().__init__(chain, config)
        max_iterations, max_wall_time = config.iterations, config.max_wall_time
        arch = chain.graph.arch
        self.shape = (arch.action_dim, chain.horizon)
        fixed = chain.parameters
        self.sizes = [v.numel() for v in fixed]
        plan = ca.MX.sym("plan", self.shape[0] * self.shape[1])
        p = ca.MX.sym("p", sum(self.sizes))
        parts, offset = [], 0
        for symbol, size in zip(fixed, self.sizes, strict=True):
            parts.append(ca.reshape(p[offset : offset + size], *symbol.shape))
            offset += size
        x0, c0, *rest = parts
        energy = chain.energy(x0, c0, ca.reshape(plan, *self.shape), *rest)
        options = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": max(max_iterations, 1),
            "ipopt.max_wall_time": max_wall_time,
            "ipopt.hessian_approximation": "limited-memory",
        }
        self.solver = ca.nlpsol("plan_ipopt", "ipopt", {"x": plan, "p": p, "f": energy}, options)
        self.energy = chain.energy

    def solve(self, initial: NDArray[np.float64], problem: PlanningProblem) -> Outcome:
        """Warm-start from `initial` (action_dim x N)."""
        inputs, low, high = problem.inputs(self.chain), problem.low, problem.high
        p = np.concatenate([np.ravel(x, order="F") for x in inputs])
        n = self.shape[1]
        try:
            solution = self.solver(
                x0=initial.ravel(order="F"), lbx=np.tile(low, n), ubx=np.tile(high, n), p=p
            )
        except RuntimeError as exc:  # IPOPT raised: keep the initial plan, report why
            start = self._energy_of(initial, inputs)
            return Outcome(
                initial, [start], 0, f"error: {str(exc).splitlines()[0]}", [initial], start
            )
        stats = self.solver.stats()
        plan = np.asfortranarray(np.array(solution["x"]).reshape(self.shape, order="F"))
        trace = [float(v) for v in stats.get("iterations", {}).get("obj", [])]
        final = float(solution["f"])
        if not trace or trace[-1] != final:
            trace.append(final)
        iterations = int(stats["iter_count"])
        if not np.all(np.isfinite(plan)):
            start = self._energy_of(initial, inputs)
            return Outcome(initial, trace, iterations, "diverged", [initial], start)
        clipped = np.clip(plan, low[:, None], high[:, None])  # IPOPT relaxes bounds by 1e-8
        if not np.array_equal(clipped, plan):
            plan, final = np.asfortranarray(clipped), self._energy_of(clipped, inputs)
        status = str(stats["return_status"])
        return Outcome(plan, trace, iterations, status, [initial, plan], final)

    def _energy_of(self, plan: NDArray[np.float64], inputs: list[NDArray[np.float64]]) -> float:
        return float(self.energy(inputs[0], inputs[1], plan, *inputs[2:]))
