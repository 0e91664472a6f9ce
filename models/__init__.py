"""worldplan's core: CasADi world models learned online and plans optimised through them."""

from models import cpu  # noqa: F401 - first: it holds numpy at one instruction set
from models.errors import InvalidArgument, NotFound, WorldplanError
from models.experience import ExperienceConfig, ExperienceNetwork
from models.objective import Objective, StateTerm
from models.planner import Planner, PlannerConfig, PlanResult
from models.receding import RecedingHorizon
from models.replay import Transitions
from models.value import ValueConfig, ValueFunction
from models.world_model import ModelConfig, Prediction, WorldModel

__all__ = [
    "ExperienceConfig",
    "ExperienceNetwork",
    "InvalidArgument",
    "ModelConfig",
    "NotFound",
    "Objective",
    "PlanResult",
    "Planner",
    "PlannerConfig",
    "Prediction",
    "RecedingHorizon",
    "StateTerm",
    "Transitions",
    "ValueConfig",
    "ValueFunction",
    "WorldModel",
    "WorldplanError",
]
