"""Projected gradient descent on the plan (section 2.2), fused into compiled code.

Two step rules: the paper's fixed per-stage step U <- clip(U - eta(tau) dE/dU) ("fixed"),
and Adam's normalised step (Kingma and Ba, 2015) scaled to the action range ("adam"):
U <- clip(U - eta(tau) (high - low)/2 m_hat / (sqrt(v_hat) + eps)), whose size does not
depend on the gradient's scale, so no task needs its own step size. Fixed-iteration descents
loop over the one-step Function in compiled code and keep the lowest-energy plan there.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from worldplan.models.chain import ModelChain
from worldplan.models.kernel import Kernel
from worldplan.models.sharing import owned
from worldplan.models.solvers.base import (
    TIME_LIMIT,
    Deadline,
    Outcome,
    PlanningKernel,
    PlanningProblem,
    Solver,
    best_index,
)
from worldplan.models.solvers.settings import DescentSettings

STEP_RULES = ("adam", "fixed")
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8
FUSED_PLAN_ENTRIES = 100_000
"""Fixed-iteration descents run as one Function while every plan they return (iterations x
horizon x action_dim numbers) fits in this many entries."""


def _moments(chain: ModelChain, rule: str) -> list[ca.MX]:
    """The step rule's state carried from step to step (Adam: m, v and the step count)."""
    if rule == "fixed":
        return []
    shape = chain.U.shape
    return [ca.MX.sym("m", *shape), ca.MX.sym("v", *shape), ca.MX.sym("t")]


def _others(chain: ModelChain) -> list[ca.MX]:
    return chain.parameters


def _names(chain: ModelChain) -> list[str]:
    return [name for name in chain.input_names if name != "U"]


@owned
def descent_step(chain: ModelChain, mode: str, rule: str) -> ca.Function:
    """One projected step: (U, moments..., x0, c0, theta, norm, objective..., eta, low, high)
    -> (U_next, moments_next..., E), E being the energy of U."""
    na, n = chain.graph.arch.action_dim, chain.horizon
    eta, low, high = ca.MX.sym("eta", 1, n), ca.MX.sym("low", na), ca.MX.sym("high", na)
    others, moments = _others(chain), _moments(chain, rule)
    energy, grad = chain.gradient(mode)(chain.x0, chain.c0, chain.U, *others[2:])
    if rule == "fixed":  # the paper's eta(tau)
        stepped, after = chain.U - ca.repmat(eta, na, 1) * grad, []
    else:
        (b1, b2), (m, v, t) = ADAM_BETAS, moments
        t1 = t + 1
        m1, v1 = b1 * m + (1 - b1) * grad, b2 * v + (1 - b2) * grad**2
        rate = ca.mtimes((high - low) / 2, eta)  # eta(tau) in units of the action range
        direction = (m1 / (1 - b1**t1)) / (ca.sqrt(v1 / (1 - b2**t1)) + ADAM_EPS)
        stepped, after = chain.U - rate * direction, [m1, v1, t1]
    projected = ca.fmin(ca.fmax(stepped, ca.repmat(low, 1, n)), ca.repmat(high, 1, n))
    prefix = "descent" if rule == "fixed" else f"descent_{rule}"
    moment_names = [str(x.name()) for x in moments]
    single = ca.Function(
        f"{prefix}_{mode}",
        [chain.U, *moments, *others, eta, low, high],
        [projected, *after, energy],
        ["U", *moment_names, *_names(chain), "eta", "low", "high"],
        ["U_next", *[f"{name}_next" for name in moment_names], "E"],
    )
    return chain.finish(single, mode)


@owned
def fused_descent(chain: ModelChain, mode: str, rule: str, iterations: int) -> ca.Function:
    """`iterations` steps fused into one Function: (U, x0, ..., eta, low, high,
    theta_predict) -> every plan (na x N*iterations), the energy of the initial plan and
    after each step (1 x iterations+1), the plan of lowest energy (the first of equals) and
    its rollout through `theta_predict`. It loops over the one-step Function rather than
    unrolling it: the compiled code stays small enough to remain in the processor's caches
    between plans (measured: a small plan took 72 us unrolled against 56 us looped)."""
    na, n = chain.graph.arch.action_dim, chain.horizon
    eta, low, high = ca.MX.sym("eta", 1, n), ca.MX.sym("low", na), ca.MX.sym("high", na)
    others, moments = _others(chain), _moments(chain, rule)
    # Each step also keeps the lowest-energy plan so far (the first of equals; a NaN
    # energy never wins), so the best plan's rollout needs no second call.
    best, lowest = ca.MX.sym("best", na, n), ca.MX.sym("lowest")
    stepped, *after, energy = descent_step(chain, mode, rule)(
        chain.U, *moments, *others, eta, low, high
    )
    better = energy < lowest
    step = ca.Function(
        f"{descent_step(chain, mode, rule).name()}_keeping_best",
        [chain.U, *moments, best, lowest, *others, eta, low, high],
        [stepped, *after, ca.if_else(better, chain.U, best), ca.if_else(better, energy, lowest)]
        + [energy],
    )
    start = [ca.MX.zeros(x.shape) for x in moments]
    plans, *carried = step.mapaccum("descent_steps", iterations, 3 + len(moments))(
        chain.U, *start, chain.U, ca.inf, *others, eta, low, high
    )
    bests, lowests, energies = carried[-3:]
    final = plans[:, -n:]
    # The final plan's energy from the same rollout Function as the prediction below: one
    # compiled body called twice keeps the kernel's code small (it must stay in the caches).
    final_S, final_R, _ = chain.rollout(chain.x0, chain.c0, final, chain.theta, chain.norm)
    final_energy = chain.energy_expression(final_S, final_R)
    chosen = ca.if_else(final_energy < lowests[-1], final, bests[:, -n:])
    theta_predict = ca.MX.sym("theta_predict", chain.graph.n_weights)
    S, R, contexts = chain.rollout(chain.x0, chain.c0, chosen, theta_predict, chain.norm)
    return ca.Function(
        f"{step.name().removesuffix('_keeping_best')}_x{iterations}",
        [chain.U, *others, eta, low, high, theta_predict],
        [plans, ca.horzcat(energies, final_energy), chosen, S, R, contexts],
        ["U", *_names(chain), "eta", "low", "high", "theta_predict"],
        ["plans", "energies", "best", "S", "R", "contexts"],
    )


class GradientDescent(Solver):
    """The paper's descent: fixed iterations fused in compiled code, or stepwise from Python
    when it may stop early (`tolerance`, `min_improvement`)."""

    def __init__(self, chain: ModelChain, config: DescentSettings) -> None:
        super().__init__(chain, config)
        arch = chain.graph.arch
        rule = config.step_rule
        single = descent_step(chain, config.gradient, rule)
        stops_early = config.tolerance > 0 or config.min_improvement > 0
        self.fused = (  # fixed-iteration descents loop in compiled code, not in Python
            not stops_early
            and single.is_a("SXFunction")
            and 0 < config.iterations * config.horizon * arch.action_dim <= FUSED_PLAN_ENTRIES
        )
        function = (
            fused_descent(chain, config.gradient, rule, config.iterations) if self.fused else single
        )
        stages = np.arange(1, config.horizon + 1)
        self.eta = config.step_size * config.step_decay**stages  # eta(tau), section 3
        self.kernel = PlanningKernel(function, config.jit, {"eta": self.eta})
        self.moment_names = [str(x.name()) for x in _moments(chain, rule)]

    @property
    def kernels(self) -> tuple[Kernel, ...]:
        return (self.kernel,)

    def solve(self, initial: NDArray, problem: PlanningProblem) -> Outcome:
        self.kernel.bind(problem, initial)
        kernel, config = self.kernel, self.config
        if self.fused:
            kernel.set_named({"theta_predict": problem.theta_predict})
            kernel.trigger()
            plans, energies, best, *predictions = kernel.outputs
            trace = energies.ravel().tolist()
            index, status = best_index(trace, "max_iterations")  # the kernel's choice, `best`
            n = config.horizon
            recorded = []
            if config.record_plans:
                recorded = [initial] + [
                    plans[:, k * n : (k + 1) * n].copy() for k in range(len(trace) - 1)
                ]
            return Outcome(
                best.copy(),
                trace,
                config.iterations,
                status,
                recorded,
                trace[index],
                tuple(predictions),
            )
        return self._stepwise(initial)

    def _stepwise(self, initial: NDArray) -> Outcome:
        """One kernel call per iteration, stopping once the energy stops changing."""
        kernel, config = self.kernel, self.config
        carried = [  # (input, output) pairs a step hands to the next: the plan, the moments
            (kernel.inputs[kernel.index[name]], kernel.outputs[kernel.index_out[f"{name}_next"]])
            for name in ("U", *self.moment_names)
        ]
        for moment, _ in carried[1:]:
            moment[...] = 0.0
        plan, energy = carried[0][0], kernel.outputs[kernel.index_out["E"]]
        best, best_energy = plan.copy(), np.inf
        every, trace, status = [initial], [], "max_iterations"
        deadline = Deadline(config.time_limit)
        for k in range(config.iterations + 1):
            kernel.trigger()  # energy of `plan`, the stepped plan and the moments after
            trace.append(float(energy[0, 0]))
            if trace[-1] < best_energy:
                best[...], best_energy = plan, trace[-1]
            if k < config.iterations and deadline.passed:
                status = TIME_LIMIT
                break
            if k > 0:
                gain = trace[-2] - trace[-1]
                if config.tolerance > 0 and abs(gain) <= config.tolerance * abs(trace[-2]):
                    status = "converged"
                    break
                if config.min_improvement > 0 and gain < config.min_improvement:
                    status = "stalled"
                    break
            if k == config.iterations:
                break
            for current, following in carried:
                current[...] = following
            if config.record_plans:
                every.append(plan.copy())
        status = best_index(trace, status)[1]
        return Outcome(best, trace, len(trace) - 1, status, every, best_energy)
