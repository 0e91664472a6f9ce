"""The energies of a whole population of plans in one compiled call: the chain's energy
`Function.map`ped over the plans (a loop in the generated C, not in Python)."""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from worldplan.models.chain import ModelChain
from worldplan.models.kernel import Kernel
from worldplan.models.sharing import owned
from worldplan.models.solvers.base import PlanningKernel, PlanningProblem, Solver
from worldplan.models.solvers.settings import SamplingSettings


@owned
def population_energy(chain: ModelChain, size: int) -> ca.Function:
    """(x0, c0, U of size plans side by side: na x N*size, theta, norm, objective...) ->
    the energy of each plan (1 x size), eq. (3) plus the state terms."""
    mapped = chain.energy.map(size, "serial")
    symbols = [  # only U is a population; the other inputs are shared by every plan
        ca.MX.sym(name, x.shape[0], x.shape[1] * (size if name == "U" else 1))
        for name, x in zip(chain.input_names, chain.inputs, strict=True)
    ]
    return ca.Function(f"energies_x{size}", symbols, [mapped(*symbols)], chain.input_names, ["E"])


class SamplingSolver(Solver):
    """What sampling solvers share: a seeded generator, the population kernel, the bounds."""

    def __init__(self, chain: ModelChain, config: SamplingSettings) -> None:
        super().__init__(chain, config)
        self.samples = samples = config.samples
        self.rng = np.random.default_rng(config.seed)
        self.population = PlanningKernel(population_energy(chain, samples), config.jit)
        self.single = PlanningKernel(chain.energy, config.jit)

    @property
    def kernels(self) -> tuple[Kernel, ...]:
        return (self.population, self.single)

    def energy_of(self, plan: NDArray[np.float64], problem: PlanningProblem) -> float:
        """Energy of one plan (action_dim x N); inf when not finite."""
        kernel = self.single
        kernel.bind(problem, plan)
        kernel.trigger()
        energy = float(kernel.outputs[kernel.index_out["E"]][0, 0])
        return energy if np.isfinite(energy) else np.inf

    def energies(self, plans: NDArray[np.float64], problem: PlanningProblem) -> NDArray[np.float64]:
        """Energy of each of `samples` plans, given as (samples, action_dim, N)."""
        kernel = self.population
        kernel.bind(problem, np.concatenate(plans, axis=1))  # na x N*samples
        kernel.trigger()
        energies = kernel.outputs[kernel.index_out["E"]].ravel().copy()
        energies[~np.isfinite(energies)] = np.inf  # NaN never wins
        return energies

    def state_dict(self) -> dict[str, str]:
        """The generator's state, so that a restored agent samples the same plans."""
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        """Restore what `state_dict` returned."""
        self.rng.bit_generator.state = state["rng"]
