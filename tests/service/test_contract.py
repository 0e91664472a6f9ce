"""The checked-in OpenAPI contract matches the app, and the app honours it (schemathesis)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.config import SchemathesisConfig

from worldplan.service.app import create_app
from worldplan.service.settings import Settings

SPEC = Path(__file__).parents[2] / "openapi" / "openapi.json"
app = create_app(Settings(jit=False))
# Statuses that are a correct answer beyond what a JSON schema can express: a valid-looking
# body may still name an unknown agent (404), exceed the byte cap (413) or be inconsistent
# across fields (422: a state term needs one coefficient per state component).
CONFIG = SchemathesisConfig.from_dict(
    {
        "checks": {
            "positive_data_acceptance": {"expected-statuses": ["2xx", 404, 409, 413, 422]},
            "negative_data_rejection": {"expected-statuses": [400, 404, 405, 413, 422]},
        }
    }
)
schema = schemathesis.openapi.from_path(SPEC, config=CONFIG)
schema.app = app
# The same contract against an app that checks tokens, called with one: still no 5xx.
TOKEN = "contract-token-0123456789abcdef"
_tokens = Path(tempfile.mkdtemp()) / "tokens"
_tokens.write_text(f"tester {TOKEN}\n")
guarded = schemathesis.openapi.from_path(SPEC, config=CONFIG)
guarded.app = create_app(Settings(jit=False, tokens=str(_tokens)))


def test_checked_in_spec_matches_the_served_one():
    served = json.loads(json.dumps(create_app().openapi(), sort_keys=True))
    assert json.loads(SPEC.read_text()) == served, "run `make openapi` and commit the result"


@schema.parametrize()
@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@pytest.mark.slow
def test_no_5xx_and_every_response_conforms(case):
    case.call_and_validate()


@guarded.parametrize()
@settings(max_examples=10, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@pytest.mark.slow
def test_no_5xx_with_a_token_either(case):
    case.call_and_validate(headers={"Authorization": f"Bearer {TOKEN}"})


def test_the_docs_pages_load_their_assets_from_the_app_not_a_cdn(client):
    import re

    for page in ("/docs", "/redoc"):
        html = client.get(page).text
        assets = re.findall(r'(?:src|href)="([^"]+\.(?:js|css))"', html)
        assert assets, page
        for asset in assets:
            assert asset.startswith("/"), f"{page} loads {asset} from elsewhere"
            served = client.get(asset)
            assert served.status_code == 200 and len(served.content) > 10_000, asset
