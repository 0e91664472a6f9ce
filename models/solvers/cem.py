"""The cross-entropy method over the chain (as mbrl-lib's `CEMOptimizer` and TD-MPC2 plan):
sample plans around a Gaussian, refit it to the elites, repeat; the best plan seen wins."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from worldplan.models.chain import ModelChain
from worldplan.models.solvers.base import Outcome, PlanningProblem, Rounds
from worldplan.models.solvers.population import SamplingSolver
from worldplan.models.solvers.settings import SamplingSettings


class CrossEntropy(SamplingSolver):
    """CEM: `samples` plans per iteration for `sampling_iterations` iterations; the mean
    starts at the warm start, the std at `initial_std` half ranges; the `elites` best plans
    refit both, smoothed by `momentum` (mbrl-lib's alpha). Sample 0 of each iteration is
    the current mean, so the result is never worse than the warm start."""

    def __init__(self, chain: ModelChain, config: SamplingSettings) -> None:
        super().__init__(chain, config)
        self.iterations, self.elites = config.iterations, config.elites

    def solve(self, initial: NDArray, problem: PlanningProblem) -> Outcome:
        config = self.config
        low, high = problem.low[:, None], problem.high[:, None]
        mean = initial.copy()
        std = np.broadcast_to(config.initial_std * (high - low) / 2, mean.shape).copy()
        best, best_energy = initial.copy(), np.inf
        trace, means = [], [initial]
        rounds = Rounds(self.iterations, config.time_limit)
        for _ in rounds:
            noise = self.rng.standard_normal((self.samples, *mean.shape))
            plans = np.clip(mean + std * noise, low, high)
            plans[0] = mean
            energies = self.energies(plans, problem)
            if not trace:
                trace.append(float(energies[0]))  # the warm start's energy
            order = np.argsort(energies, kind="stable")
            if energies[order[0]] < best_energy:
                best, best_energy = plans[order[0]].copy(), float(energies[order[0]])
            elite = plans[order[: self.elites]]
            alpha = config.momentum
            mean = alpha * mean + (1 - alpha) * elite.mean(axis=0)
            std = alpha * std + (1 - alpha) * elite.std(axis=0)
            trace.append(best_energy)
            means.append(mean.copy())
        best = np.asfortranarray(best)
        return Outcome(best, trace, len(trace) - 1, rounds.status, means, best_energy)
