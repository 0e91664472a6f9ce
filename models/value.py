"""The learned cost-to-go J(s) that closes the chain of models.

J estimates the discounted sum of future stage energies of the current objective: the
eq. (3) term on the observed reinforcement plus the objective's state terms on the observed
next state. The planner adds `weight * discount^N * J(s_N)` to the chain's energy, so a
short plan sees past its horizon, and weights stage tau by gamma^(tau - 1), so that the energy
is the discounted sum that J continues; with the weight 0 (or before J is ready) the energy
is the paper's. J is an MLP CasADi graph on the state normalised by the world model's statistics;
its weights are a Function input, learned online by one-step TD from the world model's
replay against a slowly updated target copy (Polyak averaging, as in DDPG and TD-MPC2).

The network works in units of the average stage cost: J(s) = net(s) / (1 - discount), so
the TD target of a transition is (1 - discount) c + discount net_target(s'), and c itself
where the transition ended its episode (an absorbing state that keeps costing c: a failure
stays a failure). An episode that ends by a time limit is not terminal.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from worldplan.models import validation as check
from worldplan.models.errors import InvalidArgument
from worldplan.models.kernel import Kernel
from worldplan.models.networks import ACTIVATIONS, Network, logistic
from worldplan.models.novelty import Novelty
from worldplan.models.objective import reinforcement_energy
from worldplan.models.optimizers import Adam, guarded_step
from worldplan.models.persistence import prefixed, section
from worldplan.models.replay import ReplayBuffer, columns
from worldplan.models.sharing import owned, shared

MAX_VALUE_UNITS = 1024
MAX_MODEL_ACTIONS = 64
MAX_HEADS = 8
"""Networks J's ensemble may hold (`ValueConfig.heads`)."""


BACKUP_ACTIONS = ("uniform", "experience")
"""Where J's backup actions come from (`ValueConfig.backup_actions`)."""


REFIT_CHUNK = 100
"""TD steps of a re-fit between checks that a newer objective has not superseded it."""


@dataclass(frozen=True, slots=True)
class ValueConfig:
    """Shape and learning settings of the cost-to-go network."""

    hidden_sizes: tuple[int, ...] = (64,)
    """Units per hidden layer (one layer of 64: a TD step of batch 64 costs about 2.5 world
    model steps; two layers of 64 cost 15x more, `worldplan bench engine`)."""
    activation: str = "tanh"
    """Hidden-unit nonlinearity ("square" holds a quadratic form exactly)."""
    nonnegative: bool = True
    """Softplus on J's output: J >= 0, as every stage energy is."""
    discount: float = 0.99
    """gamma: weight of the stage energy k steps ahead is gamma^k (0.99: about 100 steps, 1-2 s
    of the suite's tasks; against 0.95 the suite at 20,000 steps scored higher on six of its
    eight tasks, three seeds each, where a flat reward needs a cost-to-go that sees the goal
    from afar; lower on cartpole balance; docs/notebook.md)."""
    weight: float = 1.0
    """value_weight: the chain's energy gains value_weight * gamma^N * J(s_N); 0 switches
    the cost-to-go off (the paper's planner)."""
    learning_rate: float = 3e-3
    """Adam step size."""
    batch_size: int = 64
    """Replay transitions per TD step."""
    updates_per_transition: int = 4
    """TD steps per new transition."""
    target_rate: float = 0.01
    """tau of the target copy: phi_target <- (1 - tau) phi_target + tau phi after each step."""
    n_step: int = 5
    """Transitions summed before the target copy bootstraps (1: one-step TD); an episode's
    end cuts the sum short (bootstrapping there after a time limit)."""
    min_transitions: int = 256
    """TD steps taken before the planner uses J."""
    refit_steps: int = 5000
    """TD steps of the re-fit from the replay when the objective is swapped."""
    novelty_weight: float = 0.0
    """beta of the drive towards unvisited states: every stage energy, the chain's and those
    of J's TD targets, gains beta * familiarity(s') in [0, beta], from random network
    distillation (`models/novelty.py`); 0 switches it off."""
    novelty_learning_rate: float = 1e-3
    """Adam step size of the RND predictor (one step per TD step, on the TD batch's states)."""
    initial_cost: float | None = None
    """J's value before its first TD step, in average stage costs and the same at every
    state (the output layer's weights zero and its bias set; at least 0.001 with
    `nonnegative`, as a softplus never reaches 0): 0 starts J optimistic, at the cheapest
    stage cost, so that the plan favours states J has not learned yet; None keeps the random
    draw (about 0.69 at normal states)."""
    model_actions: int = 0
    """K: actions drawn per replay state (uniform within the action bounds) for a one-step
    backup through the world model. The TD target becomes the lowest of the observed n-step
    target and, for each drawn action a, (1 - gamma) c(f(s, a)) + gamma net_target(f(s, a)),
    c the stage energy of the model's predicted next state and reinforcement: a Bellman
    optimality backup, so that J estimates the cost-to-go of acting well from s rather than
    that of the behaviour that filled the replay (which, from a start the agent never
    solved, is the cost of failing). Needs a feed-forward world model without
    `observe_change` (no context); 0: the observed target alone."""
    backup_margin: float = 0.0
    """m: a drawn action's backup lowers the target only by what it gains beyond m, in
    average stage costs: the target is min(observed, min_a backup(a) + m). Against the low
    bias of a minimum over K noisy estimates where the actions differ by less than J's
    error; 0: none."""
    backup_actions: str = "uniform"
    """Where the K backup actions of each replay state come from: "uniform" draws them
    within the action bounds; "experience" makes the first of them the experience network's
    proposal at that state (the others uniform), so that the backups follow the policy that
    proposes the plans, as TD-MPC2's value bootstraps through its policy. Needs the
    experience network; until it is ready, every action is drawn."""
    heads: int = 1
    """Networks in J's ensemble, each of `hidden_sizes` with its own initial draw: the plan
    uses their mean, and every TD target bootstraps from the highest of their target copies
    (a pessimistic cost-to-go, as TD-MPC2 bootstraps from the lowest of its Q heads); each
    head learns the same batches. 1: one network."""
    seed: int = 0
    """Seed of initialisation and sampling."""
    jit: bool = True
    """Compile the value and TD Functions to C in the background."""

    def __post_init__(self) -> None:
        if not isinstance(self.hidden_sizes, tuple) or not 1 <= len(self.hidden_sizes) <= 4:
            raise InvalidArgument("hidden_sizes", self.hidden_sizes, "must be 1 to 4 sizes")
        for size in self.hidden_sizes:
            check.positive_int("hidden_sizes", size, maximum=MAX_VALUE_UNITS)
        check.choice("activation", self.activation, tuple(ACTIVATIONS))
        check.finite_float("discount", self.discount, low=0.0, high=0.9999)
        check.finite_float("weight", self.weight, low=0.0, high=1e6)
        check.finite_float("learning_rate", self.learning_rate, low=0.0, high=10.0)
        check.positive_int("batch_size", self.batch_size, maximum=4096)
        check.positive_int("updates_per_transition", self.updates_per_transition, maximum=100)
        check.finite_float("target_rate", self.target_rate, low=1e-6, high=1.0)
        check.positive_int("n_step", self.n_step, maximum=64)
        check.non_negative_int("min_transitions", self.min_transitions)
        check.positive_int("refit_steps", self.refit_steps, maximum=1_000_000)
        check.finite_float("novelty_weight", self.novelty_weight, low=0.0, high=1e6)
        check.finite_float("novelty_learning_rate", self.novelty_learning_rate, low=0.0, high=10.0)
        if self.initial_cost is not None:
            check.finite_float("initial_cost", self.initial_cost, low=0.0, high=1e6)
        check.non_negative_int("model_actions", self.model_actions)
        if self.model_actions > MAX_MODEL_ACTIONS:
            raise InvalidArgument(
                "model_actions", self.model_actions, f"must be at most {MAX_MODEL_ACTIONS}"
            )
        check.finite_float("backup_margin", self.backup_margin, low=0.0, high=1e6)
        check.choice("backup_actions", self.backup_actions, BACKUP_ACTIONS)
        check.positive_int("heads", self.heads, maximum=MAX_HEADS)
        check.non_negative_int("seed", self.seed)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data."""
        return asdict(self)


class ValueGraph:
    """The symbolic J: `value` (s, phi, s_mean, s_std) -> net(s), and the TD loss."""

    def __init__(
        self,
        state_dim: int,
        hidden_sizes: tuple[int, ...],
        activation: str,
        nonnegative: bool,
        heads: int = 1,
    ) -> None:
        self.state_dim, self.nonnegative, self.heads = state_dim, nonnegative, heads
        hidden = (activation,) * len(hidden_sizes)
        self.network = Network((state_dim, *hidden_sizes, 1), (*hidden, "linear"))
        """One head's network; phi holds `heads` of them, one after another."""
        self.n_weights = heads * self.network.n_weights
        s, phi = ca.SX.sym("s", state_dim), ca.SX.sym("phi", self.n_weights)
        mean, std = ca.SX.sym("s_mean", state_dim), ca.SX.sym("s_std", state_dim)
        self.value = ca.Function(
            "value",
            [s, phi, mean, std],
            [self.expression(s, phi, mean, std)],
            ["s", "phi", "s_mean", "s_std"],
            ["J"],
        )

    def expression(self, s, phi, mean, std, tangent=None):
        """net(s): J(s) in units of the average stage cost, i.e. (1 - gamma) J(s); softplus
        of the last layer when `nonnegative` (stage energies are never negative, so neither
        is J, and a planner cannot steer into states where a fitted J dips below 0).

        With `tangent` (d s / d plan), also returns d net / d plan by eq. (2) through J's
        layers: the forward recursion carried on past the chain's last state. With several
        `heads`, their mean (and its tangent)."""
        if self.heads == 1:
            return self._head(s, phi, mean, std, tangent)
        parts = [self._head(s, w, mean, std, tangent) for w in self._split(phi)]
        if tangent is None:
            return sum(parts) / self.heads
        return sum(p[0] for p in parts) / self.heads, sum(p[1] for p in parts) / self.heads

    def pessimistic(self, s, phi, mean, std):
        """The highest of the heads' net(s) (with one head, net(s)): what TD targets
        bootstrap from."""
        if self.heads == 1:
            return self._head(s, phi, mean, std)
        values = [self._head(s, w, mean, std) for w in self._split(phi)]
        highest = values[0]
        for value in values[1:]:
            highest = ca.fmax(highest, value)
        return highest

    def _split(self, phi) -> list:
        n = self.network.n_weights
        return [phi[h * n : (h + 1) * n] for h in range(self.heads)]

    def _head(self, s, phi, mean, std, tangent=None):
        """One network's net(s), with phi its weights alone."""
        scaled = None if tangent is None else tangent / ca.repmat(std, 1, tangent.shape[1])
        acts, tangents = self.network.forward(phi, (s - mean) / std, scaled)
        out = ca.log1p(ca.exp(acts[-1])) if self.nonnegative else acts[-1]
        if tangent is None:
            return out
        slope = logistic(acts[-1]) if self.nonnegative else 1
        return out, slope * tangents[-1]

    @owned
    def td_loss(
        self,
        batch_size: int,
        reinforcement_dim: int,
        max_terms: int,
        n_step: int = 1,
        step: ca.Function | None = None,
        model_actions: int = 0,
        margin: float = 0.0,
    ) -> ca.Function:
        """Mean squared n-step TD error of a batch and its gradient in phi.

        Inputs: phi, phi_target, s_mean, s_std, S (state_dim x B), S1 (state_dim x n*B: each
        sample's n next states), R (nr x n*B), done and valid (1 x n*B: absorbing, and still
        in the sample's episode), explore (1 x n*B: the novelty drive's cost of each next
        state, added to its stage energy), the stage arrays reinf_target, g (nr), C (ns x M),
        targets, w (M), and gamma. In net units nu = (1 - gamma) J, the target is
        sum_k gamma^k (1 - gamma) c_k + gamma^m nu_target(s_m), cut at the window's last
        valid transition m; an absorbing transition k ends it with gamma^k c_k.

        With the world model's `step` (s, a, c, theta, norm) -> (s', r, c') and K =
        `model_actions` > 0, also theta, norm and A (na x K*B: each sample's drawn actions):
        unless the window's first transition was absorbing, the target is the lowest of that
        and of each drawn action's (1 - gamma) c(f(s, a)) + gamma nu_target(f(s, a)),
        each backup raised by `margin` before the comparison.
        """
        one, model_inputs = self._td_error(
            reinforcement_dim, max_terms, n_step, step, model_actions, margin
        )
        b, n = batch_size, n_step
        shared_names = SHARED_INPUTS[: 4 + len(model_inputs[:2])]
        names = BATCH_INPUTS[: 6 + len(model_inputs[2:])]
        sizes = {one.name_in(i): one.size_in(i) for i in range(one.n_in())}
        columns = {"S": b, "A": model_actions * b}  # the others: n next transitions each
        shared = [ca.MX.sym(name, *sizes[name]) for name in shared_names]
        batch = [ca.MX.sym(name, sizes[name][0], columns.get(name, n * b)) for name in names]
        stage = [ca.MX.sym(name, *sizes[name]) for name in STAGE_INPUTS]
        # The batch is a loop over the compiled one-sample graph (no reverse mode through
        # the loop itself): expanding the whole batch took a minute to build.
        errors, grads, *halves = one.map(b, "serial")(*shared, *batch, *stage)
        loss = ca.sum2(halves[0]) / b if halves else 0.5 * ca.sumsqr(errors) / b
        gradient = ca.sum2(grads) / b
        function = ca.Function(
            f"td_loss_x{b}_n{n}"
            + (f"_k{model_actions}" if model_inputs else "")
            + ("_margin" if model_inputs and margin else ""),
            [*shared, *batch, *stage],
            [loss, gradient, errors],
            [*shared_names, *names, *STAGE_INPUTS],
            ["loss", "grad", "errors"],
        )
        return function

    def _td_error(
        self,
        reinforcement_dim: int,
        max_terms: int,
        n_step: int,
        step: ca.Function | None,
        model_actions: int,
        margin: float,
    ) -> tuple[ca.Function, list[ca.SX]]:
        """One sample's TD error and the gradient of its half square in phi (`td_loss`'s
        target, for one sample), and the world model's inputs it takes (theta, norm, A;
        none without backups)."""
        ns, nr, m, n = self.state_dim, reinforcement_dim, max_terms, n_step
        phi, phi_target = ca.SX.sym("phi", self.n_weights), ca.SX.sym("phi_target", self.n_weights)
        mean, std = ca.SX.sym("s_mean", ns), ca.SX.sym("s_std", ns)
        s, s1, r = ca.SX.sym("s", ns), ca.SX.sym("s1", ns, n), ca.SX.sym("r", nr, n)
        done, valid = ca.SX.sym("done", 1, n), ca.SX.sym("valid", 1, n)
        explore = ca.SX.sym("explore", 1, n)
        target, g, C, targets, w, delta = stage_symbols(ns, nr, m)
        gamma = ca.SX.sym("gamma")
        td_target, alive, discount = 0, 1, 1
        bootstrap_weight, bootstrap_state = 0, ca.SX.zeros(ns)
        for k in range(n):
            live = alive * valid[k]
            cost = stage_energy(s1[:, k], r[:, k], target, g, C, targets, w, delta) + explore[k]
            td_target += live * discount * (done[k] * cost + (1 - done[k]) * (1 - gamma) * cost)
            last = live * (1 - done[k]) * (1 - (valid[k + 1] if k + 1 < n else 0))
            bootstrap_weight += last * discount * gamma
            bootstrap_state += last * s1[:, k]
            alive, discount = live * (1 - done[k]), discount * gamma
        nu_target = self.pessimistic(bootstrap_state, phi_target, mean, std)
        td_target += bootstrap_weight * nu_target
        model_inputs: list[ca.SX] = []
        if step is not None and model_actions > 0:  # one-step optimality backups
            stage = (target, g, C, targets, w, delta)
            backed, model_inputs = self._backups(td_target, s, step, model_actions, stage)
            td_target = done[0] * td_target + (1 - done[0]) * backed(
                phi_target, mean, std, gamma, margin
            )
        error, half_square = self._error(s, phi, mean, std, td_target)
        inputs = [phi, phi_target, mean, std, *model_inputs[:2], s, s1, r, done, valid, explore]
        inputs += [*model_inputs[2:], target, g, C, targets, w, delta, gamma]
        names = [*SHARED_INPUTS[: 4 + len(model_inputs[:2])]]
        names += [*BATCH_INPUTS[: 6 + len(model_inputs[2:])], *STAGE_INPUTS]
        outputs, output_names = [error, ca.gradient(half_square, phi)], ["error", "grad"]
        if self.heads > 1:  # the loss is the heads' half squares, not the mean error's
            outputs, output_names = [*outputs, half_square], [*output_names, "half_square"]
        one = ca.Function("td_error", inputs, outputs, names, output_names).expand(
            "td_error", {"cse": True}
        )
        return one, model_inputs

    def _backups(self, td_target, s, step: ca.Function, model_actions: int, stage: tuple):
        """The one-step optimality backups through the world model `step` from `s`: a
        function of (phi_target, mean, std, gamma, margin) giving the lowest of `td_target`
        and each backup plus the margin, and the model's inputs it adds (theta, norm, A)."""
        theta, norm = ca.SX.sym("theta", step.size1_in(3)), ca.SX.sym("norm", step.size1_in(4))
        actions = ca.SX.sym("A", step.size1_in(1), model_actions)

        def backed(phi_target, mean, std, gamma, margin):
            lowest = td_target
            for j in range(model_actions):
                s_next, r_next, _ = step(s, actions[:, j], ca.SX(0, 1), theta, norm)
                cost = stage_energy(s_next, r_next, *stage)
                nu_next = self.pessimistic(s_next, phi_target, mean, std)
                lowest = ca.fmin(lowest, (1 - gamma) * cost + gamma * nu_next + margin)
            return lowest

        return backed, [theta, norm, actions]

    def _error(self, s, phi, mean, std, td_target) -> tuple:
        """J's error against `td_target` and its half square (with heads: the mean head's
        error, and the sum of every head's half square, each head learning the target)."""
        if self.heads == 1:
            error = self.expression(s, phi, mean, std) - td_target
            return error, 0.5 * error**2
        errors = [self._head(s, w, mean, std) - td_target for w in self._split(phi)]
        return sum(errors) / self.heads, 0.5 * sum(e**2 for e in errors)

    @owned
    def td_steps(self, count: int, loss: ca.Function) -> ca.Function:
        """`count` TD steps in one Function: each the TD `loss` (a `td_loss`) on its own
        batch, an Adam step (refused where the loss is not finite or the gradient
        overflows, as `Optimizer.step` refuses) and the target copy's move
        phi_target + tau (phi - phi_target) after a step taken.

        Inputs: phi, phi_target, Adam's state opt.m, opt.v, opt.t, its settings, tau,
        the loss's other inputs with count batches side by side (step k's are the k-th
        block of columns) and active (1 x count: 0 skips a step). Outputs the new phi,
        phi_target and state (`_next`), each step's loss and taken (1 where taken)."""
        n = self.n_weights
        phi, phi_target = ca.MX.sym("phi", n), ca.MX.sym("phi_target", n)
        state_in = [ca.MX.sym(f"opt.{name}", 1 if name == "t" else n) for name in Adam.STATE]
        settings, tau = ca.MX.sym("settings", Adam(1, 0.0).settings().size), ca.MX.sym("tau")
        names = [loss.name_in(i) for i in range(2, loss.n_in())]
        batched = set(BATCH_INPUTS)
        inputs = [
            ca.MX.sym(name, loss.size1_in(i), loss.size2_in(i) * (count if name in batched else 1))
            for i, name in zip(range(2, loss.n_in()), names, strict=True)
        ]
        active = ca.MX.sym("active", 1, count)
        weights, target, state, losses, taken = phi, phi_target, list(state_in), [], []
        for k in range(count):
            block = [
                x[:, k * (x.shape[1] // count) : (k + 1) * (x.shape[1] // count)]
                if name in batched
                else x
                for name, x in zip(names, inputs, strict=True)
            ]
            value, gradient, _ = loss(weights, target, *block)
            finite = ca.fabs(value) <= np.finfo(np.float64).max  # not NaN, not infinite
            weights, state, took = guarded_step(
                Adam, weights, gradient, state, settings, active[k] * finite
            )
            target = ca.if_else(took, target + tau * (weights - target), target)
            losses.append(value)
            taken.append(took)
        return ca.Function(
            f"td_steps_x{count}_" + loss.name(),
            [phi, phi_target, *state_in, settings, tau, *inputs, active],
            [weights, target, *state, ca.horzcat(*losses), ca.horzcat(*taken)],
            ["phi", "phi_target", *[x.name() for x in state_in], "settings", "tau"]
            + [*names, "active"],
            [
                "phi_next",
                "phi_target_next",
                *[f"{x.name()}_next" for x in state_in],
                "losses",
                "taken",
            ],
        )


SHARED_INPUTS = ("phi", "phi_target", "s_mean", "s_std", "theta", "norm")
"""The TD loss's inputs shared by the batch's samples (theta and norm with backups only)."""
BATCH_INPUTS = ("S", "S1", "R", "done", "valid", "explore", "A")
"""The TD loss's inputs that hold a batch (the others are fixed over a call; A with backups
only)."""
STAGE_INPUTS = ("reinf_target", "g", "C", "targets", "w", "reinf_delta", "gamma")
"""The TD loss's stage arrays and discount."""
TD_FIELDS = ("states", "next_states", "reinforcements", "terminals")
"""What a TD batch reads of the replay."""


def stage_energy(s1, r, target, g, C, targets, w, delta):
    """One stage's energy on an observed (or predicted) next state and reinforcement:
    1/2 sum_k g_k (reinf'_k - r_k)^2 (eq. 3; the pseudo-Huber loss where delta_k > 0) +
    sum_m w_m (C_m . s' - target_m)^2."""
    reinforcement = reinforcement_energy(target, r, g, delta)
    state = ca.sum1(w * (ca.mtimes(C.T, s1) - targets) ** 2)
    return reinforcement + state


def stage_symbols(state_dim: int, reinforcement_dim: int, max_terms: int) -> list[ca.SX]:
    """Symbols of one stage's objective arrays, in `stage_energy`'s order after s' and r':
    reinf', g, C, targets, w, delta (`Objective.stage_arrays` gives their values)."""
    nr, m = reinforcement_dim, max_terms
    return [
        ca.SX.sym("reinf_target", nr),
        ca.SX.sym("g", nr),
        ca.SX.sym("C", state_dim, m),
        ca.SX.sym("targets", m),
        ca.SX.sym("w", m),
        ca.SX.sym("reinf_delta", nr),
    ]


def stage_energy_function(state_dim: int, reinforcement_dim: int, max_terms: int) -> ca.Function:
    """`stage_energy` as a Function of (s', r', the objective's stage arrays): the energy of
    an observed stage as J's TD targets count it (without the novelty drive)."""
    s1, r = ca.SX.sym("s1", state_dim), ca.SX.sym("r", reinforcement_dim)
    stage = stage_symbols(state_dim, reinforcement_dim, max_terms)
    return ca.Function("stage_energy", [s1, r, *stage], [stage_energy(s1, r, *stage)])


@dataclass(frozen=True, slots=True)
class Backup:
    """What J's one-step optimality backups take from the world model (`model_actions`):
    its step Function, weights and normalisation vector, the action bounds, and the policy
    whose proposals lead the backups' actions (`backup_actions`; None: all drawn)."""

    step: ca.Function
    theta: NDArray[np.float64]
    norm: NDArray[np.float64]
    low: NDArray[np.float64]
    high: NDArray[np.float64]
    propose: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None
    """States (state_dim x B) to the actions (action_dim x B) the policy proposes there."""

    def snapshot(self) -> Backup:
        """The same backup on copies of the weights (a re-fit runs beside learning)."""
        theta, norm = self.theta.copy(), self.norm.copy()
        return Backup(self.step, theta, norm, self.low, self.high, self.propose)

    def actions(
        self, states: NDArray[np.float64], fraction: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The backups' actions for `states` (state_dim x B), K per state side by side: the
        drawn `fraction`s (action_dim x K*B, in [0, 1)) of the bounds, the first of each
        state's K replaced by the policy's proposal where there is one."""
        actions = self.low[:, None] + fraction * (self.high - self.low)[:, None]
        if self.propose is not None:
            per_state = actions.shape[1] // states.shape[1]
            actions[:, ::per_state] = self.propose(states)
        return actions


@shared
def value_graph(
    state_dim: int,
    hidden_sizes: tuple[int, ...],
    activation: str,
    nonnegative: bool,
    heads: int = 1,
) -> ValueGraph:
    """The shared value graph for a state size, network shape and ensemble size."""
    return ValueGraph(state_dim, hidden_sizes, activation, nonnegative, heads)


class ValueFunction:
    """J for one agent: weights, their target copy, Adam's moments and the TD error."""

    def __init__(self, config: ValueConfig, state_dim: int) -> None:
        self.config = config
        self.graph = value_graph(
            state_dim, config.hidden_sizes, config.activation, config.nonnegative, config.heads
        )
        self.rng = np.random.default_rng(config.seed)
        network = self.graph.network
        self.phi = np.concatenate([network.initial_weights(self.rng) for _ in range(config.heads)])
        if config.initial_cost is not None:
            self._start_at(config.initial_cost)
        self.phi_target = self.phi.copy()
        self.optimizer = Adam(self.graph.n_weights, config.learning_rate)
        self.updates = 0
        self.td_error: float | None = None
        """Exponential average of the batches' root mean squared TD error (J's units)."""
        self.skipped = 0
        """TD steps left out because their batch's loss or gradient was not finite."""
        self.refitting = False
        """True while a re-fit for a new objective runs: the planner leaves J out."""
        self._steps_kernels: dict[tuple[int, int], Kernel] = {}
        """The fused TD steps (`ValueGraph.td_steps`) by step count and TD loss."""
        self._td_kernels: dict[int, Kernel] = {}
        """The TD loss alone, for `td_errors`, by TD loss."""
        self._value = Kernel(self.graph.value, config.jit)
        self.novelty: Novelty | None = None
        """The drive towards unvisited states (None with novelty_weight 0)."""
        self._novelty: Kernel | None = None
        if config.novelty_weight > 0:  # its own generator: J's draws stay what they were
            rng = np.random.default_rng([config.seed, 1])
            self.novelty = Novelty(state_dim, config.novelty_learning_rate, rng)
            batch = self.novelty.graph.batch(config.n_step * config.batch_size, config.batch_size)
            self._novelty = Kernel(batch, config.jit)
        self._actions_rng = np.random.default_rng([config.seed, 2])
        """Draws the actions of the model backups (its own: J's batches stay what they were)."""

    def _start_at(self, cost: float) -> None:
        """Zero each head's output layer's weights and set its bias so that net(s) = cost."""
        network = self.graph.network
        if self.graph.nonnegative:  # softplus^-1, from 0.001 up (exact, and no overflow)
            cost = max(cost, 1e-3)
            bias = cost + np.log(-np.expm1(-cost))
        else:
            bias = cost
        for head in range(self.graph.heads):
            offset = head * network.n_weights
            start, end = offset + network.offsets[-2], offset + network.offsets[-1]
            self.phi[start:end] = 0.0
            self.phi[end - 1] = bias

    @property
    def ready(self) -> bool:
        """Whether J has taken enough TD steps for the planner to use it (and no re-fit for
        a new objective is running)."""
        return self.updates >= self.config.min_transitions and not self.refitting

    @property
    def status(self) -> str:
        """ "learning" (too few TD steps yet), "refitting" (a new objective) or "ready"."""
        if self.refitting:
            return "refitting"
        return "ready" if self.ready else "learning"

    def copy(self) -> ValueFunction:
        """An independent J with the same numbers (a re-fit trains it off to one side)."""
        twin = ValueFunction(self.config, self.graph.state_dim)
        twin.load_state_dict(self.state_dict())
        return twin

    def scale(self, horizon: int) -> float:
        """The chain's factor on net(s_N): value_weight * gamma^N / (1 - gamma); 0 until
        ready."""
        if not self.ready:
            return 0.0
        gamma = self.config.discount
        return self.config.weight * gamma**horizon / (1 - gamma)

    def drive(self, horizon: int) -> dict[str, NDArray[np.float64]]:
        """The chain's inputs of the novelty drive: RND's weights, 1 / e_bar, and stage tau's
        weight novelty_weight * gamma^tau (discounted like the stage energies J continues);
        the weights are 0 until J is ready."""
        novelty, config = self.novelty, self.config
        on = self.ready and novelty.mean_error is not None
        weights = config.novelty_weight * config.discount ** np.arange(horizon) if on else None
        return {
            "psi": novelty.psi,
            "chi": novelty.chi,
            "novelty_gain": np.array(1 / max(novelty.mean_error, 1e-12) if on else 0.0),
            "novelty_weights": np.zeros((1, horizon)) if weights is None else weights[None, :],
        }

    def __call__(self, state: NDArray[np.float64], norm_s: tuple[NDArray, NDArray]) -> float:
        """J(state) in energy units, with the world model's state statistics."""
        (net,) = self._value(state, self.phi, *norm_s)
        return float(net[0, 0]) / (1 - self.config.discount)

    def train(
        self,
        replay: ReplayBuffer,
        norm_s: tuple[NDArray, NDArray],
        stage: list[NDArray[np.float64]],
        steps: int,
        backup: Backup | None = None,
    ) -> None:
        """`steps` TD steps on replay batches, with the stage arrays [reinf', g, C, targets,
        w, delta] of the objective (`Objective.stage_arrays`): transitions are relabelled by
        them. With `model_actions` > 0, `backup` supplies the world model for the one-step
        backups (without it the targets are the observed ones alone). The steps run
        `updates_per_transition` to a compiled call (`ValueGraph.td_steps`)."""
        if len(replay) == 0:
            return
        count = self.config.updates_per_transition
        for first in range(0, steps, count):
            self._train_steps(replay, norm_s, stage, min(count, steps - first), backup)

    def _train_steps(self, replay, norm_s, stage, count: int, backup: Backup | None) -> None:
        """`count` TD steps in one call, their batches (and the drive's numbers, and the
        backups' actions) drawn first: the same draws, in the same order, as one at a time."""
        config = self.config
        step = self._backup_step(backup)
        loss = self._td_function(replay, stage, step)
        kernel = self._steps_kernel(count, loss)
        self._prepare_inputs(kernel, norm_s, stage, step, backup)
        drawn = self.rng.integers(replay.oldest, replay.total, (count, config.batch_size))
        batch, active = self._batch(replay, drawn.ravel(), norm_s, count, learn=True)
        if step is not None:  # actions drawn for the steps that run, in their order
            b, per_step = config.batch_size, config.model_actions * config.batch_size
            fraction = np.zeros((count, backup.low.size, per_step))
            fraction[active > 0] = self._actions_rng.random(
                (int(active.sum()), backup.low.size, per_step)
            )
            states = batch["S"]
            batch["A"] = np.hstack(
                [backup.actions(states[:, k * b : (k + 1) * b], f) for k, f in enumerate(fraction)]
            )
        optimizer = self.optimizer
        state = zip([f"opt.{n}" for n in Adam.STATE], optimizer.state_values(), strict=True)
        kernel.set_named(
            {
                **batch,
                "phi": self.phi,
                "phi_target": self.phi_target,
                **dict(state),
                "settings": optimizer.settings(),
                "tau": config.target_rate,
                "active": active,
            }
        )
        kernel.trigger()
        out, outputs = kernel.index_out, kernel.outputs
        self.phi[:] = outputs[out["phi_next"]].ravel()
        self.phi_target[:] = outputs[out["phi_target_next"]].ravel()
        optimizer.set_state_values([outputs[out[f"opt.{n}_next"]] for n in Adam.STATE])
        losses, taken = outputs[out["losses"]].ravel(), outputs[out["taken"]].ravel()
        for k in range(count):
            if not taken[k]:  # the drive's numbers, the loss or the gradient not finite
                self.skipped += 1
                continue
            rms = float(np.sqrt(2 * losses[k])) / (1 - config.discount)
            self.td_error = rms if self.td_error is None else 0.95 * self.td_error + 0.05 * rms
            self.updates += 1

    def td_errors(
        self,
        replay: ReplayBuffer,
        norm_s: tuple[NDArray, NDArray],
        stage: list[NDArray[np.float64]],
        starts: NDArray[np.int64],
        backup: Backup | None = None,
    ) -> NDArray[np.float64]:
        """net(s) minus its TD target, in net units, for `batch_size` replay starts."""
        step = self._backup_step(backup)
        loss = self._td_function(replay, stage, step)
        kernel = self._td_kernels.get(id(loss))
        if kernel is None:
            kernel = self._td_kernels[id(loss)] = Kernel(loss, self.config.jit)
        self._prepare_inputs(kernel, norm_s, stage, step, backup)
        batch, _ = self._batch(replay, starts, norm_s, 1, learn=False)
        if step is not None:
            count = self.config.model_actions * len(starts)
            fraction = self._actions_rng.random((backup.low.size, count))
            batch["A"] = backup.actions(batch["S"], fraction)
        kernel.set_named({**batch, "phi": self.phi, "phi_target": self.phi_target})
        kernel.trigger()
        return kernel.outputs[kernel.index_out["errors"]].ravel().copy()

    def _prepare_inputs(self, kernel: Kernel, norm_s, stage, step, backup) -> None:
        """Bind what stays fixed over a call: the state statistics, the discount, the
        objective's stage arrays and the world model of the backups."""
        kernel.refresh()
        kernel.set_named({"s_mean": norm_s[0], "s_std": norm_s[1], "gamma": self.config.discount})
        if step is not None:
            kernel.set_named({"theta": backup.theta, "norm": backup.norm})
        names = ("reinf_target", "g", "C", "targets", "w", "reinf_delta")
        kernel.set_named(dict(zip(names, stage, strict=True)))

    def _backup_step(self, backup: Backup | None) -> ca.Function | None:
        """The world model's step Function when the targets take model backups."""
        return backup.step if backup is not None and self.config.model_actions > 0 else None

    def _batch(
        self, replay: ReplayBuffer, starts: NDArray[np.int64], norm_s, count: int, learn: bool
    ) -> tuple[dict[str, NDArray[np.float64]], NDArray[np.float64]]:
        """The TD loss's batch inputs for `count` batches of n-step windows from `starts`,
        with the novelty drive's cost of each next state (and, with `learn`, a step of its
        predictor on each batch's first states, batch by batch), and which batches may run
        (0 where the drive's numbers were not finite)."""
        rows, valid = replay.sequences(starts, self.config.n_step, TD_FIELDS)
        states, next_states = rows["states"][:, 0, :].T, columns(rows["next_states"])
        explore, active = np.zeros((1, next_states.shape[1])), np.ones(count)
        if self.novelty is not None:
            self._novelty.refresh()
            b, w = states.shape[1] // count, next_states.shape[1] // count
            for k in range(count):
                familiar = self.novelty.familiarity(
                    self._novelty,
                    norm_s,
                    next_states[:, k * w : (k + 1) * w],
                    states[:, k * b : (k + 1) * b],
                    learn,
                )
                if familiar is None:
                    active[k] = 0.0
                else:
                    explore[0, k * w : (k + 1) * w] = self.config.novelty_weight * familiar
        batch = {
            "S": states,
            "S1": next_states,
            "R": columns(rows["reinforcements"]),
            "done": columns(rows["terminals"]),
            "valid": valid.reshape(1, -1),
            "explore": explore,
        }
        return batch, active

    def refit(
        self,
        replay: ReplayBuffer,
        norm_s: tuple[NDArray, NDArray],
        stage: list[NDArray[np.float64]],
        backup: Backup | None = None,
        cancelled: Callable[[], bool] = lambda: False,
    ) -> bool:
        """Re-fit J to another objective from the stored transitions alone (relabelled by its
        stage arrays): `refit_steps` TD steps, the target copy following; no new interaction.
        Checks `cancelled` every REFIT_CHUNK steps and stops if it says so; returns whether
        the re-fit ran to the end."""
        done = 0
        while done < self.config.refit_steps:
            if cancelled():
                return False
            chunk = min(REFIT_CHUNK, self.config.refit_steps - done)
            self.train(replay, norm_s, stage, chunk, backup)
            done += chunk
        return True

    @property
    def kernels(self) -> tuple[Kernel, ...]:
        """J's own kernel, the novelty drive's and the TD kernels built so far."""
        novelty = () if self._novelty is None else (self._novelty,)
        built = (*self._steps_kernels.values(), *self._td_kernels.values())
        return (self._value, *novelty, *built)

    def prepare(self, reinforcement_dim: int, max_terms: int, backup: Backup | None = None) -> None:
        """Build (and start compiling) the TD kernel now, so that a run can wait for it
        before its first step instead of swapping it in mid-run."""
        loss = self._loss_function(reinforcement_dim, max_terms, self._backup_step(backup))
        self._steps_kernel(self.config.updates_per_transition, loss)

    def _steps_kernel(self, count: int, loss: ca.Function) -> Kernel:
        """The kernel of `count` fused TD steps on `loss`, built on first use."""
        key = (count, id(loss))
        if key not in self._steps_kernels:
            function = self.graph.td_steps(count, loss)
            self._steps_kernels[key] = Kernel(function, self.config.jit)
        return self._steps_kernels[key]

    def _td_function(self, replay: ReplayBuffer, stage, step) -> ca.Function:
        return self._loss_function(replay.data["reinforcements"].shape[1], stage[2].shape[1], step)

    def _loss_function(
        self, reinforcement_dim: int, max_terms: int, step: ca.Function | None = None
    ) -> ca.Function:
        """The TD loss for these sizes (shared by every J of this graph and settings)."""
        config = self.config
        actions = config.model_actions if step is not None else 0
        return self.graph.td_loss(
            config.batch_size,
            reinforcement_dim,
            max_terms,
            config.n_step,
            step,
            actions,
            config.backup_margin,
        )

    # ---- persistence -------------------------------------------------------------------

    def state_dict(self) -> dict[str, NDArray]:
        """Every number of J: weights, target copy, Adam's moments, counters, generator."""
        state: dict[str, NDArray] = {
            "phi": self.phi.copy(),
            "phi_target": self.phi_target.copy(),
            "updates": np.array(self.updates),
            "td_error": np.array(np.nan if self.td_error is None else self.td_error),
            "rng": np.array(json.dumps(self.rng.bit_generator.state)),
            "actions_rng": np.array(json.dumps(self._actions_rng.bit_generator.state)),
        }
        state.update(prefixed("opt.", self.optimizer.state_dict()))
        if self.novelty is not None:
            state.update(prefixed("novelty.", self.novelty.state_dict()))
        return state

    def load_state_dict(self, state: dict[str, NDArray]) -> None:
        """Restore what `state_dict` returned."""
        self.phi = np.array(state["phi"], dtype=np.float64)
        self.phi_target = np.array(state["phi_target"], dtype=np.float64)
        self.updates = int(state["updates"])
        td = float(state["td_error"])
        self.td_error = None if np.isnan(td) else td
        self.rng.bit_generator.state = json.loads(str(state["rng"]))
        if "actions_rng" in state:  # stored before the model backups: never drawn from
            self._actions_rng.bit_generator.state = json.loads(str(state["actions_rng"]))
        self.optimizer.load_state_dict(section(state, "opt."))
        if self.novelty is not None:
            self.novelty.load_state_dict(section(state, "novelty."))
