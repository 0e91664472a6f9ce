"""The learning of one transition in JAX, as fast as it can honestly be written: the peer of
the engine benchmark's learning rows. The world model's gradient steps (a feed-forward
model predicting the state change) and J's n-step TD steps (its target copy moved by Polyak
averaging), each `updates` steps with Adam in one jitted `lax.scan`, float64, on the same
batches as ours.

Both read their numbers from our `WorldModel` and `ValueFunction`, and `agree` runs both on
the same batches and says how far apart the weights end. JAX is an optional dependency
(`pip install -e '.[bench]'`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from worldplan.models import WorldModel
from worldplan.models.networks import Network
from worldplan.models.value import ValueFunction


def _layers(network: Network, theta):
    """(W, b) per layer from a flat weight vector, W column-major as in `Network.layers`."""
    import jax.numpy as jnp

    result = []
    for k, (n_in, n_out) in enumerate(zip(network.sizes[:-1], network.sizes[1:], strict=True)):
        start = network.offsets[k]
        weights = jnp.reshape(theta[start : start + n_out * n_in], (n_in, n_out)).T
        result.append((weights, theta[start + n_out * n_in : network.offsets[k + 1]]))
    return result


def _forward(network: Network, theta, x):
    """The network on a batch of inputs, one column each (tanh hidden layers, linear out)."""
    import jax.numpy as jnp

    layers = _layers(network, theta)
    for weights, bias in layers[:-1]:
        x = jnp.tanh(weights @ x + bias[:, None])
    weights, bias = layers[-1]
    return weights @ x + bias[:, None]


def _adam(theta, grad, m, v, t, settings):
    """One Adam step, as `models.optimizers.Adam`."""
    import jax.numpy as jnp

    learning_rate, beta1, beta2, eps = settings
    t = t + 1
    m = beta1 * m + (1 - beta1) * grad
    v = beta2 * v + (1 - beta2) * grad * grad
    step = learning_rate / (1 - beta1**t)
    theta = theta - step * m / (jnp.sqrt(v / (1 - beta2**t)) + eps)
    return theta, m, v, t


class JaxModelSteps:
    """`updates` gradient steps of a feed-forward world model (tanh, predict_delta, one
    window per transition, continuous reinforcement) with Adam, jitted."""

    def __init__(self, model: WorldModel) -> None:
        import jax

        jax.config.update("jax_enable_x64", True)
        arch = model.graph.arch
        if arch.recurrent or arch.reinforcement_from_state or arch.binary_reinforcement:
            raise ValueError("the JAX peer holds the plain feed-forward model only")
        self.network, self.ns = model.graph.network, arch.state_dim
        self.norm = [np.asarray(x) for x in model.graph.split_norm(model.norm_vector())]
        self.settings = tuple(model.optimizers[0].settings())
        self._steps = jax.jit(self._scan)

    def _loss(self, theta, batch):
        import jax.numpy as jnp

        s_mean, s_std, a_mean, a_std, y_mean, y_std, r_mean, r_std = (x[:, None] for x in self.norm)
        s, a, s1, r, mask = batch
        x = jnp.concatenate([(s - s_mean) / s_std, (a - a_mean) / a_std])
        out = _forward(self.network, theta, x)
        state = jnp.sum((out[: self.ns] - ((s1 - s) - y_mean) / y_std) ** 2, 0)
        reward = jnp.sum((out[self.ns :] - (r - r_mean) / r_std) ** 2, 0)
        return jnp.sum(mask * (state + reward)) / jnp.maximum(jnp.sum(mask), 1)

    def _scan(self, theta, m, v, t, batches):
        import jax

        gradient = jax.grad(self._loss)

        def step(carry, batch):
            theta, m, v, t = carry
            return _adam(theta, gradient(theta, batch), m, v, t, self.settings), None

        (theta, m, v, t), _ = jax.lax.scan(step, (theta, m, v, t), batches)
        return theta, m, v, t

    def steps(self, theta, m, v, t, batches) -> tuple[Any, ...]:
        """The weights and Adam's state after one step per batch, waited for. `batches`:
        (S, A, S1, R, mask), each with a leading axis of steps."""
        return tuple(x.block_until_ready() for x in self._steps(theta, m, v, t, batches))


class JaxTDSteps:
    """`updates` n-step TD steps of J (tanh hidden layers, softplus output) with Adam and
    the target copy's Polyak move, on stage energies of eq. (3) (the squared reinforcement
    loss) plus quadratic state terms, without the novelty drive or model backups."""

    def __init__(self, value: ValueFunction, norm_s, stage: list[NDArray[np.float64]]) -> None:
        import jax

        jax.config.update("jax_enable_x64", True)
        config = value.config
        if config.novelty_weight or config.model_actions or not config.nonnegative:
            raise ValueError("the JAX peer holds J without the drive or the backups")
        if np.any(stage[5] > 0):
            raise ValueError("the JAX peer holds the squared reinforcement loss only")
        self.network, self.n = value.graph.network, config.n_step
        self.mean, self.std = (np.asarray(x)[:, None] for x in norm_s)
        self.stage = [np.asarray(x) for x in stage[:5]]
        self.gamma, self.tau = config.discount, config.target_rate
        self.settings = tuple(value.optimizer.settings())
        self._steps = jax.jit(self._scan)

    def _net(self, phi, s):
        import jax

        return jax.nn.softplus(_forward(self.network, phi, (s - self.mean) / self.std))[0]

    def _loss(self, phi, phi_target, batch):
        import jax.numpy as jnp

        s, s1, r, done, valid = batch  # s1, r, done, valid: (rows, B, n)
        target, g, coefficients, targets, w = self.stage
        reinforcement = 0.5 * jnp.sum(g[:, None, None] * (target[:, None, None] - r) ** 2, 0)
        state = jnp.einsum("dm,dbk->mbk", coefficients, s1) - targets[:, None, None]
        cost = reinforcement + jnp.sum(w[:, None, None] * state**2, 0)  # (B, n)
        gamma, alive, discount = self.gamma, 1.0, 1.0
        td_target, weight, bootstrap = 0.0, 0.0, jnp.zeros_like(s)
        for k in range(self.n):
            live = alive * valid[:, k]
            d = done[:, k]
            td_target += live * discount * (d * cost[:, k] + (1 - d) * (1 - gamma) * cost[:, k])
            following = valid[:, k + 1] if k + 1 < self.n else 0.0
            last = live * (1 - d) * (1 - following)
            weight += last * discount * gamma
            bootstrap += last * s1[:, :, k]
            alive, discount = live * (1 - d), discount * gamma
        td_target += weight * self._net(phi_target, bootstrap)
        return 0.5 * jnp.mean((self._net(phi, s) - td_target) ** 2)

    def _scan(self, phi, phi_target, m, v, t, batches):
        import jax

        gradient = jax.grad(self._loss)

        def step(carry, batch):
            phi, phi_target, m, v, t = carry
            phi, m, v, t = _adam(phi, gradient(phi, phi_target, batch), m, v, t, self.settings)
            phi_target = phi_target + self.tau * (phi - phi_target)
            return (phi, phi_target, m, v, t), None

        carry, _ = jax.lax.scan(step, (phi, phi_target, m, v, t), batches)
        return carry

    def steps(self, phi, phi_target, m, v, t, batches) -> tuple[Any, ...]:
        """J's weights, target copy and Adam's state after one step per batch, waited for.
        `batches`: (S (steps, ns, B), S1 and R (steps, rows, B, n), done and valid
        (steps, B, n))."""
        result = self._steps(phi, phi_target, m, v, t, batches)
        return tuple(x.block_until_ready() for x in result)


def _generator_copy(rng: np.random.Generator) -> np.random.Generator:
    twin = np.random.default_rng()
    twin.bit_generator.state = rng.bit_generator.state
    return twin


def model_batches(model: WorldModel, newest: NDArray[np.int64]) -> tuple[NDArray, ...]:
    """The batches our next `model.train(newest)` will draw, in the peer's layout, drawn
    from a copy of the model's generator (the model's own is left where it is)."""
    arch, count = model.graph.arch, len(newest)
    starts = model.replay.random_starts(_generator_copy(model.rng), (count, arch.batch_size))
    starts[:, 0] = newest
    batch = model.replay.windows(starts.ravel(), 1)
    steps = [batch.states, batch.actions, batch.next_states, batch.reinforcements]
    arrays = [x.reshape(count, arch.batch_size, -1).transpose(0, 2, 1) for x in steps]
    return (*arrays, batch.mask.reshape(count, arch.batch_size))


def value_batches(value: ValueFunction, replay, count: int) -> tuple[NDArray, ...]:
    """The batches J's next `train(..., count)` will draw, in the peer's layout."""
    b, n = value.config.batch_size, value.config.n_step
    drawn = _generator_copy(value.rng).integers(replay.oldest, replay.total, (count, b))
    rows, valid = replay.sequences(drawn.ravel(), n)

    def windows(x: NDArray) -> NDArray:  # (count * B, n, d) -> (count, d, B, n)
        return x.reshape(count, b, n, -1).transpose(0, 3, 1, 2)

    states = rows["states"][:, 0, :].reshape(count, b, -1).transpose(0, 2, 1)
    done = rows["terminals"].reshape(count, b, n)
    next_states, rewards = windows(rows["next_states"]), windows(rows["reinforcements"])
    return states, next_states, rewards, done, valid.reshape(count, b, n)
