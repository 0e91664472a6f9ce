"""One source for every default: the service's settings show the core's defaults, and its
caps lie within the core's own."""

from __future__ import annotations

import dataclasses
import typing

import pytest

from worldplan.models import ExperienceConfig, ModelConfig, Objective, PlannerConfig, StateTerm
from worldplan.models import planner as core_planner
from worldplan.models import world_model as core_model
from worldplan.models.networks import ACTIVATIONS
from worldplan.models.objective import LOSSES
from worldplan.models.solvers import SOLVERS
from worldplan.models.solvers.descent import STEP_RULES
from worldplan.models.value import ValueConfig
from worldplan.service import schemas

PAIRS = [
    (schemas.ModelSettings, ModelConfig),
    (schemas.PlannerSettings, PlannerConfig),
    (schemas.ExperienceSettings, ExperienceConfig),
    (schemas.ValueSettings, ValueConfig),
    (schemas.ObjectiveSchema, Objective),
    (schemas.StateTermSchema, StateTerm),
]


@pytest.mark.parametrize(("settings", "config"), PAIRS, ids=lambda c: c.__name__)
def test_every_setting_defaults_to_the_core_s_default(settings, config):
    fields = {f.name for f in dataclasses.fields(config)}
    shared = [name for name in settings.model_fields if name in fields]
    assert shared, "the settings mirror the config"
    for name in shared:
        field = settings.model_fields[name]
        if field.is_required():  # required in both (StateTerm's coefficients)
            continue
        assert field.default == schemas.core(config, name), f"{settings.__name__}.{name}"


def test_a_body_with_no_settings_builds_the_core_s_default_configs():
    request = schemas.AgentCreate(state_dim=3, action_dim=2)
    built = request.to_core(jit=False)
    expected = ModelConfig(state_dim=3, action_dim=2, jit=False)
    for field in dataclasses.fields(ModelConfig):
        if field.name not in ("seed", "jit"):
            assert getattr(built.model, field.name) == getattr(expected, field.name), field.name
    planner = PlannerConfig(jit=False)
    for field in dataclasses.fields(PlannerConfig):
        if field.name not in ("jit", "action_low", "action_high", "record_plans"):
            assert getattr(built.planner, field.name) == getattr(planner, field.name), field.name


@pytest.mark.parametrize(
    ("service_cap", "core_cap"),
    [
        (schemas.MAX_DIM, core_model.MAX_DIM),
        (schemas.MAX_HIDDEN_UNITS, core_model.MAX_HIDDEN_UNITS),
        (schemas.MAX_HIDDEN_LAYERS, core_model.MAX_HIDDEN_LAYERS),
        (schemas.MAX_HORIZON, core_planner.MAX_HORIZON),
        (schemas.MAX_ITERATIONS, core_planner.MAX_ITERATIONS),
        (schemas.MAX_SAMPLES, core_planner.MAX_SAMPLES),
        (schemas.MAX_TERMS, core_planner.MAX_OBJECTIVE_TERMS),
    ],
)
def test_the_service_caps_lie_within_the_core_s(service_cap, core_cap):
    """The service bounds the work a request may ask for more tightly than the library."""
    assert service_cap <= core_cap


REQUIRED = {ModelConfig: {"state_dim": 2, "action_dim": 1}, StateTerm: {"coefficients": (1.0,)}}


def _choice_fields():
    for settings, config in PAIRS:
        fields = {f.name for f in dataclasses.fields(config)}
        for name, field in settings.model_fields.items():
            if name in fields and typing.get_origin(field.annotation) is typing.Literal:
                yield settings, config, name, typing.get_args(field.annotation)


@pytest.mark.parametrize(
    ("settings", "config", "name", "choices"),
    list(_choice_fields()),
    ids=lambda v: v.__name__ if isinstance(v, type) else str(v),
)
def test_every_choice_the_schema_offers_is_the_core_s(settings, config, name, choices):
    """Each choice the contract lists builds the core's config; a choice outside the list
    is one the core refuses too, naming the field."""
    for choice in choices:
        config(**REQUIRED.get(config, {}), **{name: choice})
    with pytest.raises(ValueError, match=name):
        config(**REQUIRED.get(config, {}), **{name: "not-a-choice"})


def test_the_schema_s_choice_lists_equal_the_core_s():
    def offered(settings, name):
        return set(typing.get_args(settings.model_fields[name].annotation))

    assert offered(schemas.PlannerSettings, "solver") == set(SOLVERS)
    assert offered(schemas.PlannerSettings, "step_rule") == set(STEP_RULES)
    assert offered(schemas.PlannerSettings, "gradient") == set(core_planner.MODES)
    assert offered(schemas.ModelSettings, "activation") == set(ACTIVATIONS)
    assert offered(schemas.ValueSettings, "activation") == set(ACTIVATIONS)
    assert offered(schemas.ObjectiveSchema, "reinforcement_loss") == set(LOSSES)


ALONGSIDE = {"samples": {"elites": 1}, "window": {"kind": "elman"}}
"""What a bound needs beside it: elites within samples; a window needs a recurrent model."""


def _bounded_fields():
    import annotated_types

    for settings, config in PAIRS:
        fields = {f.name for f in dataclasses.fields(config)}
        for name, field in settings.model_fields.items():
            if name not in fields:
                continue
            for bound in field.metadata:
                if isinstance(bound, annotated_types.Ge):
                    yield settings, config, name, bound.ge
                elif isinstance(bound, annotated_types.Le):
                    yield settings, config, name, bound.le
                elif isinstance(bound, annotated_types.Gt):
                    yield settings, config, name, bound.gt + 1e-9
                elif isinstance(bound, annotated_types.Lt):
                    yield settings, config, name, bound.lt - 1e-9


@pytest.mark.parametrize(
    ("settings", "config", "name", "value"),
    list(_bounded_fields()),
    ids=lambda v: v.__name__ if isinstance(v, type) else str(v),
)
def test_every_bound_the_schema_allows_the_core_accepts(settings, config, name, value):
    """The schema's bounds are the core's or tighter: a value at a bound of the contract
    builds the core's config (a request within the contract is never refused by the core for
    that field alone)."""
    if isinstance(schemas.core(config, name), int) and not isinstance(value, bool):
        value = int(value) if float(value).is_integer() else value
    config(**REQUIRED.get(config, {}), **ALONGSIDE.get(name, {}), **{name: value})
