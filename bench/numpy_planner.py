"""The planner written out in plain numpy, with hand-written backpropagation: the reference
that `worldplan bench engine` measures the CasADi planner against.

Same network (an MLP world model with normalisation and delta prediction), same energy
(eq. 3 plus state terms), same projected gradient descent with per-stage step sizes.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from worldplan.models import Planner


class NumpyPlanner:
    """Projected gradient descent through the chain, by numpy and the chain rule."""

    def __init__(self, planner: Planner) -> None:
        model = planner.model
        arch = model.graph.arch
        if arch.context_dim or arch.binary_reinforcement or not arch.predict_delta:
            raise ValueError("the numpy reference covers feed-forward delta models only")
        self.ns, self.na = arch.state_dim, arch.action_dim
        network = model.graph.network
        self.layers = []
        for k, (n_in, n_out) in enumerate(zip(network.sizes[:-1], network.sizes[1:], strict=True)):
            start = network.offsets[k]
            w = model.theta[start : start + n_out * n_in].reshape(n_out, n_in, order="F")
            b = model.theta[start + n_out * n_in : network.offsets[k + 1]]
            self.layers.append((w, b))
        parts = model.graph.split_norm(model.norm_vector())
        self.s_mean, self.s_std, self.a_mean, self.a_std = parts[:4]
        self.y_mean, self.y_std, self.r_mean, self.r_std = parts[4:]
        arrays = planner._arrays_for(planner.config.horizon, planner.value_ready)
        if np.any(arrays["reinf_delta"]):
            raise ValueError("reinforcement_loss='pseudo_huber': the reference has the square only")
        self.target, self.g, self.c, self.targets, self.w = (
            arrays[name] for name in ("reinf_target", "G", "C", "targets", "W")
        )
        self.eta = getattr(planner.solver, "eta", None)  # the descent's eta(tau)
        self.low, self.high = planner.low, planner.high
        self.iterations = planner.config.iterations

    def energy_and_gradient(
        self, x0: NDArray[np.float64], plan: NDArray[np.float64]
    ) -> tuple[float, NDArray[np.float64]]:
        """Energy of `plan` (N x na) and its gradient by backpropagation through the chain."""
        s, tapes, energy = x0, [], 0.0
        d_states, d_outs_r = [], []
        for tau, a in enumerate(plan):
            x = np.concatenate([(s - self.s_mean) / self.s_std, (a - self.a_mean) / self.a_std])
            activations = [x]
            for w, b in self.layers[:-1]:
                activations.append(np.tanh(w @ activations[-1] + b))
            w, b = self.layers[-1]
            out = w @ activations[-1] + b
            s = s + out[: self.ns] * self.y_std + self.y_mean
            r = out[self.ns :] * self.r_std + self.r_mean
            state_residual = self.c.T @ s - self.targets
            energy += 0.5 * np.sum(self.g[:, tau] * (self.target - r) ** 2)
            energy += np.sum(self.w[:, tau] * state_residual**2)
            d_states.append(self.c @ (2 * self.w[:, tau] * state_residual))
            d_outs_r.append(-self.g[:, tau] * (self.target - r) * self.r_std)
            tapes.append(activations)
        grad = np.zeros_like(plan)
        d_next = np.zeros(self.ns)  # dE/ds(tau) flowing back from later stages
        for tau in range(len(plan) - 1, -1, -1):
            d_s = d_next + d_states[tau]
            delta = np.concatenate([d_s * self.y_std, d_outs_r[tau]])
            activations = tapes[tau]
            w, _ = self.layers[-1]
            d_in = w.T @ delta
            for k in range(len(self.layers) - 2, -1, -1):
                d_net = d_in * (1 - activations[k + 1] ** 2)
                d_in = self.layers[k][0].T @ d_net
            grad[tau] = d_in[self.ns :] / self.a_std
            d_next = d_s + d_in[: self.ns] / self.s_std  # s' = s + y: identity path
        return energy, grad

    def plan(self, x0: NDArray[np.float64], initial: NDArray[np.float64]):
        """Fixed-iteration descent; returns the lowest-energy plan and the energy trace."""
        plan, trace = initial.copy(), []
        best, best_energy = plan, np.inf
        for k in range(self.iterations + 1):
            energy, grad = self.energy_and_gradient(x0, plan)
            trace.append(energy)
            if energy < best_energy:
                best, best_energy = plan, energy
            if k < self.iterations:
                plan = np.clip(plan - self.eta[:, None] * grad, self.low, self.high)
        return best, trace
