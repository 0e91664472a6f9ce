"""The checked-in OpenAPI contract matches the app, and the app honours it (schemathesis)."""

from __future__ import annotations

import json
from pathlib import Path

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

from service.app import create_app
from service.settings import Settings

SPEC = Path(__file__).parents[2] / "openapi" / "openapi.json"
app = create_app(Settings(jit=False))
schema = schemathesis.openapi.from_path(SPEC)
schema.app = app


def test_checked_in_spec_matches_the_served_one():
    served = json.loads(json.dumps(create_app().openapi(), sort_keys=True))
    assert json.loads(SPEC.read_text()) == served, "run `make openapi` and commit the result"


@schema.parametrize()
@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
def test_no_5xx_and_every_response_conforms(case):
    # Schema-valid bodies may still be refused with a 422 problem: a state term needs one
    # coefficient per state component, which no JSON schema can say. Every other check runs.
    case.call_and_validate(excluded_checks=[positive_data_acceptance])
