"""How long one step of an agent takes on this machine, predicted before the agent exists: the
step-time model, behind the cap on what a creation request may ask for.

A step plans (the descent, or a sampler) and learns (the world model and its twin, the
cost-to-go, the experience network). Each part's time is a measured rate times a count of
network weights touched. The rates are those of the slowest path an agent runs on: the
interpreted CasADi graph (while its C compiles, or without gcc), and past
`models.chain.EXPAND_LIMIT` the MX graph. They were fitted on this project's 2-core machine,
2026-12-16, to whole steps timed by `worldplan bench step-time` (seven agents from the default
to a predicted second, `docs/data/bench/step_time.json`), rounded up so that the prediction
bounds the measured median; compiled kernels, what an agent normally runs on, are 3-6x
faster (scratch timings of the default case: a plan 0.052 ms compiled against 0.26 ms
interpreted, a model step 0.12 against 0.19 ms, a TD step 0.31 against 0.94 ms).
"""

from __future__ import annotations

from dataclasses import dataclass

from worldplan.models.networks import Network

PLAN_SECONDS = 70e-9
"""Per stage x (iteration + 1) x model weight: one energy-and-gradient evaluation."""
ROLLOUT_SECONDS = 12e-9
"""Per sample x iteration x stage x model weight: a sampler's energy (a third of the above)."""
TRAIN_SECONDS = 45e-9
"""Per gradient step x sample x window x weight: the world model and the experience network."""
TD_SECONDS = 60e-9
"""Per TD step x sample x weight of the cost-to-go (J now and the target copy n steps on)."""
MAX_STEP_SECONDS = 1.0
"""The cap: a step (plan and learning) costs at most this much on the slowest path."""
MAX_BATCH_SECONDS = 10.0
"""The cap on one batch of recorded transitions: learning from it costs at most this much."""


@dataclass(frozen=True)
class StepTime:
    """Predicted seconds per step, by part."""

    plan: float
    model_training: float
    value_training: float
    experience_training: float

    @property
    def per_transition(self) -> float:
        """Learning from one recorded transition: the world model's and the cost-to-go's
        gradient steps."""
        return self.model_training + self.value_training

    @property
    def total(self) -> float:
        """The whole step."""
        return self.plan + self.model_training + self.value_training + self.experience_training

    def parts(self) -> str:
        """Each part, for an error message."""
        return ", ".join(
            f"{name.replace('_', ' ')} {getattr(self, name):.2g} s"
            for name in ("plan", "model_training", "value_training", "experience_training")
            if getattr(self, name) > 0
        )


def mlp_weights(sizes: list[int] | tuple[int, ...]) -> int:
    """Weights and biases of the core's fully connected network with these layer sizes
    (its count does not depend on the activations)."""
    return Network(sizes, ["linear"] * (len(sizes) - 1)).n_weights


def step_time(
    *,
    horizon: int,
    iterations: int,
    rollouts: int,
    model_weights: int,
    model_updates: int,
    twin: bool,
    value_weights: int,
    value_updates: int,
    value_batch: int,
    experience_weights: int,
    experience_batch: int,
    drive_weights: int = 0,
    value_window: int = 1,
    value_backups: int = 0,
    experience_backups: int = 0,
    proposals: int = 0,
) -> StepTime:
    """The step-time model: `rollouts` is samples x sampling iterations (0 for the descent);
    `model_updates` is updates per transition x batch x window; a zero weight count means
    the part is off. `drive_weights` counts both of the novelty drive's networks: every stage
    of a plan runs them, and every TD step scores the `value_window` next states of each
    sample and trains on its first; `value_backups` actions per sample each run the world
    model and J once more; every sample of the experience network's batch runs the world
    model `experience_backups` times more, and J once, with its value term; `proposals` whole
    plans of the experience network are rolled through the chain per step (beside the
    model, each stage runs the network)."""
    per_stage = model_weights + drive_weights
    plan = PLAN_SECONDS * horizon * (iterations + 1) * per_stage
    plan += ROLLOUT_SECONDS * rollouts * horizon * per_stage
    plan += ROLLOUT_SECONDS * proposals * horizon * (per_stage + experience_weights)
    td_weights = value_weights + drive_weights * (value_window + 1)
    td_weights += value_backups * (model_weights + value_weights)
    return StepTime(
        plan=plan,
        model_training=TRAIN_SECONDS * model_updates * model_weights * (2 if twin else 1),
        value_training=TD_SECONDS * value_updates * value_batch * td_weights,
        experience_training=TRAIN_SECONDS
        * experience_batch
        * (
            experience_weights
            + experience_backups * (experience_weights + model_weights)
            + (value_weights if experience_backups else 0)
        ),
    )
