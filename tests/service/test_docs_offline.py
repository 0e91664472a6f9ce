"""/docs and /redoc render the contract's operations in a real browser with no network but
loopback: their scripts come from the app itself (headless Chromium, Debian's package,
installed by `make test` where it can)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
SPEC = json.loads((Path(__file__).parents[2] / "openapi" / "openapi.json").read_text())
OPERATIONS = {
    (method, path)
    for path, item in SPEC["paths"].items()
    for method in item
    if method != "parameters"
}

pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium binary (apt-get install chromium; make test does)"
)


def rendered(url: str) -> str:
    """The DOM after the page's scripts ran, every host but loopback unresolvable."""
    return subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
            "--virtual-time-budget=15000",
            "--dump-dom",
            url,
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout


def test_swagger_ui_renders_every_operation_offline(live_url):
    dom = rendered(f"{live_url}/docs")
    shown = set(re.findall(r'class="opblock opblock-(\w+)[^"]*"[^>]*>.*?data-path="([^"]+)"', dom))
    assert shown == OPERATIONS, OPERATIONS ^ shown


def test_redoc_renders_every_operation_offline(live_url):
    dom = rendered(f"{live_url}/redoc")
    ids = {op["operationId"] for item in SPEC["paths"].values() for op in item.values()}
    shown = set(re.findall(r'data-section-id="operation/([^"]+)"', dom))
    assert shown == ids, ids ^ shown
