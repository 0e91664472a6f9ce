"""`worldplan serve`: the service's start-up, below the command line that calls it.

uvicorn runs the app of `service.main` in this process, with uvloop and the hardened
httptools protocol; agents kept in a store come back before the port opens.
"""

from __future__ import annotations

import ipaddress
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import uvicorn

from worldplan.models import cpu
from worldplan.models.kernel import remove_stale_partials
from worldplan.service.auth import tokens_from_environment
from worldplan.service.hosts import LOCAL, connect
from worldplan.service.protocol import HardenedHttpTools
from worldplan.service.settings import Settings
from worldplan.service.store import FILE_NAME, MEMORY, StoreError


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


def _join_ray(address: str) -> str:
    """Connect this process to Ray (a new local instance for `local`); the address of the
    cluster's head, for the worker processes to join."""
    try:
        import ray
    except ImportError:
        raise SystemExit("worldplan serve: --ray needs Ray: pip install 'worldplan[ray]'") from None

    try:
        connect(ray, None if address == LOCAL else address)
    except ConnectionError as exc:
        raise SystemExit(f"worldplan serve: {exc}") from None
    signal.signal(signal.SIGTERM, _exit_cleanly)  # ray.init put its own (exit status 15)
    return ray.get_runtime_context().gcs_address


def _where(settings: Settings) -> str:
    """Where the agents live and are kept, for the start-up line."""
    if settings.database is not None:
        kept = f"kept in {settings.database.rpartition('@')[2]}"
    elif settings.data == MEMORY:
        kept = "kept in memory"
    else:
        kept = f"kept in {Path(settings.data) / FILE_NAME}"
    if settings.ray is not None:
        return f"agents in Ray actors, {kept}"
    return f"agents {kept}"


def _check_access(settings: Settings) -> None:
    """Refuse, in one line, what would let anyone who reaches the port do anything: a
    non-loopback address or Ray without tokens (unless `insecure`), a tokens file that is
    not valid, a certificate without its key."""
    try:
        tokens = tokens_from_environment(settings.tokens)
    except ValueError as exc:
        raise SystemExit(f"worldplan serve: {exc}") from None
    if (settings.ssl_certfile is None) != (settings.ssl_keyfile is None):
        raise SystemExit("worldplan serve: TLS needs both --ssl-certfile and --ssl-keyfile")
    if tokens is not None or settings.insecure:
        return
    if not _loopback(settings.host):
        raise SystemExit(
            f"worldplan serve: --host {settings.host} without --tokens would let anyone who "
            "reaches it create, read and delete every agent; give --tokens FILE, or --insecure "
            "if that is what you want"
        )
    if settings.ray is not None:
        raise SystemExit(
            "worldplan serve: --ray without --tokens: the cluster's agents would be open to "
            "any process that reaches the port; give --tokens FILE, or --insecure"
        )


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: not known to be loopback
        return False


def _settled(flags: dict[str, Any]) -> tuple[Settings, str | None]:
    """The settings of `flags` over WORLDPLAN_*, checked, and handed to the app uvicorn
    imports through the environment (Ray joined first, so that workers join its instance);
    the folder of the workers' shared metrics, if more than one."""
    overrides = {k: v for k, v in flags.items() if v is not None}
    settings = Settings(**overrides)
    if settings.workers > 1 and settings.ray is None:
        raise SystemExit(
            f"worldplan serve: --workers {settings.workers}: agents live in one process, so "
            "a second worker would serve none of the first one's agents; run one worker, "
            "or --ray (each agent in a Ray actor, any worker reaching it)"
        )
    _check_access(settings)
    if settings.parent_pid is not None:
        _exit_with(settings.parent_pid)
    if settings.ray is not None:
        overrides["ray"] = _join_ray(settings.ray)  # workers join the instance started here
    for key, value in overrides.items():  # the app uvicorn imports reads these
        os.environ[f"WORLDPLAN_{key.upper()}"] = str(value)
    shared = None
    if settings.workers > 1:  # every worker's metrics in one folder, summed at /metrics
        shared = tempfile.mkdtemp(prefix="worldplan-metrics-")
        os.environ["PROMETHEUS_MULTIPROC_DIR"] = shared
    return settings, shared


def serve(flags: dict[str, Any], version: str) -> None:
    """Open the store, bring every stored agent back, then run uvicorn on the app; `flags`
    (None: not given) go over the WORLDPLAN_* settings."""

    remove_stale_partials()  # libraries half-written by a compiler killed with its server
    # uvicorn shuts down gracefully on SIGTERM, then raises the signal again under the
    # handler it found: this one makes that a clean exit (status 0) rather than death by
    # signal (-15).
    signal.signal(signal.SIGTERM, _exit_cleanly)

    settings, shared = _settled(flags)
    from worldplan.service.main import app  # the very app uvicorn serves (one process, one import)

    if not cpu.pinned():  # NPY_DISABLE_CPU_FEATURES set otherwise by the environment
        print(
            "worldplan serve: numpy runs its AVX-512 kernels here, so runs will differ in the "
            "last bit from machines without them (models/cpu.py)",
            file=sys.stderr,
            flush=True,
        )

    try:  # stored agents come back here, so that a bad store ends in one line
        app.state.agents.open()
    except StoreError as exc:
        raise SystemExit(f"worldplan serve: {exc}") from None
    scheme = "https" if settings.ssl_certfile else "http"
    url = f"{scheme}://{settings.host}:{settings.port}"
    print(
        f"worldplan {version} serving on {url} (docs: {url}/docs), {_where(settings)}; "
        "Ctrl-C stops it",
        flush=True,
    )
    try:
        uvicorn.run(
            "worldplan.service.main:app",
            host=settings.host,
            port=settings.port,
            workers=settings.workers,
            log_level=settings.log_level,
            ws_max_size=2 * settings.max_body_bytes,  # over the cap: 413 message; far over: 1009
            timeout_keep_alive=5,  # an idle keep-alive connection closes after 5 s
            limit_concurrency=512,  # connections and tasks past it get a 503 at once
            timeout_graceful_shutdown=30,  # in-flight requests finish, then agents snapshot
            ssl_certfile=settings.ssl_certfile,
            ssl_keyfile=settings.ssl_keyfile,
            **uvicorn_options(),
        )
    finally:  # uvicorn ends by raising the signal it caught: SystemExit from _exit_cleanly
        if settings.ray == LOCAL:  # the Ray instance started here ends with this process
            app.state.agents.snapshot_all()
        if shared is not None:
            shutil.rmtree(shared, ignore_errors=True)
