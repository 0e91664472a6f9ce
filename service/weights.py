"""Export and import of an agent's learned numbers as JSON (GET/PUT .../model)."""

from __future__ import annotations

import numpy as np

from worldplan.models import validation as check
from worldplan.models.errors import InvalidArgument
from worldplan.service.agent import ServedAgent
from worldplan.service.schemas import ModelWeights, NormalizerState


def _state(normalizer) -> NormalizerState:
    return NormalizerState(
        count=normalizer.count, mean=normalizer.mean.tolist(), m2=normalizer.m2.tolist()
    )


def _checked(field: str, given: NormalizerState, size: int) -> dict[str, np.ndarray]:
    """A normaliser state from JSON, checked as data: the vectors against `size`, the count
    within float's exact integers, m2 non-negative."""
    count = check.non_negative_int(f"{field}.count", given.count)
    if count > 2**53:
        raise InvalidArgument(f"{field}.count", count, "must be at most 2^53")
    m2 = check.array(f"{field}.m2", given.m2, (size,), bound=np.inf)
    if np.any(m2 < 0):
        raise InvalidArgument(f"{field}.m2", given.m2, "must be >= 0 (a sum of squares)")
    if np.any(m2 > max(count, 1) * (2 * check.MAX_VALUE) ** 2):
        raise InvalidArgument(f"{field}.m2", given.m2, "exceeds count x (2 MAX_VALUE)^2")
    return {
        "count": np.array(count),
        "mean": check.array(f"{field}.mean", given.mean, (size,)),
        "m2": m2,
    }


def _weights(field: str, given: list[float], shape: tuple[int, ...]) -> np.ndarray:
    return check.array(field, given, shape, bound=check.MAX_WEIGHT)


def export_weights(agent: ServedAgent) -> ModelWeights:
    """Weights, twin weights, normaliser statistics and the experience network, after the
    gradient steps a step left for later (the caller holds the agent's lock)."""
    agent.train_pending()
    model, experience = agent.model, agent.experience
    return ModelWeights(
        theta=model.theta.tolist(),
        twin_theta=None if model.twin_theta is None else model.twin_theta.tolist(),
        normalizers={k: _state(v) for k, v in model.normalizers.items()},
        experience_phi=None if experience is None else experience.phi.tolist(),
        experience_normalizer=None if experience is None else _state(experience.normalizer),
        value_phi=None if agent.value is None else agent.value.phi.tolist(),
        value_phi_target=None if agent.value is None else agent.value.phi_target.tolist(),
        value_updates=None if agent.value is None else agent.value.updates,
        **_novelty_export(agent),
    )


def _novelty_export(agent: ServedAgent) -> dict:
    novelty = None if agent.value is None else agent.value.novelty
    if novelty is None:
        return {}
    return {
        "novelty_psi": novelty.psi.tolist(),
        "novelty_chi": novelty.chi.tolist(),
        "novelty_mean_error": novelty.mean_error,
    }


def import_weights(agent: ServedAgent, body: ModelWeights) -> None:
    """Check every field as data (shapes, ranges, consistency), then replace them all: a field
    is either applied or refused with the agent unchanged, never silently ignored. Runs after
    the gradient steps a step left for later, so that none lands on the imported weights;
    the caller holds the agent's lock."""
    agent.train_pending()
    model, experience = agent.model, agent.experience
    theta = _weights("theta", body.theta, model.theta.shape)
    twin = None
    if model.twin_theta is None and body.twin_theta is not None:
        raise InvalidArgument("twin_theta", "given", "this agent has no smoothed twin")
    if model.twin_theta is not None:
        if body.twin_theta is None:
            raise InvalidArgument("twin_theta", None, "this agent has a smoothed twin")
        twin = _weights("twin_theta", body.twin_theta, model.twin_theta.shape)
    if set(body.normalizers) != set(model.normalizers):
        raise InvalidArgument("normalizers", sorted(body.normalizers), "needs s, a, y and r")
    stats = {
        key: _checked(f"normalizers.{key}", body.normalizers[key], normalizer.size)
        for key, normalizer in model.normalizers.items()
    }
    phi, experience_stats = None, None
    if experience is None:
        for name in ("experience_phi", "experience_normalizer"):
            if getattr(body, name) is not None:
                raise InvalidArgument(name, "given", "this agent has no experience network")
    if experience is not None and body.experience_phi is not None:
        phi = _weights("experience_phi", body.experience_phi, experience.phi.shape)
    if experience is not None and body.experience_normalizer is not None:
        experience_stats = _checked(
            "experience_normalizer", body.experience_normalizer, experience.normalizer.size
        )
    value_arrays = _value_arrays(agent, body)
    drive = _novelty_arrays(agent, body)
    model.theta[:] = theta
    if value_arrays is not None:
        value = agent.value
        value.phi[:], value.phi_target[:] = value_arrays
        trained = max(value.updates, value.config.min_transitions)  # without a count: trained
        value.updates = trained if body.value_updates is None else body.value_updates
    if drive is not None:
        novelty = agent.value.novelty
        novelty.psi[:], novelty.chi[:] = drive
        novelty.mean_error = body.novelty_mean_error
    if twin is not None:
        model.twin_theta[:] = twin
    for key, state in stats.items():
        model.normalizers[key].load_state_dict(state)
    model.invalidate_norm()
    if phi is not None:
        experience.phi[:] = phi
    if experience_stats is not None:
        experience.normalizer.load_state_dict(experience_stats)


def _value_arrays(agent: ServedAgent, body: ModelWeights) -> tuple[np.ndarray, np.ndarray] | None:
    """The cost-to-go's weights and target copy from `body`, checked (None if not given)."""
    value = agent.value
    shapes = None if value is None else (value.phi.shape, value.phi_target.shape)
    names = ("value_phi", "value_phi_target")
    return _pair(body, names, shapes, "this agent has no cost-to-go")


def _novelty_arrays(agent: ServedAgent, body: ModelWeights) -> tuple[np.ndarray, np.ndarray] | None:
    """The novelty drive's predictor and target weights from `body`, checked (None if not
    given; e_bar comes with them)."""
    novelty = None if agent.value is None else agent.value.novelty
    shapes = None if novelty is None else (novelty.psi.shape, novelty.chi.shape)
    drive = _pair(body, ("novelty_psi", "novelty_chi"), shapes, "this agent has no novelty drive")
    if drive is None and body.novelty_mean_error is not None:
        name = "novelty_psi" if novelty is None else "novelty_mean_error"
        reason = "this agent has no novelty drive" if novelty is None else "give novelty_psi too"
        raise InvalidArgument(name, "given", reason)
    return drive


def _pair(
    body: ModelWeights, names: tuple[str, str], shapes: tuple | None, missing: str
) -> tuple[np.ndarray, np.ndarray] | None:
    """Two weight vectors that come together (a network and its twin), checked against
    `shapes`; refused with `missing` when the agent has no such network (shapes None)."""
    first, second = (getattr(body, name) for name in names)
    given = first is not None or second is not None
    if shapes is None and given:
        raise InvalidArgument(names[0], "given", missing)
    if shapes is None or not given:
        return None
    if first is None or second is None:
        raise InvalidArgument(names[0], "one of two", f"give {names[0]} and {names[1]}")
    return _weights(names[0], first, shapes[0]), _weights(names[1], second, shapes[1])
