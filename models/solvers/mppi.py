"""Model predictive path integral control over the chain (Williams et al., 2017, as in
pytorch_mppi and mbrl-lib's `MPPIOptimizer`): perturb the plan, weight each perturbation by
exp(-energy / lambda), move the plan to the weighted mean; the best plan seen wins."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from worldplan.models.chain import ModelChain
from worldplan.models.solvers.base import Outcome, PlanningProblem, Rounds
from worldplan.models.solvers.population import SamplingSolver
from worldplan.models.solvers.settings import SamplingSettings


class PathIntegral(SamplingSolver):
    """MPPI: `samples` perturbations of std `initial_std` half ranges per iteration for
    `sampling_iterations` iterations. lambda is `temperature` times the std of the
    population's energies, so that no task needs its own temperature. Sample 0 is the
    current plan unperturbed; the result is the last weighted mean or, if lower, the best
    sample seen."""

    def __init__(self, chain: ModelChain, config: SamplingSettings) -> None:
        super().__init__(chain, config)
        self.iterations = config.iterations

    def solve(self, initial: NDArray, problem: PlanningProblem) -> Outcome:
        config = self.config
        low, high = problem.low[:, None], problem.high[:, None]
        std = config.initial_std * (high - low) / 2
        mean = initial.copy()
        best, best_energy = initial.copy(), np.inf
        trace, means = [], [initial]
        rounds = Rounds(self.iterations, config.time_limit)
        for _ in rounds:
            noise = self.rng.standard_normal((self.samples, *mean.shape))
            noise[0] = 0.0
            plans = np.clip(mean + std * noise, low, high)
            energies = self.energies(plans, problem)
            if not trace:
                trace.append(float(energies[0]))
            lowest = int(np.argmin(energies))
            if energies[lowest] < best_energy:
                best, best_energy = plans[lowest].copy(), float(energies[lowest])
            finite = np.isfinite(energies)
            spread = float(np.std(energies[finite])) if finite.sum() > 1 else 0.0
            scale = config.temperature * spread if spread > 0 else 1.0
            weights = np.where(finite, np.exp(-(energies - energies[lowest]) / scale), 0.0)
            weights /= weights.sum()
            mean = np.tensordot(weights, plans, axes=1)
            trace.append(best_energy)
            means.append(mean.copy())
        final = self.energy_of(mean, problem)  # MPPI's own answer: the last weighted mean
        if final < best_energy:
            best, best_energy = mean, final
            trace[-1] = final
        status = rounds.status
        return Outcome(np.asfortranarray(best), trace, len(trace) - 1, status, means, best_energy)
