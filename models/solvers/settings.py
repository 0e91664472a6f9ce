"""What each solver reads of the planner's settings (`PlannerConfig.descent`, `.sampling`
and `.ipopt` make them): a solver takes only its own."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class DescentSettings:
    """The paper's gradient descent through the chain."""

    horizon: int
    iterations: int
    """Gradient steps per plan; 0 keeps the initial plan."""
    step_rule: str
    """"adam" or "fixed" (`descent.STEP_RULES`)."""
    step_size: float
    """eta0 of eta(tau) = eta0 * step_decay^tau."""
    step_decay: float
    gradient: str
    """"reverse" or "forward" (`chain.MODES`)."""
    tolerance: float
    """Stop once an iteration's relative energy change is below this (0: never)."""
    min_improvement: float
    """Stop once an iteration lowers the energy by less than this (0: never)."""
    record_plans: bool
    time_limit: float
    """Seconds the stepwise descent may take."""
    jit: bool


@dataclass(frozen=True, slots=True)
class SamplingSettings:
    """The sampling solvers: CEM and MPPI (and CEM before a descent)."""

    samples: int
    iterations: int
    elites: int
    initial_std: float
    """Std of the first samples around the warm start, in half action ranges."""
    momentum: float
    """CEM's smoothing of mean and std between iterations."""
    temperature: float
    """MPPI's lambda in units of the std of the population's energies."""
    seed: int
    time_limit: float
    jit: bool


@dataclass(frozen=True, slots=True)
class IpoptSettings:
    """IPOPT, for comparison."""

    iterations: int
    """Its iteration limit."""
    max_wall_time: float
    """Its time limit in seconds."""
