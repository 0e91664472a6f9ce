"""/docs and /redoc render the contract's operations in a real browser with no network but
loopback: their scripts come from the app itself (headless Chromium, Debian's package,
installed by `make test` where it can)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from tests.browser import CHROMIUM, MISSING, rendered

SPEC = json.loads((Path(__file__).parents[2] / "openapi" / "openapi.json").read_text())
OPERATIONS = {
    (method, path)
    for path, item in SPEC["paths"].items()
    for method in item
    if method != "parameters"
}

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason=MISSING)


def test_swagger_ui_renders_every_operation_offline(live_url):
    dom = rendered(f"{live_url}/docs")
    shown = set(re.findall(r'class="opblock opblock-(\w+)[^"]*"[^>]*>.*?data-path="([^"]+)"', dom))
    assert shown == OPERATIONS, OPERATIONS ^ shown


def test_redoc_renders_every_operation_offline(live_url):
    dom = rendered(f"{live_url}/redoc")
    ids = {op["operationId"] for item in SPEC["paths"].values() for op in item.values()}
    shown = set(re.findall(r'data-section-id="operation/([^"]+)"', dom))
    assert shown == ids, ids ^ shown
