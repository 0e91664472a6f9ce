"""The service's client: typed calls over HTTP and the WebSocket, and a launcher for a local
server. It needs only httpx and websockets, and imports nothing else of this project."""

from client.http import PlannerClient, PlannerError, StepReply, StepStream, Transition
from client.local_server import LocalServer, free_port

__all__ = [
    "LocalServer",
    "PlannerClient",
    "PlannerError",
    "StepReply",
    "StepStream",
    "Transition",
    "free_port",
]
