"""The chain of N model copies (section 2.2, Fig. 2) and the gradient of eq. (3) through it.

Every Function here takes the same leading inputs: the current state x0, the context c0,
the plan U (action_dim x N, one column per stage), the weights theta and the normalisation
vector norm; energies also take the objective arrays [reinf', G, C, targets, W] (see
`Objective.arrays`). The gradient comes either by reverse mode (backpropagation through the
chain) or by the forward recursion of eqs. (1), (2) and (4).
"""

from __future__ import annotations

from functools import cache, cached_property

import casadi as ca

from models.model_graph import ModelGraph, expanded

MODES = ("reverse", "forward")
EXPAND_LIMIT = 400_000
"""Functions estimated to need more SX instructions than this stay MX graphs (which loop
over the stages instead of unrolling them, so they compile in seconds at any size)."""


class ModelChain:
    """Rollout, energy and gradients for plans of `horizon` stages through one model graph."""

    def __init__(self, graph: ModelGraph, horizon: int, max_terms: int) -> None:
        self.graph, self.horizon, self.max_terms = graph, horizon, max_terms
        arch = graph.arch
        ns, na, nr, nc = arch.dims
        n = horizon
        self.x0, self.c0 = ca.MX.sym("x0", ns), ca.MX.sym("c0", nc)
        self.U = ca.MX.sym("U", na, n)
        self.theta, self.norm = (
            ca.MX.sym("theta", graph.n_weights),
            ca.MX.sym("norm", arch.norm_dim),
        )
        self.objective = [
            ca.MX.sym("reinf_target", nr),
            ca.MX.sym("G", nr, n),
            ca.MX.sym("C", ns, max_terms),
            ca.MX.sym("targets", max_terms),
            ca.MX.sym("W", max_terms, n),
        ]
        self.model_inputs = [self.x0, self.c0, self.U, self.theta, self.norm]
        self.inputs = self.model_inputs + self.objective
        self.input_names = [
            "x0",
            "c0",
            "U",
            "theta",
            "norm",
            "reinf_target",
            "G",
            "C",
            "targets",
            "W",
        ]

        self._S, self._R, self._contexts = self._rollout_expressions()

    # Each Function is built on first use and, unless too large, expanded to an SX graph:
    # for networks of this size CasADi's scalar virtual machine and its generated C beat MX.

    def estimated_instructions(self, what: str) -> int:
        """Rough SX size of "rollout", "reverse" or "forward" for this chain."""
        graph, n = self.graph, self.horizon
        if what == "forward":
            return graph.tangent_step(n * graph.arch.action_dim).n_instructions() * n
        return graph.step.n_instructions() * n * (3 if what == "reverse" else 1)

    def _finish(self, function: ca.Function, what: str) -> ca.Function:
        return expanded(function) if self.estimated_instructions(what) <= EXPAND_LIMIT else function

    @cached_property
    def rollout(self) -> ca.Function:
        """(x0, c0, U, theta, norm) -> predicted states S, reinforcements R, contexts."""
        rollout = ca.Function(
            "rollout",
            self.model_inputs,
            [self._S, self._R, self._contexts],
            self.input_names[:5],
            ["S", "R", "contexts"],
        )
        return expanded(rollout)

    @cached_property
    def energy(self) -> ca.Function:
        """(x0, c0, U, theta, norm, objective...) -> E, eq. (3) plus state terms."""
        energy = self.energy_expression(self._S, self._R)
        energy = ca.Function("energy", self.inputs, [energy], self.input_names, ["E"])
        return self._finish(energy, "rollout")

    @cached_property
    def gradients(self) -> dict[str, ca.Function]:
        """Energy and dE/dU by "reverse" mode and by the "forward" recursion of eq. (4)."""
        energy = self.energy_expression(self._S, self._R)
        reverse = [energy, ca.gradient(energy, self.U)]
        return {
            mode: self._finish(
                ca.Function(
                    f"energy_{mode}", self.inputs, outputs, self.input_names, ["E", "dE_dU"]
                ),
                mode,
            )
            for mode, outputs in (("reverse", reverse), ("forward", self._forward_gradient()))
        }

    @cached_property
    def first_action_effect(self) -> ca.Function:
        """(x0, c0, U, theta, norm) -> max_i,k |xi_i,1^k(tau)| for each stage tau."""
        effect = ca.Function(
            "first_action_effect",
            self.model_inputs,
            [self._first_action_effect()],
            self.input_names[:5],
            ["effect"],
        )
        return expanded(effect)

    def _rollout_expressions(self) -> tuple[ca.MX, ca.MX, ca.MX]:
        """Predicted states S (ns x N), reinforcements R (nr x N), contexts: Fig. 2."""
        graph = self.graph
        s, a, c = (
            ca.SX.sym(k, n)
            for k, n in (
                ("s", graph.arch.state_dim),
                ("a", graph.arch.action_dim),
                ("c", graph.arch.context_dim),
            )
        )
        theta, norm = ca.SX.sym("theta", graph.n_weights), ca.SX.sym("norm", graph.arch.norm_dim)
        s1, r, c1 = graph.step(s, a, c, theta, norm)
        # mapaccum feeds its first inputs back: order (s, c) first.
        copy = ca.Function("model_copy", [s, c, a, theta, norm], [s1, c1, r])
        S, contexts, R = copy.mapaccum("chain", self.horizon, 2)(
            self.x0, self.c0, self.U, self.theta, self.norm
        )
        return S, R, contexts

    def energy_expression(self, S: ca.MX, R: ca.MX) -> ca.MX:
        """Eq. (3) plus the state terms: 1/2 sum G (reinf' - R)^2 + sum W (C' S - targets)^2."""
        target, G, C, targets, W = self.objective
        n = self.horizon
        reinforcement = 0.5 * ca.sum1(ca.sum2(G * (ca.repmat(target, 1, n) - R) ** 2))
        state = ca.sum1(ca.sum2(W * (ca.mtimes(C.T, S) - ca.repmat(targets, 1, n)) ** 2))
        return reinforcement + state

    def _tangent_chain(self, width: int, selection: ca.DM) -> list[ca.MX]:
        """Propagate xi (eq. 1) forward through the chain by the cases of eq. (2).

        `selection` (na x N*width) holds, per stage tau, d action(tau) / d(differentiated
        actions): the delta_ij delta_s,tau case. State and context inputs take the tangents
        of the preceding copy's outputs; the first copy's are zero.
        """
        graph, arch = self.graph, self.graph.arch
        ns, na, nc = arch.state_dim, arch.action_dim, arch.context_dim
        step = graph.tangent_step(width)
        s, a, c = ca.SX.sym("s", ns), ca.SX.sym("a", na), ca.SX.sym("c", nc)
        xs, xa, xc = (
            ca.SX.sym("Xs", ns, width),
            ca.SX.sym("Xa", na, width),
            ca.SX.sym("Xc", nc, width),
        )
        theta, norm = ca.SX.sym("theta", graph.n_weights), ca.SX.sym("norm", arch.norm_dim)
        s1, r, c1, xs1, xr, xc1 = step(s, a, c, theta, norm, xs, xa, xc)
        copy = ca.Function(
            "tangent_copy", [s, c, xs, xc, a, xa, theta, norm], [s1, c1, xs1, xc1, r, xr]
        )
        zero_s, zero_c = ca.MX.zeros(ns, width), ca.MX.zeros(nc, width)
        return copy.mapaccum("tangent_chain", self.horizon, 4)(
            self.x0, self.c0, zero_s, zero_c, self.U, selection, self.theta, self.norm
        )

    def _forward_gradient(self) -> list[ca.MX]:
        """Energy and zeta_is = dE/d action_i(s) by eq. (4), from the forward tangents."""
        na, n = self.graph.arch.action_dim, self.horizon
        width = na * n
        selection = ca.DM.zeros(na, n * width)
        for tau in range(n):
            selection[:, tau * width + tau * na : tau * width + (tau + 1) * na] = ca.DM.eye(na)
        S, _, XS, _, R, XR = self._tangent_chain(width, selection)
        target, G, C, targets, W = self.objective
        reinforcement_residual = G * (R - ca.repmat(target, 1, n))  # -g_k (reinf'_k - act_k)
        state_residual = 2 * W * (ca.mtimes(C.T, S) - ca.repmat(targets, 1, n))
        zeta = ca.MX.zeros(1, width)
        for tau in range(n):  # eq. (4): sum over tau >= s; xi(tau) is 0 for later actions
            block = slice(tau * width, (tau + 1) * width)
            zeta += ca.mtimes(reinforcement_residual[:, tau].T, XR[:, block])
            zeta += ca.mtimes(ca.mtimes(state_residual[:, tau].T, C.T), XS[:, block])
        return [self.energy_expression(S, R), ca.reshape(zeta, na, n)]

    def _first_action_effect(self) -> ca.MX:
        """max_i,k |xi_i,1^k(tau)| per stage: the first action's effect on each prediction."""
        na, n = self.graph.arch.action_dim, self.horizon
        selection = ca.DM.zeros(na, n * na)
        selection[:, :na] = ca.DM.eye(na)
        *_, XR = self._tangent_chain(na, selection)
        return ca.horzcat(*[ca.mmax(ca.fabs(XR[:, t * na : (t + 1) * na])) for t in range(n)])

    def descent(self, mode: str, iterations: int | None = None) -> ca.Function:
        """Projected gradient steps U <- clip(U - eta(tau) dE/dU, low, high) (section 2.2).

        With `iterations` None: one step, (U, x0, c0, theta, norm, objective..., eta, low,
        high) -> (U_next, E), E being the energy of U. With a number: that many steps fused
        into one Function, returning every plan (na x N*iterations), the energy of the
        initial plan and after each step (1 x iterations+1), the plan of lowest energy (the
        first of equals) and its rollout through the weights `theta_predict` (an extra last
        input). The fused Function loops over the one-step Function rather than unrolling
        it: its compiled code stays small enough to remain in the processor's caches between
        plans (measured: a small plan took 72 us unrolled against 56 us looped).
        """
        return _descent(self, mode, iterations)


@cache
def _descent(chain: ModelChain, mode: str, iterations: int | None) -> ca.Function:
    na, n = chain.graph.arch.action_dim, chain.horizon
    eta, low, high = ca.MX.sym("eta", 1, n), ca.MX.sym("low", na), ca.MX.sym("high", na)
    others = [chain.x0, chain.c0, chain.theta, chain.norm, *chain.objective]
    names = ["U", *[name for name in chain.input_names if name != "U"], "eta", "low", "high"]
    if iterations is None:
        energy, grad = chain.gradients[mode](chain.x0, chain.c0, chain.U, *others[2:])
        stepped = chain.U - ca.repmat(eta, na, 1) * grad
        projected = ca.fmin(ca.fmax(stepped, ca.repmat(low, 1, n)), ca.repmat(high, 1, n))
        single = ca.Function(
            f"descent_{mode}",
            [chain.U, *others, eta, low, high],
            [projected, energy],
            names,
            ["U_next", "E"],
        )
        return chain._finish(single, mode)
    # Each step also keeps the lowest-energy plan so far (the first of equals; a NaN
    # energy never wins), so the best plan's rollout needs no second call.
    best, lowest = ca.MX.sym("best", na, n), ca.MX.sym("lowest")
    stepped, energy = _descent(chain, mode, None)(chain.U, *others, eta, low, high)
    better = energy < lowest
    step = ca.Function(
        f"descent_{mode}_keeping_best",
        [chain.U, best, lowest, *others, eta, low, high],
        [stepped, ca.if_else(better, chain.U, best), ca.if_else(better, energy, lowest), energy],
    )
    plans, bests, lowests, energies = step.mapaccum("descent_steps", iterations, 3)(
        chain.U, chain.U, ca.inf, *others, eta, low, high
    )
    final = plans[:, -n:]
    # The final plan's energy from the same rollout Function as the prediction below: one
    # compiled body called twice keeps the kernel's code small (it must stay in the caches).
    final_S, final_R, _ = chain.rollout(chain.x0, chain.c0, final, chain.theta, chain.norm)
    final_energy = chain.energy_expression(final_S, final_R)
    better = final_energy < lowests[-1]
    chosen = ca.if_else(better, final, bests[:, -n:])
    theta_predict = ca.MX.sym("theta_predict", chain.graph.n_weights)
    S, R, contexts = chain.rollout(chain.x0, chain.c0, chosen, theta_predict, chain.norm)
    fused = ca.Function(
        f"descent_{mode}_x{iterations}",
        [chain.U, *others, eta, low, high, theta_predict],
        [plans, ca.horzcat(energies, final_energy), chosen, S, R, contexts],
        [*names, "theta_predict"],
        ["plans", "energies", "best", "S", "R", "contexts"],
    )
    return fused


@cache
def model_chain(graph: ModelGraph, horizon: int, max_terms: int) -> ModelChain:
    """The shared chain for a graph, horizon and number of state terms."""
    return ModelChain(graph, horizon, max_terms)
