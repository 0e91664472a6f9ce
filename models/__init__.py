"""worldplan's core: CasADi world models learned online and plans optimised through them."""

from worldplan.models import cpu  # noqa: F401 - first: it holds numpy at one instruction set
from worldplan.models.errors import InvalidArgument, NotFound, WorldplanError
from worldplan.models.experience import ExperienceConfig, ExperienceNetwork
from worldplan.models.objective import Objective, StateTerm
from worldplan.models.planner import Planner, PlannerConfig, PlanResult
from worldplan.models.receding import RecedingHorizon
from worldplan.models.replay import Transitions
from worldplan.models.value import ValueConfig, ValueFunction
from worldplan.models.world_model import ModelConfig, Prediction, WorldModel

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
