"""A sampler refined by the paper's descent (GradCEM / CEM-GD in the literature, and MPPI
before the descent as TD-MPC2's planner with a gradient step): a small population finds the
basin, the gradient through the chain finds its floor."""

from __future__ import annotations

from numpy.typing import NDArray

from worldplan.models.chain import ModelChain
from worldplan.models.kernel import Kernel
from worldplan.models.solvers.base import TIME_LIMIT, Outcome, PlanningProblem, Solver
from worldplan.models.solvers.descent import GradientDescent
from worldplan.models.solvers.population import SamplingSolver
from worldplan.models.solvers.settings import DescentSettings, SamplingSettings


class Refined(Solver):
    """`sampler` (`CrossEntropy` or `PathIntegral`, with the small defaults of
    `planner.SAMPLING_DEFAULTS`), then `GradientDescent` (the configured step rule and
    `iterations`) from the sampler's plan; the lower of the two wins."""

    def __init__(
        self,
        chain: ModelChain,
        sampler: type[SamplingSolver],
        sampling: SamplingSettings,
        descent: DescentSettings,
    ) -> None:
        super().__init__(chain, descent)
        self.sampling = sampler(chain, sampling)
        self.descent = GradientDescent(chain, descent)

    @property
    def kernels(self) -> tuple[Kernel, ...]:
        return (*self.sampling.kernels, *self.descent.kernels)

    def solve(self, initial: NDArray, problem: PlanningProblem) -> Outcome:
        sampled = self.sampling.solve(initial, problem)
        start, start_energy, trace = sampled.actions, sampled.energy, sampled.energies
        if sampled.status == TIME_LIMIT:  # no time left to refine
            return sampled
        refined = self.descent.solve(start, problem)
        energies = trace + refined.energies[1:]
        if refined.energy <= start_energy:
            plan, energy, predictions = refined.actions, refined.energy, refined.predictions
        else:
            plan, energy, predictions = start, start_energy, None
        iterations = sampled.iterations + refined.iterations
        return Outcome(
            plan,
            energies,
            iterations,
            refined.status,
            sampled.plans + refined.plans[1:],
            energy,
            predictions,
        )

    def state_dict(self) -> dict:
        """The sampler's generator state."""
        return self.sampling.state_dict()

    def load_state_dict(self, state: dict) -> None:
        """Restore what `state_dict` returned."""
        self.sampling.load_state_dict(state)
