"""The service's client: typed calls over HTTP and the WebSocket, and a launcher for a local
server. It needs only httpx and websockets, and imports nothing else of this project."""

from client.http import PlannerClient, PlannerError, StepReply, StepStream, Transition
from client.local_server import LocalServer, free_port


def version() -> str:
    """The installed worldplan's version ("unknown" when run from a bare checkout)."""
    from importlib import metadata

    try:
        return metadata.version("worldplan")
    except metadata.PackageNotFoundError:
        return "unknown"


__all__ = [
    "LocalServer",
    "PlannerClient",
    "PlannerError",
    "StepReply",
    "StepStream",
    "Transition",
    "free_port",
    "version",
]
