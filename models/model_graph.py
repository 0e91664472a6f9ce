"""The CasADi graph of one world-model architecture (section 2.1): one step, its tangents, its loss.

Weights and normalisation statistics are Function inputs, never constants, so learning
changes numbers and never rebuilds or recompiles a graph. Graphs are cached by architecture:
every model of the same shape shares them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from worldplan.models.networks import Network, logistic
from worldplan.models.optimizers import Optimizer, guarded_step
from worldplan.models.sharing import owned, shared

EXPAND_LIMIT = 200_000
"""Training losses estimated above this many SX instructions stay mapped MX graphs."""


def expanded(function: ca.Function) -> ca.Function:
    """`function` as an SX graph with common subexpressions merged.

    Expanding a reverse-mode graph repeats the forward pass (and every activation in it)
    wherever the derivative reads it; merging the repeats removes about a third of the
    instructions of a plan's descent step, and two thirds of its tanh calls.
    """
    return function.expand(function.name(), {"cse": True})


@dataclass(frozen=True, slots=True)
class Architecture:
    """What fixes the shape of a world model's graph."""

    state_dim: int
    """Number of state components."""
    action_dim: int
    """Number of action components."""
    reinforcement_dim: int
    """Number of reinforcement outputs."""
    hidden_sizes: tuple[int, ...]
    """Units per hidden layer."""
    activation: str
    """Hidden-unit nonlinearity."""
    recurrent: bool
    """Elman network: the first hidden layer is fed back as context (section 3)."""
    predict_delta: bool
    """Predict s(t+1) - s(t) instead of s(t+1)."""
    binary_reinforcement: bool
    """Logistic reinforcement outputs, trained by cross-entropy (section 4)."""
    window: int
    """Transitions per training window (truncated backpropagation through time)."""
    batch_size: int
    """Windows per gradient step."""
    reinforcement_from_state: bool = False
    """Predict the reinforcement from the predicted next state alone (a separate head)."""
    observe_change: bool = False
    """The context also holds the previous state, and the network sees the state's change
    since then: a velocity where the state shows positions only."""

    @property
    def dims(self) -> tuple[int, int, int, int]:
        """(state, action, reinforcement, context) sizes."""
        return self.state_dim, self.action_dim, self.reinforcement_dim, self.context_dim

    @property
    def hidden_context_dim(self) -> int:
        """Context units fed back from the Elman network's first hidden layer (0 for mlp)."""
        return self.hidden_sizes[0] if self.recurrent else 0

    @property
    def context_dim(self) -> int:
        """Number of context units: the fed-back hidden layer, then, with `observe_change`,
        the previous state and a flag that is 1 once there is one."""
        return self.hidden_context_dim + (self.state_dim + 1 if self.observe_change else 0)

    @property
    def network_sizes(self) -> tuple[int, ...]:
        """Units per layer of the dynamics network, its inputs first: state, action, context
        and, with `observe_change`, the state's change."""
        ns, na, nr, nc = self.dims
        inputs = ns + na + nc + (ns if self.observe_change else 0)
        return (inputs, *self.hidden_sizes, ns if self.reinforcement_from_state else ns + nr)

    @property
    def head_sizes(self) -> tuple[int, ...] | None:
        """Units per layer of the separate reinforcement head (None without one)."""
        if not self.reinforcement_from_state:
            return None
        return self.state_dim, self.hidden_sizes[0], self.reinforcement_dim

    def networks(self) -> tuple[Network, Network | None]:
        """The dynamics network and the reinforcement head (None without one)."""
        hidden = (self.activation,) * len(self.hidden_sizes)
        network = Network(self.network_sizes, (*hidden, "linear"))
        head = Network(self.head_sizes, (self.activation, "linear")) if self.head_sizes else None
        return network, head

    @property
    def n_weights(self) -> int:
        """Length of the flat weight vector: the network's, then the head's."""
        return sum(n.n_weights for n in self.networks() if n is not None)

    @property
    def norm_dim(self) -> int:
        """Length of the normalisation vector: mean and std of s, a, target and reinforcement."""
        return 2 * (2 * self.state_dim + self.action_dim + self.reinforcement_dim)


class Copy(NamedTuple):
    """One model copy's symbolic outputs."""

    next_state: Any
    reinforcement: Any
    next_context: Any
    output: Any
    """The network's raw output (the training loss compares it with the normalised target)."""
    tangents: tuple[Any, Any, Any] | None = None
    """(Xs', Xr, Xc'): d(next state, reinforcement, next context)/d(plan), when asked for."""


class ModelGraph:
    """Symbolic world model: `step`, `tangent_step(width)`, `training_loss` and
    `training_steps(count, ...)`."""

    def __init__(self, arch: Architecture) -> None:
        self.arch = arch
        ns, na, nr, nc = arch.dims
        self.network, self.head = arch.networks()
        self.n_weights = arch.n_weights
        s, a, c = ca.SX.sym("s", ns), ca.SX.sym("a", na), ca.SX.sym("c", nc)
        theta, norm = ca.SX.sym("theta", self.n_weights), ca.SX.sym("norm", arch.norm_dim)
        s_next, r, c_next, _, _ = self.expressions(s, a, c, theta, norm)
        self.step = ca.Function(
            "step",
            [s, a, c, theta, norm],
            [s_next, r, c_next],
            ["s", "a", "c", "theta", "norm"],
            ["s_next", "r", "c_next"],
        )
        self.training_loss = self._training_loss()

    def split_norm(self, norm: ca.SX | np.ndarray) -> list[ca.SX | np.ndarray]:
        """Split the normalisation vector into s_mean, s_std, a_mean, a_std, y_mean, y_std,
        r_mean, r_std."""
        ns, na, nr = self.arch.state_dim, self.arch.action_dim, self.arch.reinforcement_dim
        sizes = [ns, ns, na, na, ns, ns, nr, nr]
        offsets = [0]
        for size in sizes:
            offsets.append(offsets[-1] + size)
        return [norm[offsets[k] : offsets[k + 1]] for k in range(len(sizes))]

    def expressions(self, s, a, c, theta, norm, tangents=None, observed_next=None) -> Copy:
        """Next state, reinforcement, next context and network output for one model copy.

        With `tangents` = (Xs, Xa, Xc), the gradients of the inputs with respect to the plan,
        also carries them to (Xs', Xr, Xc'): the forward recursion of eq. (2) through
        normalisation, network and output transform.
        """
        arch, ns = self.arch, self.arch.state_dim
        s_mean, s_std, a_mean, a_std, y_mean, y_std, r_mean, r_std = self.split_norm(norm)
        x = ca.vertcat((s - s_mean) / s_std, (a - a_mean) / a_std, c)
        hidden = arch.hidden_context_dim
        if arch.observe_change:  # the change since the previous state, scaled like y
            previous, seen = c[hidden : hidden + ns], c[hidden + ns]
            x = ca.vertcat(x, seen * (s - previous) / y_std)
        tangent_in = None
        if tangents is not None:
            xs, xa, xc = tangents
            width = xs.shape[1]
            tangent_in = ca.vertcat(
                xs / ca.repmat(s_std, 1, width), xa / ca.repmat(a_std, 1, width), xc
            )
            if arch.observe_change:
                change = (xs - xc[hidden : hidden + ns, :]) / ca.repmat(y_std, 1, width)
                tangent_in = ca.vertcat(tangent_in, seen * change)
        n_dyn = self.network.n_weights
        acts, tans = self.network.forward(theta[:n_dyn], x, tangent_in)
        out = acts[-1]
        y = out[:ns] * y_std + y_mean
        s_next = s + y if arch.predict_delta else y
        head_tans = None
        if self.head is not None:  # r from the next state: observed in training, else predicted
            basis = s_next if observed_next is None else observed_next
            head_in = (basis - s_mean) / s_std
            head_tangent = None
            if tans is not None:
                head_tangent = self._next_state_tangent(xs, tans[-1], y_std) / ca.repmat(
                    s_std, 1, tans[-1].shape[1]
                )
            head_acts, head_tans = self.head.forward(theta[n_dyn:], head_in, head_tangent)
            r_net = head_acts[-1]
            out = ca.vertcat(out, r_net)
        else:
            r_net = out[ns:]
        r = logistic(r_net) if arch.binary_reinforcement else r_net * r_std + r_mean
        c_next = acts[1] if arch.recurrent else ca.SX(0, 1)
        if arch.observe_change:
            c_next = ca.vertcat(c_next, s, 1)
        if tans is None:
            return Copy(s_next, r, c_next, out)
        width = tans[-1].shape[1]
        xs_next = self._next_state_tangent(xs, tans[-1], y_std)
        r_slope = r * (1 - r) if arch.binary_reinforcement else r_std
        r_tangent = head_tans[-1] if head_tans is not None else tans[-1][ns:, :]
        xr = ca.repmat(r_slope, 1, width) * r_tangent
        xc_next = tans[1] if arch.recurrent else ca.SX(0, width)
        if arch.observe_change:
            xc_next = ca.vertcat(xc_next, xs, ca.SX(1, width))
        return Copy(s_next, r, c_next, out, (xs_next, xr, xc_next))

    def _next_state_tangent(self, xs, output_tangent, y_std):
        """d(s')/d(plan) from the network output's tangent: through y = out * y_std (+ s)."""
        ns = self.arch.state_dim
        xy = ca.repmat(y_std, 1, output_tangent.shape[1]) * output_tangent[:ns, :]
        return xs + xy if self.arch.predict_delta else xy

    def tangent_step(self, width: int) -> ca.Function:
        """One model copy that carries d(inputs)/d(plan), `width` columns, to its outputs."""
        return _tangent_step(self, width)

    def training_steps(self, count: int, optimizer: type[Optimizer], twin: bool) -> ca.Function:
        """`count` online gradient steps in one Function: each a `training_loss` on its own
        batch of windows and an optimiser step (refused, as `Optimizer.step` refuses, where
        the gradient is not finite or overflows), for the model and, with `twin`, for its
        weight-decayed twin on the same batch (section 4: its gradient gains
        decay * decay_mask * twin_theta).

        Inputs: theta (and twin_theta), each optimiser's state `opt{i}.{name}`, the
        optimiser's settings, norm, the batch arrays of `training_loss` for count * batch
        windows (step k's are the k-th block of columns), decay and decay_mask (with
        `twin`), and active (1 x count: 0 skips a step). Outputs the new weights and states
        (`_next`) and taken (optimisers x count: 1 where a step was taken)."""
        return _training_steps(self, count, optimizer, twin)

    def _training_loss(self) -> ca.Function:
        """Mean loss over a batch of windows and its gradient in the weights."""
        arch = self.arch
        ns, na, nr, nc = arch.dims
        length = arch.window
        theta, norm = ca.SX.sym("theta", self.n_weights), ca.SX.sym("norm", arch.norm_dim)
        S, A = ca.SX.sym("S", ns, length), ca.SX.sym("A", na, length)
        S1, R = ca.SX.sym("S1", ns, length), ca.SX.sym("R", nr, length)
        c0, mask = ca.SX.sym("c0", nc), ca.SX.sym("mask", 1, length)
        _, _, _, _, y_mean, y_std, r_mean, r_std = self.split_norm(norm)
        total, context = 0, c0
        for k in range(length):  # truncated BPTT: the window is unrolled, c0 held fixed
            _, _, context, out, _ = self.expressions(
                S[:, k], A[:, k], context, theta, norm, observed_next=S1[:, k]
            )
            target = S1[:, k] - S[:, k] if arch.predict_delta else S1[:, k]
            state_error = ca.sumsqr(out[:ns] - (target - y_mean) / y_std)
            r_net = out[ns:]
            if arch.binary_reinforcement:  # cross-entropy of logistic units, computed stably
                r_error = ca.sum1(
                    ca.log1p(ca.exp(-ca.fabs(r_net))) + ca.fmax(r_net, 0) - R[:, k] * r_net
                )
            else:
                r_error = ca.sumsqr(r_net - (R[:, k] - r_mean) / r_std)
            total += mask[k] * (state_error + r_error)
        window = ca.Function("window_loss", [theta, norm, S, A, S1, R, c0, mask], [total])
        batch = window.map(arch.batch_size)
        thetas, norms = ca.MX.sym("theta", self.n_weights), ca.MX.sym("norm", arch.norm_dim)
        args = [
            ca.MX.sym(name, rows, cols * arch.batch_size)
            for name, rows, cols in (
                ("S", ns, length),
                ("A", na, length),
                ("S1", ns, length),
                ("R", nr, length),
                ("c0", nc, 1),
                ("mask", 1, length),
            )
        ]
        loss = ca.sum2(batch(thetas, norms, *args)) / ca.fmax(ca.sum2(args[-1]), 1)
        function = ca.Function(
            "training_loss",
            [thetas, norms, *args],
            [loss, ca.gradient(loss, thetas)],
            ["theta", "norm", "S", "A", "S1", "R", "c0", "mask"],
            ["loss", "grad"],
        )
        # Small batches run faster unrolled as SX; large ones keep the mapped MX graph.
        size = window.n_instructions() * arch.batch_size * 3
        return expanded(function) if size <= EXPAND_LIMIT else function


@owned
def _tangent_step(graph: ModelGraph, width: int) -> ca.Function:
    arch = graph.arch
    ns, na, nc = arch.state_dim, arch.action_dim, arch.context_dim
    s, a, c = ca.SX.sym("s", ns), ca.SX.sym("a", na), ca.SX.sym("c", nc)
    theta, norm = ca.SX.sym("theta", graph.n_weights), ca.SX.sym("norm", arch.norm_dim)
    xs, xa, xc = ca.SX.sym("Xs", ns, width), ca.SX.sym("Xa", na, width), ca.SX.sym("Xc", nc, width)
    s_next, r, c_next, _, (xs1, xr, xc1) = graph.expressions(s, a, c, theta, norm, (xs, xa, xc))
    return ca.Function(
        "tangent_step",
        [s, a, c, theta, norm, xs, xa, xc],
        [s_next, r, c_next, xs1, xr, xc1],
        ["s", "a", "c", "theta", "norm", "Xs", "Xa", "Xc"],
        ["s_next", "r", "c_next", "Xs_next", "Xr", "Xc_next"],
    )


@owned
def _training_steps(
    graph: ModelGraph, count: int, optimizer: type[Optimizer], twin: bool
) -> ca.Function:
    loss, n = graph.training_loss, graph.n_weights
    weights = ["theta", "twin_theta"] if twin else ["theta"]
    theta_in = [ca.MX.sym(name, n) for name in weights]
    state_in = [
        [ca.MX.sym(f"opt{i}.{name}", 1 if name == "t" else n) for name in optimizer.STATE]
        for i in range(len(weights))
    ]
    settings = ca.MX.sym("settings", optimizer(1, 0.0).settings().size)
    norm = ca.MX.sym("norm", graph.arch.norm_dim)
    names = [loss.name_in(i) for i in range(2, loss.n_in())]
    batch = [
        ca.MX.sym(name, loss.size1_in(i), count * loss.size2_in(i))
        for i, name in zip(range(2, loss.n_in()), names, strict=True)
    ]
    decay, decay_mask = ca.MX.sym("decay"), ca.MX.sym("decay_mask", n)
    active = ca.MX.sym("active", 1, count)
    thetas, states, taken = list(theta_in), [list(x) for x in state_in], []
    for k in range(count):
        block = [x[:, k * (x.shape[1] // count) : (k + 1) * (x.shape[1] // count)] for x in batch]
        took = []
        for i, theta in enumerate(thetas):
            _, gradient = loss(theta, norm, *block)
            if i == 1:  # the twin minimises loss + decay/2 |theta|^2
                gradient = gradient + decay * decay_mask * theta
            thetas[i], states[i], step_taken = guarded_step(
                optimizer, theta, gradient, states[i], settings, active[k]
            )
            took.append(step_taken)
        taken.append(ca.vertcat(*took))
    twin_inputs = [decay, decay_mask] if twin else []
    flat_states = [x for state in state_in for x in state]
    return ca.Function(
        f"training_steps_x{count}_{optimizer.__name__.lower()}" + ("_twin" if twin else ""),
        [*theta_in, *flat_states, settings, norm, *batch, *twin_inputs, active],
        [*thetas, *[x for state in states for x in state], ca.horzcat(*taken)],
        [
            *weights,
            *[x.name() for x in flat_states],
            "settings",
            "norm",
            *names,
            *(["decay", "decay_mask"] if twin else []),
            "active",
        ],
        [
            *[f"{w}_next" for w in weights],
            *[f"{x.name()}_next" for x in flat_states],
            "taken",
        ],
    )


@shared
def model_graph(arch: Architecture) -> ModelGraph:
    """The shared graph for `arch`, built on first use."""
    return ModelGraph(arch)
