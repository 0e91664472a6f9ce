"""A drive towards unvisited states: random network distillation (RND, Burda et al. 2019).

A fixed, randomly initialised network f(s) and a predictor p(s), trained online to match f
on the states in the replay, both MLP CasADi graphs on the state normalised by the world
model's statistics. Their squared difference e(s) is small where the agent has been and
large where it has not. Every stage energy gains `weight * familiarity(s')`, familiarity =
exp(-e(s') / e_bar) with e_bar the running mean of e over the states the predictor is
trained on: towards 1 on states seen more often than most (e^-1 at the average error), 0 on
states never seen. It is bounded, so J stays >= 0, and where a sparse reward is flat
everywhere the energy still has a slope, towards where the agent has not been. The drive is
a stage cost in both places stage energies are summed: the chain's stages of a plan
(`models/chain.py`, each predicted s_tau, discounted like the objective's terms) and J's TD
targets (`models/value.py`, each observed s'), which carry it past the horizon.
"""

from __future__ import annotations

import json
from functools import cached_property

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from worldplan.models.networks import Network
from worldplan.models.optimizers import Adam
from worldplan.models.persistence import prefixed, section
from worldplan.models.sharing import owned, shared

HIDDEN_UNITS = 64
FEATURES = 16
"""RND's networks: state -> 64 tanh -> 16 features, the target's weights drawn once."""
ERROR_AVERAGE = 0.99
"""Smoothing of e_bar over the predictor's batches."""


class NoveltyGraph:
    """The symbolic e(s) = mean_k (p_k(s) - f_k(s))^2 and its gradient in p's weights."""

    def __init__(self, state_dim: int) -> None:
        self.state_dim = state_dim
        self.network = Network((state_dim, HIDDEN_UNITS, FEATURES), ("tanh", "linear"))
        self.n_weights = self.network.n_weights

    def expression(self, s, psi, chi, mean, std, tangent=None):
        """e(s) on the state normalised by (mean, std); with `tangent` (d s / d plan), also
        d e / d plan by eq. (2) through both networks' layers (the forward recursion)."""
        x = (s - mean) / std
        scaled = None if tangent is None else tangent / ca.repmat(std, 1, tangent.shape[1])
        predicted, predicted_tangents = self.network.forward(psi, x, scaled)
        target, target_tangents = self.network.forward(chi, x, scaled)
        difference = predicted[-1] - target[-1]
        error = ca.sumsqr(difference) / FEATURES
        if tangent is None:
            return error
        slope = predicted_tangents[-1] - target_tangents[-1]
        return error, 2 / FEATURES * ca.mtimes(difference.T, slope)

    @cached_property
    def instructions(self) -> int:
        """SX instructions of one e(s): what the drive adds to each stage of a chain."""
        ns, n = self.state_dim, self.n_weights
        args = [ca.SX.sym(k, size) for k, size in (("s", ns), ("psi", n), ("chi", n))]
        mean, std = ca.SX.sym("s_mean", ns), ca.SX.sym("s_std", ns)
        error = self.expression(args[0], args[1], args[2], mean, std)
        return ca.Function("novelty_error", [*args, mean, std], [error]).n_instructions()

    @owned
    def batch(self, scored: int, trained: int) -> ca.Function:
        """(psi, chi, s_mean, s_std, S1 (ns x scored), S (ns x trained)) -> errors e (1 x
        scored) of S1, and the mean e over S with its gradient in the predictor's psi."""
        ns = self.state_dim
        psi, chi = ca.SX.sym("psi", self.n_weights), ca.SX.sym("chi", self.n_weights)
        mean, std, s = ca.SX.sym("s_mean", ns), ca.SX.sym("s_std", ns), ca.SX.sym("s", ns)
        error = self.expression(s, psi, chi, mean, std)
        args = [psi, chi, mean, std, s]
        score = ca.Function("novelty_error", args, [error]).expand()
        learn = ca.Function("novelty_learn", args, [error, ca.gradient(error, psi)]).expand()
        names = ["psi", "chi", "s_mean", "s_std"]
        fixed = [ca.MX.sym(n, *x.shape) for n, x in zip(names, args[:4], strict=True)]
        S1, S = ca.MX.sym("S1", ns, scored), ca.MX.sym("S", ns, trained)
        errors = score.map(scored, "serial")(*fixed, S1)
        trained_errors, grads = learn.map(trained, "serial")(*fixed, S)
        return ca.Function(
            f"novelty_x{scored}_x{trained}",
            [*fixed, S1, S],
            [errors, ca.sum2(trained_errors) / trained, ca.sum2(grads) / trained],
            [*names, "S1", "S"],
            ["errors", "loss", "grad"],
        )


@shared
def novelty_graph(state_dim: int) -> NoveltyGraph:
    """The shared RND graph for a state size."""
    return NoveltyGraph(state_dim)


class Novelty:
    """RND for one agent: the fixed target's weights, the predictor's, Adam's moments, e_bar."""

    def __init__(self, state_dim: int, learning_rate: float, rng: np.random.Generator) -> None:
        self.graph = novelty_graph(state_dim)
        self.chi = self.graph.network.initial_weights(rng)
        self.psi = self.graph.network.initial_weights(rng)
        self.optimizer = Adam(self.graph.n_weights, learning_rate)
        self.mean_error: float | None = None
        """e_bar: the running mean of e over the states trained on."""

    def familiarity(
        self, kernel, norm_s, next_states, states, learn: bool = True
    ) -> NDArray[np.float64] | None:
        """exp(-e / e_bar) of `next_states` (ns x K) by `kernel` (`NoveltyGraph.batch`), and
        with `learn` one Adam step of the predictor on `states` (ns x B); None if a number was
        not finite (nothing is changed then)."""
        kernel.set_named(
            {
                "psi": self.psi,
                "chi": self.chi,
                "s_mean": norm_s[0],
                "s_std": norm_s[1],
                "S1": next_states,
                "S": states,
            }
        )
        kernel.trigger()
        out = kernel.index_out
        errors, loss = kernel.outputs[out["errors"]], float(kernel.outputs[out["loss"]][0, 0])
        if not (np.all(np.isfinite(errors)) and np.isfinite(loss)):
            return None
        if not learn:
            return np.exp(-errors / max(self.mean_error or loss, 1e-12))
        if not self.optimizer.step(self.psi, kernel.outputs[out["grad"]].ravel()):
            return None
        average = loss if self.mean_error is None else self.mean_error
        self.mean_error = ERROR_AVERAGE * average + (1 - ERROR_AVERAGE) * loss
        return np.exp(-errors / max(self.mean_error, 1e-12))

    def state_dict(self) -> dict[str, NDArray]:
        """Both networks' weights, Adam's moments and e_bar."""
        state = {
            "chi": self.chi.copy(),
            "psi": self.psi.copy(),
            "mean_error": np.array(json.dumps(self.mean_error)),
        }
        state.update(prefixed("opt.", self.optimizer.state_dict()))
        return state

    def load_state_dict(self, state: dict[str, NDArray]) -> None:
        """Restore what `state_dict` returned."""
        self.chi = np.array(state["chi"], dtype=np.float64)
        self.psi = np.array(state["psi"], dtype=np.float64)
        self.mean_error = json.loads(str(state["mean_error"]))
        self.optimizer.load_state_dict(section(state, "opt."))
