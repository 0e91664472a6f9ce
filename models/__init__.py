"""worldplan's core: CasADi world models learned online and plans optimised through them."""

from models.errors import InvalidArgument, SolverError, WorldplanError
from models.world_model import ModelConfig, Prediction, WorldModel

__all__ = [
    "InvalidArgument",
    "ModelConfig",
    "Prediction",
    "SolverError",
    "WorldModel",
    "WorldplanError",
]
