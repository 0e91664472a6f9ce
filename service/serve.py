"""`worldplan serve`: the service's start-up, below the command line that calls it.

uvicorn runs the app of `service.main` in this process, with uvloop and the hardened
httptools protocol; agents kept in a store come back before the port opens.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import uvicorn

from models.kernel import remove_stale_partials
from service.protocol import HardenedHttpTools
from service.settings import Settings
from service.store import FILE_NAME, MEMORY, StoreError


def uvicorn_options() -> dict:
    """How `worldplan serve` runs uvicorn (the service benchmark's floor app runs the same):
    uvloop, and httptools with problem+json 400s and caps on header size and time."""
    return {"loop": "uvloop", "http": HardenedHttpTools, "access_log": False, "env_file": None}


def _exit_cleanly(signum: int, frame: object) -> None:
    raise SystemExit(0)


def _exit_with(parent: int) -> None:
    """Send this process SIGTERM (a graceful shutdown) once `parent` is no longer its
    parent: the launcher died, even by SIGKILL, and the server was handed to init."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def serve(flags: dict[str, Any], version: str) -> None:
    """Open the store, bring every stored agent back, then run uvicorn on the app; `flags`
    (None: not given) go over the WORLDPLAN_* settings."""

    remove_stale_partials()  # libraries half-written by a compiler killed with its server
    # uvicorn shuts down gracefully on SIGTERM, then raises the signal again under the
    # handler it found: this one makes that a clean exit (status 0) rather than death by
    # signal (-15).
    signal.signal(signal.SIGTERM, _exit_cleanly)

    overrides = {k: v for k, v in flags.items() if v is not None}
    settings = Settings(**overrides)
    if settings.workers > 1:
        raise SystemExit(
            f"worldplan serve: --workers {settings.workers}: agents live in one process, so "
            "a second worker would serve none of the first one's agents; run one worker"
        )
    if settings.parent_pid is not None:
        _exit_with(settings.parent_pid)
    for key, value in overrides.items():  # the app uvicorn imports reads these
        os.environ[f"WORLDPLAN_{key.upper()}"] = str(value)
    from service.main import app  # the very app uvicorn serves (one process, one import)

    try:  # stored agents come back here, so that a bad store ends in one line
        app.state.registry.open()
    except StoreError as exc:
        raise SystemExit(f"worldplan serve: {exc}") from None
    url = f"http://{settings.host}:{settings.port}"
    where = "in memory" if settings.data == MEMORY else f"in {Path(settings.data) / FILE_NAME}"
    print(
        f"worldplan {version} serving on {url} (docs: {url}/docs), agents kept {where}; "
        "Ctrl-C stops it",
        flush=True,
    )
    uvicorn.run(
        "service.main:app",
        host=settings.host,
        port=settings.port,
        workers=settings.workers,
        log_level=settings.log_level,
        ws_max_size=2 * settings.max_body_bytes,  # over the cap: a 413 message; far over: 1009
        timeout_keep_alive=5,  # an idle keep-alive connection closes after 5 s
        limit_concurrency=512,  # connections and tasks past it get a 503 at once
        timeout_graceful_shutdown=30,  # in-flight requests finish, then agents snapshot
        **uvicorn_options(),
    )
