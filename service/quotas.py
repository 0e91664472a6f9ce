"""How many agents a tenant may create a minute (`tenant_creations_per_minute`); how many it
may have at once is counted where the agents are kept (`service/registry.py`)."""

from __future__ import annotations

import math
import threading
import time
from collections import deque

from worldplan.models.errors import WorldplanError

WINDOW = 60.0


class TooManyCreations(WorldplanError):
    """A tenant's creations of the last minute are at its limit: 429, with Retry-After."""

    status = 429
    title = "Too many requests"

    def __init__(self, message: str, retry_after: float) -> None:
        super().__init__(message)
        self.headers = {"Retry-After": str(max(math.ceil(retry_after), 1))}


class CreationRate:
    """A sliding minute of each tenant's creations, in this process (a front of several
    counts its own)."""

    def __init__(self, per_minute: int | None) -> None:
        self.per_minute = per_minute
        self._times: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def admit(self, tenant: str) -> None:
        """Count one creation of `tenant`, or refuse it with `TooManyCreations`."""
        if self.per_minute is None:
            return
        now = time.monotonic()
        with self._lock:
            times = self._times.setdefault(tenant, deque())
            while times and now - times[0] >= WINDOW:
                times.popleft()
            if len(times) >= self.per_minute:
                retry = WINDOW - (now - times[0])
                raise TooManyCreations(
                    f"at most {self.per_minute} agents a minute per tenant, and "
                    f"{tenant or 'this client'!r} created them; try again in {math.ceil(retry)} s",
                    retry,
                )
            times.append(now)
