"""The service's client: typed calls over HTTP and the WebSocket, and a launcher for a local
server. It needs only httpx and websockets, and imports nothing else of this project."""

from worldplan.client.http import PlannerClient, PlannerError, StepReply, StepStream, Transition
from worldplan.client.local_server import LocalServer, free_port


def version() -> str:
    """The installed worldplan's version, or the client's when installed alone (`pip install
    ./client`); "unknown" when run from a bare checkout."""
    from importlib import metadata

    for distribution in ("worldplan", "worldplan-client"):
        try:
            return metadata.version(distribution)
        except metadata.PackageNotFoundError:
            pass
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
