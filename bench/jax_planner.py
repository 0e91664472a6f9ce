"""The same planner in JAX, as fast as it can honestly be written: the peer of the engine
benchmark (jit, `jax.value_and_grad`, `lax.scan` over iterations, the N stages unrolled,
float64). It reads the numbers (weights, statistics, objective, eta, bounds) from a CasADi
`Planner` through the numpy reference, so both plan with the same model and energy.

JAX is an optional dependency (`pip install -e '.[bench]'`); nothing in the core needs it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from worldplan.bench.numpy_planner import NumpyPlanner
from worldplan.models import Planner


def available() -> bool:
    """Whether JAX is installed."""
    try:
        import jax  # noqa: F401
    except ImportError:
        return False
    return True


class JaxPlanner:
    """Fixed-iteration projected gradient descent on eq. (3), as `Planner` with the fixed
    step rule does it, keeping the lowest-energy plan."""

    def __init__(self, planner: Planner) -> None:
        import jax
        import jax.numpy as jnp

        jax.config.update("jax_enable_x64", True)
        ref = NumpyPlanner(planner)
        self.numbers: dict[str, Any] = {
            name: jnp.asarray(getattr(ref, name))
            for name in (
                "s_mean", "s_std", "a_mean", "a_std", "y_mean", "y_std", "r_mean", "r_std",
                "target", "g", "c", "targets", "w", "eta", "low", "high",
            )
            if getattr(ref, name) is not None  # eta: the descent's only
        }  # fmt: skip
        self.layers = [(jnp.asarray(w), jnp.asarray(b)) for w, b in ref.layers]
        self.ns, self.horizon, self.iterations = ref.ns, planner.config.horizon, ref.iterations
        self._plan = jax.jit(self._descend)
        self._energies = jax.jit(jax.vmap(self._energy, in_axes=(0, None)))

    def _energy(self, plan, x0):
        import jax.numpy as jnp

        n, layers = self.numbers, self.layers
        s, energy = x0, 0.0
        for tau in range(self.horizon):  # the chain, unrolled
            h = jnp.concatenate(
                [(s - n["s_mean"]) / n["s_std"], (plan[tau] - n["a_mean"]) / n["a_std"]]
            )
            for w, b in layers[:-1]:
                h = jnp.tanh(w @ h + b)
            w, b = layers[-1]
            out = w @ h + b
            s = s + out[: self.ns] * n["y_std"] + n["y_mean"]
            r = out[self.ns :] * n["r_std"] + n["r_mean"]
            energy += 0.5 * jnp.sum(n["g"][:, tau] * (n["target"] - r) ** 2)
            energy += jnp.sum(n["w"][:, tau] * (n["c"].T @ s - n["targets"]) ** 2)
        return energy

    def _descend(self, x0, initial):
        import jax
        import jax.numpy as jnp

        n = self.numbers
        value_and_grad = jax.value_and_grad(self._energy)

        def step(carry, _):
            plan, best, lowest = carry
            energy, grad = value_and_grad(plan, x0)
            better = energy < lowest
            best = jnp.where(better, plan, best)
            lowest = jnp.where(better, energy, lowest)
            plan = jnp.clip(plan - n["eta"][:, None] * grad, n["low"], n["high"])
            return (plan, best, lowest), energy

        (plan, best, lowest), trace = jax.lax.scan(
            step, (initial, initial, jnp.inf), None, length=self.iterations
        )
        final = self._energy(plan, x0)
        best = jnp.where(final < lowest, plan, best)
        return best, jnp.concatenate([trace, final[None]])

    def plan(
        self, x0: NDArray[np.float64], initial: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(lowest-energy plan N x na, energy trace), waited for."""
        best, trace = self._plan(x0, initial)
        return np.asarray(best.block_until_ready()), np.asarray(trace)

    def energies(self, plans: NDArray[np.float64], x0: NDArray[np.float64]) -> NDArray:
        """Energies of a population of plans (P x N x na), vectorised by `jax.vmap`."""
        return np.asarray(self._energies(plans, x0).block_until_ready())


class JaxSampling:
    """CEM and MPPI in JAX at the settings of our solvers (same samples, iterations, elites,
    initial std, momentum and temperature), each one jitted loop, for `bench plans`."""

    def __init__(self, planner: Planner) -> None:
        import jax
        import jax.numpy as jnp

        self.peer = JaxPlanner(planner)
        config = planner.config
        self.samples = config.resolved("samples")
        self.iterations = config.resolved("sampling_iterations")
        self.elites = config.resolved("elites")
        self.momentum, self.temperature = config.momentum, config.temperature
        low, high = jnp.asarray(planner.low), jnp.asarray(planner.high)
        self.low, self.high = low, high
        self.std0 = config.initial_std * (high - low) / 2
        self._energies = jax.vmap(self.peer._energy, in_axes=(0, None))
        self._cem = jax.jit(self._cem_loop)
        self._mppi = jax.jit(self._mppi_loop)
        self.key = jax.random.PRNGKey(planner.config.seed)

    def _cem_loop(self, x0, initial, key):
        import jax
        import jax.numpy as jnp

        def step(carry, key):
            mean, std, best, lowest = carry
            noise = jax.random.normal(key, (self.samples, *mean.shape))
            plans = jnp.clip(mean + std * noise, self.low, self.high).at[0].set(mean)
            energies = self._energies(plans, x0)
            order = jnp.argsort(energies)
            elite = plans[order[: self.elites]]
            better = energies[order[0]] < lowest
            best = jnp.where(better, plans[order[0]], best)
            lowest = jnp.where(better, energies[order[0]], lowest)
            a = self.momentum
            mean = a * mean + (1 - a) * elite.mean(axis=0)
            std = a * std + (1 - a) * elite.std(axis=0)
            return (mean, std, best, lowest), None

        std = jnp.broadcast_to(self.std0, initial.shape)
        keys = jax.random.split(key, self.iterations)
        (_, _, best, lowest), _ = jax.lax.scan(step, (initial, std, initial, jnp.inf), keys)
        return best, lowest

    def _mppi_loop(self, x0, initial, key):
        import jax
        import jax.numpy as jnp

        def step(carry, key):
            mean, best, lowest = carry
            noise = jax.random.normal(key, (self.samples, *mean.shape)).at[0].set(0.0)
            plans = jnp.clip(mean + self.std0 * noise, self.low, self.high)
            energies = self._energies(plans, x0)
            k = jnp.argmin(energies)
            better = energies[k] < lowest
            best = jnp.where(better, plans[k], best)
            lowest = jnp.where(better, energies[k], lowest)
            scale = self.temperature * jnp.maximum(jnp.std(energies), 1e-300)
            weights = jax.nn.softmax(-(energies - energies[k]) / scale)
            mean = jnp.tensordot(weights, plans, axes=1)
            return (mean, best, lowest), None

        keys = jax.random.split(key, self.iterations)
        (mean, best, lowest), _ = jax.lax.scan(step, (initial, initial, jnp.inf), keys)
        final = self.peer._energy(mean, x0)
        return jnp.where(final < lowest, mean, best), jnp.minimum(final, lowest)

    def plan(self, method: str, x0: NDArray, initial: NDArray) -> NDArray[np.float64]:
        """The best plan CEM or MPPI found (N x na), waited for."""
        import jax

        self.key, key = jax.random.split(self.key)
        best, _ = (self._cem if method == "cem" else self._mppi)(x0, initial, key)
        return np.asarray(best.block_until_ready())
