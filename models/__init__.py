"""worldplan's core: CasADi world models learned online and plans optimised through them."""

from models.errors import InvalidArgument, SolverError, WorldplanError
from models.experience import ExperienceConfig, ExperienceNetwork
from models.objective import Objective, StateTerm
from models.planner import Planner, PlannerConfig, PlanResult
from models.receding import RecedingHorizon
from models.world_model import ModelConfig, Prediction, WorldModel

__all__ = [
    "ExperienceConfig",
    "ExperienceNetwork",
    "InvalidArgument",
    "ModelConfig",
    "Objective",
    "PlanResult",
    "Planner",
    "PlannerConfig",
    "Prediction",
    "RecedingHorizon",
    "SolverError",
    "StateTerm",
    "WorldModel",
    "WorldplanError",
]
