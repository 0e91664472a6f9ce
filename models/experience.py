"""The experience network (section 2.3): proposes initial plans, learned from planning results.

An MLP from state (and the model's context) to action, bounded by a tanh output scaled to
the action bounds, trained online on (state, optimised first action) pairs. It proposes
the action appended to a shifted plan, and whole plans by rolling itself through the chain
of world models. With `value_weight`, it also descends the cost-to-go of its own actions
through `value_steps` world-model copies and J, as TD-MPC2's policy ascends its Q.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from worldplan.models import validation as check
from worldplan.models.errors import InvalidArgument
from worldplan.models.kernel import Kernel
from worldplan.models.model_graph import ModelGraph
from worldplan.models.networks import ACTIVATIONS, Network
from worldplan.models.normalizer import RunningNormalizer
from worldplan.models.optimizers import Adam
from worldplan.models.persistence import prefixed, section
from worldplan.models.sharing import owned, shared
from worldplan.models.value import ValueGraph, stage_energy, stage_symbols

MAX_VALUE_STEPS = 64
"""World-model copies the value term may roll the network through (`value_steps`)."""


@dataclass(frozen=True, slots=True)
class ExperienceConfig:
    """Shape and learning settings of the experience network."""

    hidden_sizes: tuple[int, ...] = (32,)
    """Units per hidden layer."""
    activation: str = "tanh"
    """Hidden-unit nonlinearity."""
    learning_rate: float = 3e-3
    """Adam step size."""
    batch_size: int = 32
    """Pairs per gradient step: the newest plus a replay sample."""
    updates_per_sample: int = 1
    """Gradient steps per new pair."""
    replay_capacity: int = 5_000
    """Pairs kept for replay."""
    min_samples: int = 32
    """Pairs seen before its proposals are used."""
    value_weight: float = 0.0
    """lambda of the value term: besides imitating the planner's first action, each
    gradient step lowers lambda * mean over its batch's states s of the cost-to-go of the
    network's own actions through a chain of K = `value_steps` world-model copies,
    (1 - gamma) sum_k gamma^k c(s_k+1) + gamma^K net(s_K), s_0 = s and s_k+1 = f(s_k,
    pi(s_k)) (in average stage costs; K = 1 is the backup J's targets bootstrap through with
    `value.backup_actions` "experience"), so that the proposals seek what J prefers and not
    only what the last plans did. Used once J closes the energy; needs J and a world model
    without context. 0: imitation alone (the paper's)."""
    value_steps: int = 1
    """K: world-model copies the value term rolls the network through before J closes it
    (an action's effect on one step of a fine-grained simulator is small; over K steps of
    the policy it is not)."""
    seed: int = 0
    """Seed of initialisation and sampling."""
    jit: bool = True
    """Compile the policy and loss Functions to C in the background (the same numbers)."""

    def __post_init__(self) -> None:
        if not isinstance(self.hidden_sizes, tuple) or not 1 <= len(self.hidden_sizes) <= 4:
            raise InvalidArgument("hidden_sizes", self.hidden_sizes, "must be 1 to 4 sizes")
        for size in self.hidden_sizes:
            check.positive_int("hidden_sizes", size, maximum=1024)
        check.choice("activation", self.activation, tuple(a for a in ACTIVATIONS if a != "linear"))
        check.finite_float("learning_rate", self.learning_rate, low=0.0, high=10.0)
        check.positive_int("batch_size", self.batch_size, maximum=1024)
        check.positive_int("updates_per_sample", self.updates_per_sample, maximum=100)
        check.positive_int("replay_capacity", self.replay_capacity, maximum=1_000_000)
        check.non_negative_int("min_samples", self.min_samples)
        check.finite_float("value_weight", self.value_weight, low=0.0, high=1e6)
        check.positive_int("value_steps", self.value_steps, maximum=MAX_VALUE_STEPS)
        check.non_negative_int("seed", self.seed)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data."""
        return asdict(self)


class ExperienceNetwork:
    """Maps (state, context) to a proposed action inside [low, high]."""

    def __init__(
        self,
        config: ExperienceConfig,
        state_dim: int,
        context_dim: int,
        action_low: ArrayLike,
        action_high: ArrayLike,
    ) -> None:
        self.config = config
        self.low, self.high = np.asarray(action_low, float), np.asarray(action_high, float)
        self.dims = (state_dim, context_dim, self.low.size)
        self.graph = _policy_graph(
            self.dims, config.hidden_sizes, config.activation, config.batch_size
        )
        self.rng = np.random.default_rng(config.seed)
        self.phi = self.graph.network.initial_weights(self.rng)
        self.optimizer = Adam(self.phi.size, config.learning_rate)
        self.normalizer = RunningNormalizer(state_dim + context_dim)
        self.inputs = np.zeros((config.replay_capacity, state_dim + context_dim))
        self.targets = np.zeros((config.replay_capacity, self.low.size))
        self.samples = 0
        self._policy = Kernel(self.graph.policy, config.jit)
        self._loss = Kernel(self.graph.loss, config.jit)
        self._critic: Kernel | None = None
        """The value term's loss and gradient (`learn_from_value`), if any."""
        self._mapped = threading.local()
        """Per thread, the kernels of the policy over a batch of states, by its width."""

    @property
    def kernels(self) -> list[Kernel]:
        """The compiled kernels of the proposal, of learning and of this thread's batched
        proposals."""
        critic = [] if self._critic is None else [self._critic]
        return [self._policy, self._loss, *critic, *self._mapped_kernels().values()]

    def _mapped_kernels(self) -> dict[int, Kernel]:
        """This thread's kernels of the policy over a batch of states, by its width."""
        return vars(self._mapped).setdefault("by_width", {})

    @property
    def ready(self) -> bool:
        """Whether enough pairs were seen for proposals to be used."""
        return self.samples >= max(self.config.min_samples, 1)

    def _bounds_vector(self) -> NDArray[np.float64]:
        return np.concatenate([(self.high + self.low) / 2, (self.high - self.low) / 2])

    def _norm_vector(self) -> NDArray[np.float64]:
        return np.concatenate([self.normalizer.mean, self.normalizer.std])

    def propose_action(self, state: NDArray, context: NDArray) -> NDArray[np.float64]:
        """The action the network expects planning to choose in `state`."""
        (action,) = self._policy(
            state, context, self.phi, self._norm_vector(), self._bounds_vector()
        )
        return action.ravel().copy()

    def proposer(self) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
        """The policy as it is now, apart from later learning (its weights and normalisation
        copied): states (state_dim x B, a model without context) to the actions proposed at
        each (action_dim x B). Safe to call from another thread (a re-fit's): each thread
        calls its own kernel."""
        phi, norm, bounds = self.phi.copy(), self._norm_vector(), self._bounds_vector()

        def propose(states: NDArray[np.float64]) -> NDArray[np.float64]:
            (actions,) = self._mapped_kernel(states.shape[1])(states, None, phi, norm, bounds)
            return actions.copy()

        return propose

    def _mapped_kernel(self, width: int) -> Kernel:
        """This thread's kernel of the policy over `width` states (built on first use)."""
        kernels = self._mapped_kernels()
        if width not in kernels:
            kernels[width] = Kernel(self.graph.mapped_policy(width), self.config.jit)
        return kernels[width]

    def plan_rollout(self, model: ModelGraph, horizon: int) -> ca.Function:
        """The network rolled through a chain of `horizon` copies of `model` (Fig. 3a):
        (x0, c0, phi, norm, bounds, theta, model_norm) -> the initial plan (na x horizon),
        its own inputs given by `plan_inputs`."""
        return _plan_rollout(self.graph, model, horizon)

    def plan_inputs(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The network's inputs to `plan_rollout`, as they are now: phi, norm, bounds."""
        return self.phi, self._norm_vector(), self._bounds_vector()

    def learn_from_value(self, model: ModelGraph, value: ValueGraph, max_terms: int) -> None:
        """Build the value term's kernel (`value_weight`) for this world model and J, with
        objectives of up to `max_terms` state terms; `train` then takes its inputs."""
        config = self.config
        loss = _critic_loss(
            self.graph, model, value, max_terms, config.batch_size, config.value_steps
        )
        self._critic = Kernel(loss, self.config.jit)

    def train(
        self,
        state: NDArray,
        context: NDArray,
        action: NDArray,
        critic: tuple[NDArray, ...] | None = None,
    ) -> None:
        """Learn one (state, optimised first action) pair: store it, take gradient steps.
        `critic`: where the value term counts, its inputs after the batch (the world model's
        weights and normalisation, J's weights and state statistics, the objective's stage
        arrays and gamma: `Agent._critic_inputs`), else None."""
        x = np.concatenate([state, context])
        slot = self.samples % self.config.replay_capacity
        self.inputs[slot], self.targets[slot] = x, action
        self.samples += 1
        self.normalizer.observe(x)
        stored = min(self.samples, self.config.replay_capacity)
        for _ in range(self.config.updates_per_sample):
            picks = self.rng.integers(0, stored, self.config.batch_size)
            picks[0] = slot
            norm, bounds, inputs = self._norm_vector(), self._bounds_vector(), self.inputs[picks].T
            _, grad = self._loss(self.phi, norm, bounds, inputs, self.targets[picks].T)
            grad = grad.ravel().copy()
            if critic is not None and self._critic is not None:
                _, value_grad = self._critic(self.phi, norm, bounds, inputs, *critic)
                grad += self.config.value_weight * value_grad.ravel()
            self.optimizer.step(self.phi, grad)  # refuses an overflowing step

    def state_dict(self) -> dict[str, NDArray]:
        """Every number of the network."""
        stored = min(self.samples, self.config.replay_capacity)
        state = {
            "phi": self.phi,
            "samples": np.array(self.samples),
            "inputs": self.inputs[:stored],
            "targets": self.targets[:stored],
        }
        state["rng"] = np.array(json.dumps(self.rng.bit_generator.state))
        state.update(prefixed("opt.", self.optimizer.state_dict()))
        state.update(prefixed("norm.", self.normalizer.state_dict()))
        return state

    def load_state_dict(self, state: dict[str, NDArray]) -> None:
        """Restore what `state_dict` returned."""
        self.phi = np.array(state["phi"], dtype=np.float64)
        self.samples = int(state["samples"])
        stored = min(self.samples, self.config.replay_capacity)
        self.inputs[:stored], self.targets[:stored] = state["inputs"], state["targets"]
        self.rng.bit_generator.state = json.loads(str(state["rng"]))
        self.optimizer.load_state_dict(section(state, "opt."))
        self.normalizer.load_state_dict(section(state, "norm."))


class PolicyGraph:
    """CasADi Functions of one experience-network shape: `policy` and its batch `loss`."""

    def __init__(
        self, dims: tuple[int, int, int], hidden: tuple[int, ...], activation: str, batch_size: int
    ) -> None:
        ns, nc, na = dims
        self.network = Network((ns + nc, *hidden, na), (activation,) * len(hidden) + ("tanh",))
        s, c = ca.SX.sym("s", ns), ca.SX.sym("c", nc)
        phi = ca.SX.sym("phi", self.network.n_weights)
        norm, bounds = ca.SX.sym("norm", 2 * (ns + nc)), ca.SX.sym("bounds", 2 * na)
        x = ca.vertcat(s, c)
        activations, _ = self.network.forward(phi, (x - norm[: ns + nc]) / norm[ns + nc :])
        action = bounds[:na] + bounds[na:] * activations[-1]
        self.policy = ca.Function(
            "experience_policy",
            [s, c, phi, norm, bounds],
            [action],
            ["s", "c", "phi", "norm", "bounds"],
            ["a"],
        )
        X, A = ca.MX.sym("X", ns + nc, batch_size), ca.MX.sym("A", na, batch_size)
        phis, norms, boundss = (
            ca.MX.sym("phi", phi.numel()),
            ca.MX.sym("norm", norm.numel()),
            ca.MX.sym("bounds", 2 * na),
        )
        predicted = self.policy.map(batch_size)(X[:ns, :], X[ns:, :], phis, norms, boundss)
        scale = ca.repmat(boundss[na:], 1, batch_size)
        loss = ca.sumsqr((predicted - A) / scale) / batch_size
        self.loss = ca.Function(
            "experience_loss", [phis, norms, boundss, X, A], [loss, ca.gradient(loss, phis)]
        )
        self._mapped: dict[int, ca.Function] = {}

    def mapped_policy(self, width: int) -> ca.Function:
        """`policy` over `width` states side by side, the weights, normalisation and bounds
        shared by them (built on first use)."""
        if width not in self._mapped:
            self._mapped[width] = self.policy.map(
                f"experience_policy_x{width}", "serial", width, [2, 3, 4], []
            )
        return self._mapped[width]


@shared
def _policy_graph(
    dims: tuple[int, int, int], hidden: tuple[int, ...], activation: str, batch_size: int
) -> PolicyGraph:
    return PolicyGraph(dims, hidden, activation, batch_size)


@owned
def _plan_rollout(policy: PolicyGraph, model: ModelGraph, horizon: int) -> ca.Function:
    """(x0, c0, phi, norm, bounds, theta, model_norm) -> plan (na x horizon), Fig. 3a."""
    arch = model.arch
    s, c = ca.SX.sym("s", arch.state_dim), ca.SX.sym("c", arch.context_dim)
    phi = ca.SX.sym("phi", policy.network.n_weights)
    norm = ca.SX.sym("norm", 2 * (arch.state_dim + arch.context_dim))
    bounds = ca.SX.sym("bounds", 2 * arch.action_dim)
    theta, model_norm = ca.SX.sym("theta", model.n_weights), ca.SX.sym("mnorm", arch.norm_dim)
    action = policy.policy(s, c, phi, norm, bounds)
    s1, _, c1 = model.step(s, action, c, theta, model_norm)
    copy = ca.Function(
        "experience_copy", [s, c, phi, norm, bounds, theta, model_norm], [s1, c1, action]
    )
    x0, c0 = ca.MX.sym("x0", arch.state_dim), ca.MX.sym("c0", arch.context_dim)
    names = ("phi", "norm", "bounds", "theta", "model_norm")
    symbols = (phi, norm, bounds, theta, model_norm)
    params = [ca.MX.sym(name, v.shape) for name, v in zip(names, symbols, strict=True)]
    _, _, plan = copy.mapaccum("experience_chain", horizon, 2)(x0, c0, *params)
    return ca.Function("experience_rollout", [x0, c0, *params], [plan])


@owned
def _critic_loss(
    policy: PolicyGraph,
    model: ModelGraph,
    value: ValueGraph,
    max_terms: int,
    batch_size: int,
    steps: int,
) -> ca.Function:
    """The value term of the experience network's loss over a batch (`value_weight`):
    (phi, norm, bounds, X, theta, model_norm, value_phi, s_mean, s_std, the objective's stage
    arrays, gamma) -> (the mean over X's states of the policy's cost-to-go through `steps`
    world-model copies closed by J, its gradient in phi). A model without context."""
    arch = model.arch
    ns, nr, na = arch.state_dim, arch.reinforcement_dim, arch.action_dim
    s, none = ca.SX.sym("s", ns), ca.SX(0, 1)
    phi = ca.SX.sym("phi", policy.network.n_weights)
    norm, bounds = ca.SX.sym("norm", 2 * ns), ca.SX.sym("bounds", 2 * na)
    theta, model_norm = ca.SX.sym("theta", model.n_weights), ca.SX.sym("mnorm", arch.norm_dim)
    value_phi = ca.SX.sym("value_phi", value.n_weights)
    mean, std = ca.SX.sym("s_mean", ns), ca.SX.sym("s_std", ns)
    stage = stage_symbols(ns, nr, max_terms)
    gamma = ca.SX.sym("gamma")
    backup, state, discount = 0, s, 1
    for _ in range(steps):  # the chain of copies, each acting by the policy
        action = policy.policy(state, none, phi, norm, bounds)
        state, reinforcement, _ = model.step(state, action, none, theta, model_norm)
        backup += discount * (1 - gamma) * stage_energy(state, reinforcement, *stage)
        discount = discount * gamma
    backup += discount * value.expression(state, value_phi, mean, std)
    shared_inputs = [phi, norm, bounds, theta, model_norm, value_phi, mean, std, *stage, gamma]
    one = ca.Function("experience_backup", [s, *shared_inputs], [backup])
    shared_positions = list(range(1, 1 + len(shared_inputs)))
    mapped = one.map("experience_backups", "serial", batch_size, shared_positions, [])
    X = ca.MX.sym("X", ns, batch_size)
    symbols = [ca.MX.sym(f"x{k}", *x.shape) for k, x in enumerate(shared_inputs)]
    loss = ca.sum2(mapped(X, *symbols)) / batch_size
    order = [*symbols[:3], X, *symbols[3:]]
    return ca.Function("experience_value_loss", order, [loss, ca.gradient(loss, symbols[0])])
