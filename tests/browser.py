"""Headless Chromium (Debian's package, installed by `make test` where it can) for the tests
that look at pages as a browser renders them, with no network but loopback."""

from __future__ import annotations

import shutil
import subprocess

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
MISSING = "no chromium binary (apt-get install chromium; make test does)"


def rendered(url: str, budget_ms: int = 15000) -> str:
    """The DOM after the page's scripts ran, every host but loopback unresolvable."""
    return subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
            f"--virtual-time-budget={budget_ms}",
            "--dump-dom",
            url,
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
