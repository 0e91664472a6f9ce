"""The agent of the core: `Agent` built from an `AgentConfig`, without a transport."""

from worldplan.models.agent.agent import Agent
from worldplan.models.agent.config import AgentConfig, Statistics
from worldplan.models.agent.streams import EVALUATION, MAX_STREAMS, Stream

__all__ = ["EVALUATION", "MAX_STREAMS", "Agent", "AgentConfig", "Statistics", "Stream"]
