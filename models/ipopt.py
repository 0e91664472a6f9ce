"""IPOPT over the chain of models, for comparison with gradient descent (section 2.2)."""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from models.chain import ModelChain


class IpoptSolver:
    """Minimises the chain's energy over the plan, with the action bounds as box constraints."""

    def __init__(self, chain: ModelChain, max_iterations: int, max_wall_time: float) -> None:
        arch = chain.graph.arch
        self.shape = (arch.action_dim, chain.horizon)
        fixed = [chain.x0, chain.c0, chain.theta, chain.norm, *chain.objective]
        self.sizes = [v.numel() for v in fixed]
        plan = ca.MX.sym("plan", self.shape[0] * self.shape[1])
        p = ca.MX.sym("p", sum(self.sizes))
        parts, offset = [], 0
        for symbol, size in zip(fixed, self.sizes, strict=True):
            parts.append(ca.reshape(p[offset : offset + size], *symbol.shape))
            offset += size
        x0, c0, theta, norm, *objective = parts
        energy = chain.energy(x0, c0, ca.reshape(plan, *self.shape), theta, norm, *objective)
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

    def solve(
        self,
        initial: NDArray[np.float64],
        inputs: list[NDArray[np.float64]],
        low: NDArray[np.float64],
        high: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], list[float], int, str, list[NDArray[np.float64]], float]:
        """Warm-start from `initial` (action_dim x N): (plan, energies, iterations, status,
        plans, energy of the plan), the fields of the planner's `Outcome`."""
        p = np.concatenate([np.ravel(x, order="F") for x in inputs])
        n = self.shape[1]
        try:
            solution = self.solver(
                x0=initial.ravel(order="F"), lbx=np.tile(low, n), ubx=np.tile(high, n), p=p
            )
        except RuntimeError as exc:  # IPOPT raised: keep the initial plan, report why
            start = self._energy_of(initial, inputs)
            return initial, [start], 0, f"error: {str(exc).splitlines()[0]}", [initial], start
        stats = self.solver.stats()
        plan = np.asfortranarray(np.array(solution["x"]).reshape(self.shape, order="F"))
        trace = [float(v) for v in stats.get("iterations", {}).get("obj", [])]
        final = float(solution["f"])
        if not trace or trace[-1] != final:
            trace.append(final)
        iterations = int(stats["iter_count"])
        if not np.all(np.isfinite(plan)):
            return (
                initial,
                trace,
                iterations,
                "diverged",
                [initial],
                self._energy_of(initial, inputs),
            )
        return plan, trace, iterations, str(stats["return_status"]), [initial, plan], final

    def _energy_of(self, plan: NDArray[np.float64], inputs: list[NDArray[np.float64]]) -> float:
        return float(self.energy(inputs[0], inputs[1], plan, *inputs[2:]))
