"""A dm-control cartpole stepped through one agent of a real server, one step per call: what
the durability, Ray, snapshot and reproducibility tests compare between servers."""

from __future__ import annotations

import numpy as np
from dm_control import suite

from worldplan.client import PlannerClient
from worldplan.sims.runner import agent_body, flatten


def body(env) -> dict:
    return agent_body(env, 4, {"model": {"updates_per_transition": 1}})


class Run:
    """A cartpole stepped through one agent, one step per call."""

    def __init__(self, seed: int = 4) -> None:
        self.env = suite.load("cartpole", "balance", task_kwargs={"random": seed})
        self.time_step = self.env.reset()
        self.reward: float | None = None

    def request(self) -> tuple[list[float], float | None, bool]:
        last = self.time_step.last()
        return flatten(self.time_step.observation), self.reward, last

    def apply(self, action) -> None:
        if self.time_step.last():
            self.time_step, self.reward = self.env.reset(), None
            return
        self.time_step = self.env.step(np.asarray(action))
        self.reward = float(self.time_step.reward)


def step(client: PlannerClient, agent: str, run: Run) -> list[float] | None:
    state, reward, last = run.request()
    reply = client.step(agent, state, reward, truncated=last)
    run.apply(reply.action)
    return reply.action


def learned(client: PlannerClient, agent: str) -> tuple[dict, dict]:
    stats = client.get_agent(agent)["statistics"]
    counters = {k: stats[k] for k in ("steps", "episodes", "transitions", "plans", "model_error")}
    return client.get_model(agent), counters
