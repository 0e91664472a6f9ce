"""CEM refined by the paper's descent (GradCEM / CEM-GD in the literature): a small
population finds the basin, the gradient through the chain finds its floor."""

from __future__ import annotations

from numpy.typing import NDArray

from worldplan.models.chain import ModelChain
from worldplan.models.kernel import Kernel
from worldplan.models.solvers.base import TIME_LIMIT, Outcome, PlanningProblem, Solver
from worldplan.models.solvers.cem import CrossEntropy
from worldplan.models.solvers.descent import GradientDescent
from worldplan.models.solvers.settings import DescentSettings, SamplingSettings


class CrossEntropyGradient(Solver):
    """`CrossEntropy` with its own smaller defaults, then `GradientDescent` (the configured
    step rule and `iterations`) from CEM's best plan; the lower of the two wins."""

    def __init__(
        self, chain: ModelChain, sampling: SamplingSettings, descent: DescentSettings
    ) -> None:
        super().__init__(chain, descent)
        self.sampling = CrossEntropy(chain, sampling)
        self.descent = GradientDescent(chain, descent)

    @property
    def kernels(self) -> tuple[Kernel, ...]:
        return (*self.sampling.kernels, *self.descent.kernels)

    def solve(self, initial: NDArray, problem: PlanningProblem) -> Outcome:
        start, start_energy, trace, means, status = self.sampling.search(initial, problem)
        if status == TIME_LIMIT:  # no time left to refine
            return Outcome(start, trace, len(trace) - 1, status, means, start_energy)
        refined = self.descent.solve(start, problem)
        energies = trace + refined.energies[1:]
        if refined.energy <= start_energy:
            plan, energy, predictions = refined.actions, refined.energy, refined.predictions
        else:
            plan, energy, predictions = start, start_energy, None
        iterations = len(trace) - 1 + refined.iterations
        return Outcome(
            plan,
            energies,
            iterations,
            refined.status,
            means + refined.plans[1:],
            energy,
            predictions,
        )

    def state_dict(self) -> dict:
        """The sampler's generator state."""
        return self.sampling.state_dict()

    def load_state_dict(self, state: dict) -> None:
        """Restore what `state_dict` returned."""
        self.sampling.load_state_dict(state)
