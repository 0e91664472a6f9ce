"""Start the worldplan service on a free loopback port, as a separate process.

The embedded default for simulator scripts and the service benchmark: they still talk to it
over real HTTP, exactly as to a server started by hand.
"""

from __future__ import annotations

import os
import socket
import ssl
import subprocess
import sys
import time
from pathlib import Path

import httpx


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class LocalServer:
    """`worldplan serve` in a child process; a context manager yielding its base URL."""

    name = "worldplan serve"
    """What the child is called in errors."""

    def __init__(
        self,
        port: int | None = None,
        env: dict[str, str] | None = None,
        startup_timeout: float = 60.0,
        output: Path | None = None,
        ca_bundle: str | None = None,
    ) -> None:
        """`output`: a file that the server's stdout and stderr are appended to (default:
        this process's); `ca_bundle`: the authority to trust when `env` makes it serve TLS
        (WORLDPLAN_SSL_CERTFILE)."""
        self.port = port or free_port()
        tls = "WORLDPLAN_SSL_CERTFILE" in (env or {})
        self.url = f"{'https' if tls else 'http'}://127.0.0.1:{self.port}"
        self.output = output
        self.verify = ssl.create_default_context(cafile=ca_bundle) if ca_bundle else True
        self.env = {
            "WORLDPLAN_DATA": ":memory:",
            "WORLDPLAN_PARENT_PID": str(os.getpid()),
            **(env or {}),
        }
        """The server's environment over this one's; its agents live in memory unless
        `env` names a WORLDPLAN_DATA folder (a launched server serves one run), and it
        shuts down when this process is gone, however it ended."""
        self.startup_timeout = startup_timeout
        self._process: subprocess.Popen | None = None
        self._log = None

    def command(self) -> list[str]:
        """The child's command line."""
        return [
            sys.executable,
            "-m",
            "worldplan.cli.main",
            "serve",
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
        ]

    def start(self) -> str:
        """Launch and wait until /healthz answers."""
        streams = {}
        if self.output is not None:
            self._log = self.output.open("ab")
            streams = {"stdout": self._log, "stderr": subprocess.STDOUT}
        self._process = subprocess.Popen(self.command(), env={**os.environ, **self.env}, **streams)
        deadline = time.monotonic() + self.startup_timeout
        while time.monotonic() < deadline:
            if self._process.poll() is not None:
                raise RuntimeError(f"{self.name} exited with {self._process.returncode}")
            try:
                healthz = httpx.get(self.url + "/healthz", timeout=1.0, verify=self.verify)
                if healthz.status_code == 200:
                    return self.url
            except httpx.HTTPError:
                time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"{self.name} did not answer on {self.url}")

    def stop(self) -> int | None:
        """Terminate the child (SIGTERM), wait for it and return its exit status (None if
        it never started); one that has not stopped after 10 s is killed."""
        if self._process is not None and self._process.poll() is None:
            self._process.terminate()
            try:
                self._process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
        if self._log is not None:
            self._log.close()
        return None if self._process is None else self._process.returncode

    @property
    def pid(self) -> int | None:
        """The child's process id, once started."""
        return None if self._process is None else self._process.pid

    def kill(self) -> None:
        """SIGKILL the child, as a crash would, and wait for it."""
        if self._process is not None and self._process.poll() is None:
            self._process.kill()
            self._process.wait()

    def __enter__(self) -> str:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
