"""The chain of N model copies (section 2.2, Fig. 2) and the gradient of eq. (3) through it.

Every Function here takes the same leading inputs: the current state x0, the context c0,
the plan U (action_dim x N, one column per stage), the weights theta and the normalisation
vector norm; energies also take the objective arrays [reinf', G, C, targets, W, delta] (see
`Objective.arrays`) and, for a chain closed by a cost-to-go, J's weights phi and the factor
value_scale on J(s_N) (`models/value.py`), and for a chain with the drive towards unvisited
states, RND's weights psi and chi, the gain 1 / e_bar and the per-stage weights
novelty_weights of familiarity(s_tau) (`models/novelty.py`). The gradient comes either by
reverse mode (backpropagation through the chain) or by the forward recursion of eqs. (1),
(2) and (4).
"""

from __future__ import annotations

from functools import cached_property

import casadi as ca

from worldplan.models import validation as check
from worldplan.models.model_graph import ModelGraph, expanded
from worldplan.models.novelty import NoveltyGraph
from worldplan.models.objective import reinforcement_energy, reinforcement_slope
from worldplan.models.sharing import owned, shared
from worldplan.models.value import ValueGraph

MODES = ("reverse", "forward")
EXPAND_LIMIT = 400_000
"""Functions estimated to need more SX instructions than this stay MX graphs (which loop
over the stages instead of unrolling them, so they compile in seconds at any size)."""


class ModelChain:
    """Rollout, energy and gradients for plans of `horizon` stages through one model graph,
    closed by a learned cost-to-go J(s_N) when `value` is given."""

    def __init__(
        self,
        graph: ModelGraph,
        horizon: int,
        max_terms: int,
        value: ValueGraph | None = None,
        novelty: NoveltyGraph | None = None,
    ) -> None:
        self.graph, self.horizon, self.max_terms, self.value = graph, horizon, max_terms, value
        self.novelty = novelty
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
            ca.MX.sym("reinf_delta", nr),
        ]
        self.value_inputs = (
            [] if value is None else [ca.MX.sym("phi", value.n_weights), ca.MX.sym("value_scale")]
        )
        """J's weights and the factor value_weight * gamma^N / (1 - gamma) on net(s_N)."""
        novelty_names = ["psi", "chi", "novelty_gain", "novelty_weights"]
        self.novelty_inputs = (
            []
            if novelty is None
            else [
                ca.MX.sym("psi", novelty.n_weights),
                ca.MX.sym("chi", novelty.n_weights),
                ca.MX.sym("novelty_gain"),
                ca.MX.sym("novelty_weights", 1, n),
            ]
        )
        """RND's predictor and target weights, 1 / e_bar and each stage's weight of
        familiarity(s_tau) = exp(-e(s_tau) / e_bar)."""
        self.model_inputs = [self.x0, self.c0, self.U, self.theta, self.norm]
        self.parameters = [self.x0, self.c0, self.theta, self.norm, *self.objective]
        self.parameters += self.value_inputs + self.novelty_inputs
        """Every input but the plan U, in the order of `inputs` without U."""
        self.inputs = self.model_inputs + self.objective + self.value_inputs + self.novelty_inputs
        self.input_names = ["x0", "c0", "U", "theta", "norm", "reinf_target", "G", "C"]
        self.input_names += ["targets", "W", "reinf_delta"]
        self.input_names += ["phi", "value_scale"] if value else []
        self.input_names += novelty_names if novelty else []

        self._S, self._R, self._contexts = self._rollout_expressions()

    # Each Function is built on first use and, unless too large, expanded to an SX graph:
    # for networks of this size CasADi's scalar virtual machine and its generated C beat MX.

    def estimated_instructions(self, what: str) -> int:
        """Rough SX size of "rollout", "reverse" or "forward" for this chain, the novelty
        drive's networks at every stage included."""
        graph, n, width = self.graph, self.horizon, self.horizon * self.graph.arch.action_dim
        drive = 0 if self.novelty is None else self.novelty.instructions  # per stage
        if what == "forward":  # the drive's tangents: about one e(s) per plan component
            return (graph.tangent_step(width).n_instructions() + drive * (1 + width)) * n
        return (graph.step.n_instructions() + drive) * n * (3 if what == "reverse" else 1)

    def finish(self, function: ca.Function, what: str) -> ca.Function:
        """`function` expanded to SX, unless `what` ("rollout", "reverse", "forward") makes
        it too large to unroll."""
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
        return self.finish(rollout, "rollout")

    @cached_property
    def energy(self) -> ca.Function:
        """(x0, c0, U, theta, norm, objective...) -> E, eq. (3) plus state terms."""
        energy = self.energy_expression(self._S, self._R)
        energy = ca.Function("energy", self.inputs, [energy], self.input_names, ["E"])
        return self.finish(energy, "rollout")

    @owned
    def gradient(self, mode: str) -> ca.Function:
        """Energy and dE/dU by "reverse" mode or by the "forward" recursion of eq. (4), built
        on first use (an agent needs only one)."""
        check.choice("mode", mode, MODES)
        energy = self.energy_expression(self._S, self._R)
        outputs = (
            [energy, ca.gradient(energy, self.U)] if mode == "reverse" else self._forward_gradient()
        )
        function = ca.Function(
            f"energy_{mode}", self.inputs, outputs, self.input_names, ["E", "dE_dU"]
        )
        return self.finish(function, mode)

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
        return self.finish(effect, "forward")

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
        S, contexts, R = self._chained(
            copy, 2, [self.x0, self.c0, self.U, self.theta, self.norm], "rollout"
        )
        return S, R, contexts

    def energy_expression(self, S: ca.MX, R: ca.MX) -> ca.MX:
        """Eq. (3) plus the state terms: 1/2 sum G (reinf' - R)^2 (or the pseudo-Huber loss,
        `models/objective.py`) + sum W (C' S - targets)^2, plus the cost-to-go value_scale *
        net(s_N) when the chain has a value network, plus sum_tau novelty_weights_tau
        familiarity(s_tau) when it has the novelty drive."""
        target, G, C, targets, W, delta = self.objective
        n = self.horizon
        reinforcement = ca.sum2(
            reinforcement_energy(ca.repmat(target, 1, n), R, G, ca.repmat(delta, 1, n))
        )
        state = ca.sum1(ca.sum2(W * (ca.mtimes(C.T, S) - ca.repmat(targets, 1, n)) ** 2))
        energy = reinforcement + state
        s_mean, s_std = self.graph.split_norm(self.norm)[:2]
        if self.value is not None:
            phi, scale = self.value_inputs
            energy += scale * self.value.expression(S[:, -1], phi, s_mean, s_std)
        if self.novelty is not None:
            psi, chi, gain, weights = self.novelty_inputs
            for tau in range(n):
                error = self.novelty.expression(S[:, tau], psi, chi, s_mean, s_std)
                energy += weights[tau] * ca.exp(-gain * error)
        return energy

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
        return self._chained(
            copy,
            4,
            [self.x0, self.c0, zero_s, zero_c, self.U, selection, self.theta, self.norm],
            "forward",
        )

    def _chained(self, copy: ca.Function, carried: int, args: list, what: str) -> list[ca.MX]:
        """N copies of `copy` in a chain (Fig. 2): its first `carried` inputs take the previous
        copy's first outputs, the per-stage inputs are split into N column blocks, the rest
        are shared; every output comes back with the N stages side by side. A mapaccum where
        the chain will be expanded to SX; past EXPAND_LIMIT, a loop of N calls, because
        CasADi takes seconds to build a mapaccum of a large SX copy (12 s at N = 128 for
        hidden 256, against 0.01 s for the loop)."""
        n = self.horizon
        if self.estimated_instructions(what) <= EXPAND_LIMIT:
            return copy.mapaccum(f"{copy.name()}_chain", n, carried)(*args)
        state, outputs = list(args[:carried]), [[] for _ in range(copy.n_out())]
        for tau in range(n):
            stage = [
                arg[:, tau * width : (tau + 1) * width] if arg.size2() == n * width else arg
                for arg, width in (
                    (arg, copy.size2_in(k)) for k, arg in enumerate(args[carried:], carried)
                )
            ]
            results = copy(*state, *stage)
            state = results[:carried]
            for collected, result in zip(outputs, results, strict=True):
                collected.append(result)
        return [ca.horzcat(*collected) for collected in outputs]

    def _forward_gradient(self) -> list[ca.MX]:
        """Energy and zeta_is = dE/d action_i(s) by eq. (4), from the forward tangents."""
        na, n = self.graph.arch.action_dim, self.horizon
        width = na * n
        selection = ca.DM.zeros(na, n * width)
        for tau in range(n):
            selection[:, tau * width + tau * na : tau * width + (tau + 1) * na] = ca.DM.eye(na)
        S, _, XS, _, R, XR = self._tangent_chain(width, selection)
        target, G, C, targets, W, delta = self.objective
        # dE / d act_k: -g_k (reinf'_k - act_k) for eq. (3)'s square
        reinforcement_residual = reinforcement_slope(
            ca.repmat(target, 1, n), R, G, ca.repmat(delta, 1, n)
        )
        state_residual = 2 * W * (ca.mtimes(C.T, S) - ca.repmat(targets, 1, n))
        zeta = ca.MX.zeros(1, width)
        for tau in range(n):  # eq. (4): sum over tau >= s; xi(tau) is 0 for later actions
            block = slice(tau * width, (tau + 1) * width)
            zeta += ca.mtimes(reinforcement_residual[:, tau].T, XR[:, block])
            zeta += ca.mtimes(ca.mtimes(state_residual[:, tau].T, C.T), XS[:, block])
        if self.value is not None:  # the cost-to-go: eq. (2) on through J's own layers
            phi, scale = self.value_inputs
            s_mean, s_std = self.graph.split_norm(self.norm)[:2]
            last = XS[:, (n - 1) * width : n * width]
            _, tangent = self.value.expression(S[:, -1], phi, s_mean, s_std, last)
            zeta += scale * tangent
        if self.novelty is not None:  # and through RND's two networks at every stage
            psi, chi, gain, weights = self.novelty_inputs
            s_mean, s_std = self.graph.split_norm(self.norm)[:2]
            for tau in range(n):
                block = XS[:, tau * width : (tau + 1) * width]
                error, tangent = self.novelty.expression(S[:, tau], psi, chi, s_mean, s_std, block)
                zeta -= weights[tau] * gain * ca.exp(-gain * error) * tangent
        return [self.energy_expression(S, R), ca.reshape(zeta, na, n)]

    def _first_action_effect(self) -> ca.MX:
        """max_i,k |xi_i,1^k(tau)| per stage: the first action's effect on each prediction."""
        na, n = self.graph.arch.action_dim, self.horizon
        selection = ca.DM.zeros(na, n * na)
        selection[:, :na] = ca.DM.eye(na)
        *_, XR = self._tangent_chain(na, selection)
        return ca.horzcat(*[ca.mmax(ca.fabs(XR[:, t * na : (t + 1) * na])) for t in range(n)])


@shared
def model_chain(
    graph: ModelGraph,
    horizon: int,
    max_terms: int,
    value: ValueGraph | None = None,
    novelty: NoveltyGraph | None = None,
) -> ModelChain:
    """The shared chain for a graph, horizon, number of state terms, value network and
    novelty drive."""
    return ModelChain(graph, horizon, max_terms, value, novelty)
