"""The adaptive world model (section 2.1): predicts, and learns online from every transition.

A `WorldModel` holds the numbers of a world model: weights, normalisation statistics,
optimiser state, replay memory, the running context of a recurrent model and its current
error. The symbolic graph it evaluates is shared by every model of the same architecture.
With `smoothing_weight_decay` set, a twin network is trained on the same patterns with
weight decay; it supplies the plan gradients when the reinforcement is binary (section 4).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from worldplan.models import validation as check
from worldplan.models.errors import InvalidArgument
from worldplan.models.kernel import Kernel
from worldplan.models.model_graph import Architecture, ModelGraph, model_graph
from worldplan.models.networks import ACTIVATIONS
from worldplan.models.normalizer import RunningNormalizer
from worldplan.models.optimizers import OPTIMIZERS, Optimizer, make_optimizer
from worldplan.models.persistence import prefixed, section
from worldplan.models.replay import ReplayBuffer, columns

KINDS = ("mlp", "elman")
"""Feed-forward, or recurrent with context units (section 2.1)."""
MAX_DIM = 256
MAX_HIDDEN_UNITS = 1024
MAX_HIDDEN_LAYERS = 4


@dataclass(frozen=True, slots=True)
class ModelConfig:
    """Architecture and learning settings of a world model."""

    state_dim: int
    """Number of state components the world reports."""
    action_dim: int
    """Number of action components."""
    reinforcement_dim: int = 1
    """Number of reinforcement signals."""
    kind: str = "mlp"
    """"mlp" (feed-forward) or "elman" (recurrent, context units fed back)."""
    hidden_sizes: tuple[int, ...] = (64,)
    """Units per hidden layer (64: the suite scored higher than with 32 on six of eight
    tasks, docs/notebook.md; the paper's rows use 32)."""
    activation: str = "tanh"
    """Hidden-unit nonlinearity: tanh, logistic, softplus or linear (a linear model)."""
    predict_delta: bool = True
    """Predict the state change instead of the next state."""
    binary_reinforcement: bool = False
    """Logistic reinforcement outputs for 0/1 reinforcement (section 4)."""
    optimizer: str = "adam"
    """Online learning rule: "adam" or "momentum" (SGD with momentum)."""
    learning_rate: float = 1e-3
    """Step size of the online weight updates."""
    batch_size: int = 32
    """Windows per gradient step: the newest transition plus a replay sample."""
    updates_per_transition: int = 4
    """Gradient steps taken for each new transition (4, with 64 units: the suite scored higher
    than with one step of 32 units on six of eight tasks, docs/notebook.md; the paper's rows
    use 1)."""
    window: int | None = None
    """Transitions per training window; the Elman network trains by truncated BPTT over it
    (None: 8 for "elman", 1 for "mlp")."""
    replay_capacity: int = 100_000
    """Transitions kept for replay: a whole 100,000-step run, so that a model that has learned
    to stay near its goal still sees where it failed (with 20,000, cartpole balance fell from
    990 to about 500 once the replay held nothing but balancing; docs/notebook.md)."""
    smoothing_weight_decay: float = 0.0
    """L2 weight decay of the smoothed twin, which minimises loss + decay/2 |theta|^2; 0
    disables the twin (section 4). With `reinforcement_from_state` only the reinforcement
    head is decayed, so plan gradients still pass through accurate dynamics."""
    error_rate: float = 0.05
    """Rate of the exponential average behind `error` (about 1/rate recent patterns)."""
    min_std: float = 1e-3
    """Floor of the normalisation standard deviations."""
    seed: int = 0
    """Seed of weight initialisation and replay sampling."""
    jit: bool = True
    """Compile the training and prediction Functions to C in the background."""
    reinforcement_from_state: bool = False
    """Predict the reinforcement from the (predicted) next state only, by a separate head."""
    observe_change: bool = False
    """Also feed the network the state's change since the previous step, kept in the
    context, scaled by the std of the network's state output (the predicted change, with
    `predict_delta`), zero at an episode's start. A gradient-trained Elman network infers a
    velocity from positions poorly: it is a small difference of two nearly equal inputs."""

    def __post_init__(self) -> None:
        if self.window is None:
            object.__setattr__(self, "window", 8 if self.kind == "elman" else 1)
        check.positive_int("state_dim", self.state_dim, maximum=MAX_DIM)
        check.positive_int("action_dim", self.action_dim, maximum=MAX_DIM)
        check.positive_int("reinforcement_dim", self.reinforcement_dim, maximum=MAX_DIM)
        check.choice("kind", self.kind, KINDS)
        if not isinstance(self.hidden_sizes, tuple) or not 1 <= len(self.hidden_sizes) <= 4:
            raise InvalidArgument(
                "hidden_sizes", self.hidden_sizes, f"must be a tuple of 1 to {MAX_HIDDEN_LAYERS}"
            )
        for size in self.hidden_sizes:
            check.positive_int("hidden_sizes", size, maximum=MAX_HIDDEN_UNITS)
        check.choice("activation", self.activation, tuple(ACTIVATIONS))
        check.choice("optimizer", self.optimizer, tuple(OPTIMIZERS))
        check.finite_float("learning_rate", self.learning_rate, low=0.0, high=10.0)
        check.positive_int("batch_size", self.batch_size, maximum=1024)
        check.positive_int("updates_per_transition", self.updates_per_transition, maximum=100)
        check.positive_int("window", self.window, maximum=64)
        check.positive_int("replay_capacity", self.replay_capacity, maximum=1_000_000)
        check.finite_float("smoothing_weight_decay", self.smoothing_weight_decay, low=0.0)
        check.finite_float("error_rate", self.error_rate, low=1e-6, high=1.0)
        check.finite_float("min_std", self.min_std, low=1e-12)
        check.non_negative_int("seed", self.seed)
        if self.kind == "mlp" and self.window != 1:
            raise InvalidArgument("window", self.window, "must be 1 for a feed-forward model")

    @property
    def architecture(self) -> Architecture:
        """The fields that fix the graph."""
        return Architecture(
            self.state_dim,
            self.action_dim,
            self.reinforcement_dim,
            self.hidden_sizes,
            self.activation,
            self.kind == "elman",
            self.predict_delta,
            self.binary_reinforcement,
            self.window,
            self.batch_size,
            self.reinforcement_from_state,
            self.observe_change,
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Inverse of `to_dict`."""
        data = dict(data)
        if isinstance(data.get("hidden_sizes"), list):
            data["hidden_sizes"] = tuple(data["hidden_sizes"])
        return cls(**data)


@dataclass(slots=True)
class Prediction:
    """One model step."""

    next_state: NDArray[np.float64]
    reinforcement: NDArray[np.float64]
    context: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))


class WorldModel:
    """A world model learned online by gradient descent (section 2.1)."""

    def __init__(self, config: ModelConfig) -> None:
        self.config = config
        self.graph: ModelGraph = model_graph(config.architecture)
        arch = self.graph.arch
        self.rng = np.random.default_rng(config.seed)
        self.theta = self.graph.network.initial_weights(self.rng)
        if self.graph.head is not None:
            self.theta = np.concatenate([self.theta, self.graph.head.initial_weights(self.rng)])
        self.twin_theta = self.theta.copy() if self.has_twin else None
        self.decay_mask = np.ones(self.graph.n_weights)
        if self.graph.head is not None:  # a separate reinforcement head: smooth only it
            self.decay_mask[: self.graph.network.n_weights] = 0.0
        self.optimizers: list[Optimizer] = [
            make_optimizer(config.optimizer, self.graph.n_weights, config.learning_rate)
            for _ in range(2 if self.has_twin else 1)
        ]
        ns, na, nr = arch.state_dim, arch.action_dim, arch.reinforcement_dim
        self.normalizers = {
            "s": RunningNormalizer(ns, config.min_std),
            "a": RunningNormalizer(na, config.min_std),
            "y": RunningNormalizer(ns, config.min_std),
            "r": RunningNormalizer(nr, config.min_std),
        }
        self.replay = ReplayBuffer(
            config.replay_capacity,
            {
                "states": ns,
                "actions": na,
                "next_states": ns,
                "reinforcements": nr,
                "contexts": arch.context_dim,
            },
        )
        self.context = np.zeros(arch.context_dim)
        self._norm: NDArray[np.float64] | None = None
        self.error: float | None = None
        self.reinforcement_error: float | None = None
        self.transitions = 0
        self.skipped = 0
        """Gradient steps refused because the gradient was not finite or its square overflows."""
        self._step = Kernel(self.graph.step, config.jit)
        self._training: dict[int, Kernel] = {}
        self._training_kernel(config.updates_per_transition)  # compiles beside the others

    @property
    def kernels(self) -> tuple[Kernel, ...]:
        """The prediction and training kernels."""
        return (self._step, *self._training.values())

    def _training_kernel(self, count: int) -> Kernel:
        """The kernel of `count` gradient steps (`ModelGraph.training_steps`)."""
        if count not in self._training:
            optimizer = type(self.optimizers[0])
            function = self.graph.training_steps(count, optimizer, self.has_twin)
            self._training[count] = Kernel(function, self.config.jit)
        return self._training[count]

    @property
    def has_twin(self) -> bool:
        """Whether a weight-decayed twin supplies plan gradients (section 4)."""
        return self.config.smoothing_weight_decay > 0

    @property
    def gradient_theta(self) -> NDArray[np.float64]:
        """Weights that plan gradients are taken through: the twin's if there is one."""
        return self.twin_theta if self.twin_theta is not None else self.theta

    def norm_vector(self) -> NDArray[np.float64]:
        """Normalisation statistics in the graph's layout (do not modify the array)."""
        if self._norm is None:
            self._norm = self._build_norm_vector()
        return self._norm

    def invalidate_norm(self) -> None:
        """Call after changing normaliser statistics by hand."""
        self._norm = None

    def _build_norm_vector(self) -> NDArray[np.float64]:
        parts = []
        for key in ("s", "a", "y", "r"):
            stats = self.normalizers[key]
            if key == "r" and self.config.binary_reinforcement:
                parts += [np.zeros(stats.size), np.ones(stats.size)]
            else:
                parts += [stats.mean, stats.std]
        return np.concatenate(parts)

    def predict(
        self, state: ArrayLike, action: ArrayLike, context: ArrayLike | None = None
    ) -> Prediction:
        """Predict the next state and reinforcement; `context` None means an episode's start."""
        arch = self.graph.arch
        s = check.array("state", state, (arch.state_dim,))
        a = check.array("action", action, (arch.action_dim,))
        c = self._context_or_zero(context)
        s1, r, c1 = self._step(s, a, c, self.theta, self.norm_vector())
        return Prediction(s1.ravel().copy(), r.ravel().copy(), c1.ravel().copy())

    def _context_or_zero(self, context: ArrayLike | None) -> NDArray[np.float64]:
        size = self.graph.arch.context_dim
        return np.zeros(size) if context is None else check.array("context", context, (size,))

    def advance_context(self, state: ArrayLike, action: ArrayLike) -> None:
        """Move the running context past a transition without learning from it."""
        if self.graph.arch.context_dim:
            self.context = self.predict(state, action, self.context).context

    def reset_context(self) -> None:
        """Forget the running context: the next transition starts an episode."""
        self.context = np.zeros(self.graph.arch.context_dim)
        self.replay.end_episode()

    def update(
        self,
        states: ArrayLike,
        actions: ArrayLike,
        next_states: ArrayLike,
        reinforcements: ArrayLike,
        terminals: ArrayLike | None = None,
    ) -> float | None:
        """Learn from consecutive transitions (one row each) and return the current error.

        Each transition is first predicted (its error feeds `error`), then stored and folded
        into the normalisation statistics, then trained on in `updates_per_transition`
        gradient steps on a batch made of the window ending at it plus a replay sample.
        `terminals` marks transitions that end an episode. The same as `train(record(...))`.
        """
        self.train(self.record(states, actions, next_states, reinforcements, terminals))
        return self.error

    def record(
        self,
        states: ArrayLike,
        actions: ArrayLike,
        next_states: ArrayLike,
        reinforcements: ArrayLike,
        terminals: ArrayLike | None = None,
        truncated: ArrayLike | None = None,
    ) -> NDArray[np.int64]:
        """The first half of `update`: predict, store and fold in the statistics (the context
        moves on too), without a gradient step. Returns the replay positions to `train` on.
        `truncated` marks episode ends by a time limit: they end the episode like
        `terminals`, but the state reached is not absorbing (a cost-to-go bootstraps there)."""
        arch = self.graph.arch
        s, a, s1, r, updated = self._validated(states, actions, next_states, reinforcements)
        n = s.shape[0]
        done = np.zeros(n, dtype=bool) if terminals is None else np.asarray(terminals, dtype=bool)
        if done.shape != (n,):
            raise InvalidArgument("terminals", terminals, f"must have shape ({n},)")
        cut = np.zeros(n, dtype=bool) if truncated is None else np.asarray(truncated, dtype=bool)
        if cut.shape != (n,):
            raise InvalidArgument("truncated", truncated, f"must have shape ({n},)")
        for k in range(n):  # errors first, with the statistics the model had before
            self._record(s[k], a[k], s1[k], r[k], bool(done[k] or cut[k]), bool(done[k]))
        self.normalizers = updated
        self._norm = None
        newest = self.replay.newest_starts(n, arch.window)
        return np.repeat(newest, self.config.updates_per_transition)

    def validate(
        self,
        states: ArrayLike,
        actions: ArrayLike,
        next_states: ArrayLike,
        reinforcements: ArrayLike,
    ) -> None:
        """Raise the InvalidArgument that `record` would raise for these transitions, and
        change nothing."""
        self._validated(states, actions, next_states, reinforcements)

    def _validated(self, states, actions, next_states, reinforcements):
        """The transitions as arrays and the normalisers with them folded in; refused here,
        before anything is stored."""
        arch = self.graph.arch
        s = check.rows("states", states, arch.state_dim)
        n = s.shape[0]
        a = self._rows_of("actions", actions, arch.action_dim, n)
        s1 = self._rows_of("next_states", next_states, arch.state_dim, n)
        r = self._rows_of("reinforcements", reinforcements, arch.reinforcement_dim, n)
        if self.config.binary_reinforcement and not np.all((r >= 0) & (r <= 1)):
            raise InvalidArgument("reinforcements", r.tolist(), "must lie in [0, 1] when binary")
        return s, a, s1, r, self._observed(s, a, s1, r)

    def train(self, starts: NDArray[np.int64]) -> None:
        """The second half of `update`: one gradient step per replay position in `starts`,
        `updates_per_transition` of them to a compiled call."""
        count = self.config.updates_per_transition
        for first in range(0, len(starts), count):
            self._train_steps(np.asarray(starts[first : first + count], dtype=np.int64))

    def _observed(self, s, a, s1, r) -> dict[str, RunningNormalizer]:
        """The normalisers with the batch folded in, as copies; a batch that would make any
        statistic non-finite is refused, and the model keeps its own."""
        batches = {"s": s, "a": a, "y": s1 - s if self.config.predict_delta else s1, "r": r}
        updated = {}
        for key, normalizer in self.normalizers.items():
            updated[key] = normalizer.copy()
            with np.errstate(over="ignore", invalid="ignore"):  # an overflow is checked below
                updated[key].observe(batches[key])
            if not updated[key].finite:
                name = {"s": "states", "a": "actions", "y": "next_states", "r": "reinforcements"}
                raise InvalidArgument(name[key], batches[key].tolist(), "overflows the statistics")
        return updated

    def _rows_of(self, name: str, value: ArrayLike, width: int, n: int) -> NDArray[np.float64]:
        result = check.rows(name, value, width)
        if result.shape[0] != n:
            raise InvalidArgument(name, value, f"must have {n} rows like states")
        return result

    def _record(self, s, a, s1, r, terminal: bool, absorbing: bool) -> None:
        """Predict one transition, track the error, store it and advance the context."""
        norm = self.norm_vector()
        pred_s, pred_r, c1 = (
            x.ravel().copy() for x in self._step(s, a, self.context, self.theta, norm)
        )
        _, _, _, _, _, y_std, _, r_std = self.graph.split_norm(norm)
        errors = np.concatenate([np.abs(pred_s - s1) / y_std, np.abs(pred_r - r) / r_std])
        rate = self.config.error_rate
        self.error = _average(self.error, float(errors.mean()), rate)
        self.reinforcement_error = _average(
            self.reinforcement_error, float(np.abs(pred_r - r).mean()), rate
        )
        self.replay.append(
            {
                "states": s,
                "actions": a,
                "next_states": s1,
                "reinforcements": r,
                "contexts": self.context,
            },
            terminal,
            absorbing,
        )
        self.transitions += 1
        self.context = np.zeros_like(c1) if terminal else c1

    def _train_steps(self, newest: NDArray[np.int64]) -> None:
        """One gradient step for the model (and its twin) per position in `newest`: the
        window there plus a replay sample, drawn for every step first (the same draws, in
        the same order, as one step at a time)."""
        arch, count = self.graph.arch, len(newest)
        starts = self.replay.random_starts(self.rng, (count, arch.batch_size))
        starts[:, 0] = newest
        batch = self.replay.windows(starts.ravel(), arch.window)
        kernel = self._training_kernel(count)
        kernel.refresh()
        thetas = [self.theta] if self.twin_theta is None else [self.theta, self.twin_theta]
        values = {
            "settings": self.optimizers[0].settings(),
            "norm": self.norm_vector(),
            "S": columns(batch.states),
            "A": columns(batch.actions),
            "S1": columns(batch.next_states),
            "R": columns(batch.reinforcements),
            "c0": batch.contexts.T,
            "mask": batch.mask.reshape(1, -1),
            "decay": self.config.smoothing_weight_decay,
            "decay_mask": self.decay_mask,
            "active": np.ones(count),
        }
        for i, (theta, optimizer) in enumerate(zip(thetas, self.optimizers, strict=False)):
            values["twin_theta" if i else "theta"] = theta
            for name, value in zip(optimizer.STATE, optimizer.state_values(), strict=True):
                values[f"opt{i}.{name}"] = value
        kernel.set_named(values)
        kernel.trigger()
        out, outputs = kernel.index_out, kernel.outputs
        for i, (theta, optimizer) in enumerate(zip(thetas, self.optimizers, strict=False)):
            theta[:] = outputs[out["twin_theta_next" if i else "theta_next"]].ravel()
            optimizer.set_state_values(
                [outputs[out[f"opt{i}.{name}_next"]] for name in optimizer.STATE]
            )
        # a step refused (a gradient not finite, or whose square overflows) left no NaN
        self.skipped += int(count * len(thetas) - outputs[out["taken"]].sum())

    # ---- persistence -------------------------------------------------------------------

    def state_dict(self) -> dict[str, NDArray]:
        """Every number of the model, flat, for `np.savez` or a database."""
        state: dict[str, NDArray] = {
            "config": np.array(json.dumps(self.config.to_dict())),
            "theta": self.theta,
            "context": self.context,
            "transitions": np.array(self.transitions),
            "error": np.array(np.nan if self.error is None else self.error),
            "reinforcement_error": np.array(
                np.nan if self.reinforcement_error is None else self.reinforcement_error
            ),
            "rng": np.array(json.dumps(self.rng.bit_generator.state)),
        }
        if self.twin_theta is not None:
            state["twin_theta"] = self.twin_theta
        for name, normalizer in self.normalizers.items():
            state.update(prefixed(f"norm.{name}.", normalizer.state_dict()))
        for index, optimizer in enumerate(self.optimizers):
            state.update(prefixed(f"opt{index}.", optimizer.state_dict()))
        state.update(prefixed("replay.", self.replay.state_dict()))
        return state

    @classmethod
    def from_state_dict(cls, state: dict[str, NDArray]) -> WorldModel:
        """Rebuild a model from `state_dict` output."""
        model = cls(ModelConfig.from_dict(json.loads(str(state["config"]))))
        model.load_state_dict(state)
        return model

    def load_state_dict(self, state: dict[str, NDArray]) -> None:
        """Restore, in place, what `state_dict` returned for a model of the same config."""
        config = ModelConfig.from_dict(json.loads(str(state["config"])))
        if config != self.config:
            raise InvalidArgument("config", config, f"differs from this model's {self.config}")
        self.theta = np.array(state["theta"], dtype=np.float64)
        if self.twin_theta is not None:
            self.twin_theta = np.array(state["twin_theta"], dtype=np.float64)
        self.context = np.array(state["context"], dtype=np.float64)
        self.transitions = int(state["transitions"])
        self.error = _optional(state["error"])
        self.reinforcement_error = _optional(state["reinforcement_error"])
        self.rng.bit_generator.state = json.loads(str(state["rng"]))
        for name, normalizer in self.normalizers.items():
            normalizer.load_state_dict(section(state, f"norm.{name}."))
        self._norm = None
        for index, optimizer in enumerate(self.optimizers):
            optimizer.load_state_dict(section(state, f"opt{index}."))
        self.replay.load_state_dict(section(state, "replay."))

    def save(self, path: str | Path) -> None:
        """Write the whole model to an .npz file."""
        with open(path, "wb") as handle:
            np.savez(handle, **self.state_dict())

    @classmethod
    def load(cls, path: str | Path) -> WorldModel:
        """Read a model written by `save`."""
        with np.load(path, allow_pickle=False) as data:
            return cls.from_state_dict({key: data[key] for key in data.files})


def _average(old: float | None, new: float, rate: float) -> float:
    return new if old is None else (1 - rate) * old + rate * new


def _optional(value: NDArray) -> float | None:
    number = float(value)
    return None if np.isnan(number) else number
