"""What the frozen agent loses against the learner, from the same starts (the lab notebook,
"The frozen agent against the learner from the same starts", 2026-12-25).

Learns STEPS in process as `worldplan experiment suite` does through the service (the same
agent, episodes and returns, bit for bit), then, from that one agent:
- frozen0: the suite's 10 frozen episodes on the learning run's environment;
- then 10 episodes each from the same starts (a fresh environment seeded 1000 + SEED):
  frozen (the frozen step), noisy0.05 and noisy0.2 (the frozen step, Gaussian noise of that
  std added to the executed action, nothing learned), frozen_target (the frozen step
  planning with J's target copy, its slow average, instead of J), and, each in a forked copy of the
  agent: learn (learning steps, the defaults' zero exploration noise), learn_noise0.05 (with
  exploration noise 0.05), learn_model (the world model learns, J does not), learn_value
  (J learns, the world model does not), learn_value_old (J learns from the transitions
  recorded before the fork only, the world model does not).

From the checkout's root:
    .venv/bin/python docs/data/runs/frozen-gap-2026-12-25/frozen_gap.py TASK SEED STEPS \
        OVERRIDE OUT.json
e.g. `reacher-easy 2 100000 '{}' reacher-easy-2.json`.
"""

import worldplan.models  # noqa: F401, I001  (first: it holds numpy at one instruction set)

import json
import os
import sys
import time

import numpy as np

from worldplan.models.agent.agent import Agent
from worldplan.service.schemas.agents import AgentCreate
from worldplan.sims import runner

NOISES = (0.05, 0.2)
FORKS = ("learn", "learn_noise0.05", "learn_model", "learn_value", "learn_value_old")
EPISODES = 10

task, seed, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
extra, out = json.loads(sys.argv[4]), sys.argv[5]
domain, name = task.split("-")
env = runner.load(domain, name, seed)
agent = Agent("p", AgentCreate(**runner.agent_body(env, seed, extra)).to_core(jit=True))
agent.wait_compiled()


def episode(env, evaluate):
    """One episode as the suite's client steps it; its return and mean |action|."""
    time_step = env.reset()
    reply = agent.step(runner.flatten(time_step.observation), None, False, evaluate=evaluate)
    total, count, size = 0.0, 0, 0.0
    while not time_step.last():
        time_step = env.step(np.asarray(reply.executed))
        reward = float(time_step.reward)
        total, count = total + reward, count + 1
        size += float(np.mean(np.abs(reply.executed)))
        ended = time_step.last()
        reply = agent.step(
            runner.flatten(time_step.observation),
            [float(np.clip(reward, 0, 1))],
            ended and time_step.discount == 0,
            ended and time_step.discount != 0,
            evaluate=evaluate,
        )
    return {"return": total, "abs_action": size / max(count, 1)}


class Before:
    """The replay as it was at `total` transitions, for J's batches: the older transitions
    that are still stored, none recorded after."""

    def __init__(self, replay, total):
        self.replay, self.before = replay, total

    def __getattr__(self, name):
        return getattr(self.replay, name)

    def __len__(self):
        return len(self.replay)

    @property
    def total(self):
        return self.before

    @property
    def oldest(self):
        return max(0, self.replay.total - self.replay.capacity)


def fresh():
    return runner.load(domain, name, 1000 + seed)


started = time.perf_counter()
learning = []
while len(learning) * 1000 < steps:
    learning.append(episode(env, False)["return"])
report = {
    "task": task,
    "seed": seed,
    "steps": steps,
    "override": extra,
    "learning": learning,
    "learn_s": time.perf_counter() - started,
    "frozen0": [episode(env, True) for _ in range(EPISODES)],
}
starts = fresh()
report["frozen"] = [episode(starts, True) for _ in range(EPISODES)]
act, rng = agent.controller.act, np.random.default_rng(12345 + seed)
for noise in NOISES:

    def noisy(state, context=None, explore=True, noise=noise):
        action, result = act(state, context, explore)
        low, high = agent.controller.planner.low, agent.controller.planner.high
        return np.clip(action + rng.normal(0.0, noise, action.shape), low, high), result

    agent.controller.act = noisy
    starts = fresh()
    report[f"noisy{noise}"] = [episode(starts, True) for _ in range(EPISODES)]
agent.controller.act = act
if agent.value is not None:
    phi = agent.value.phi.copy()
    agent.value.phi[:] = agent.value.phi_target
    starts = fresh()
    report["frozen_target"] = [episode(starts, True) for _ in range(EPISODES)]
    agent.value.phi[:] = phi
for label in FORKS:
    read, write = os.pipe()
    if os.fork() == 0:
        os.close(read)
        if label == "learn_noise0.05":
            agent.controller.exploration_noise = 0.05
        if label == "learn_model" and agent.value is not None:
            agent.value.train = lambda *a, **k: None
        if label in ("learn_value", "learn_value_old"):
            agent.model.train = lambda *a, **k: None
        if label == "learn_value_old":
            train, total = agent.value.train, agent.model.replay.total

            def before(replay, *a, train=train, total=total, **k):
                return train(Before(replay, total), *a, **k)

            agent.value.train = before
        starts = fresh()
        os.write(write, json.dumps([episode(starts, False) for _ in range(EPISODES)]).encode())
        os._exit(0)
    os.close(write)
    with os.fdopen(read, "rb") as pipe:
        report[label] = json.loads(pipe.read())
    os.wait()
for key in ("frozen0", "frozen", *(f"noisy{n}" for n in NOISES), "frozen_target", *FORKS):
    returns = [e["return"] for e in report.get(key, [])]
    print(key, round(float(np.mean(returns)), 1), [round(r) for r in returns], flush=True)
with open(out, "w") as f:
    json.dump(report, f, indent=1)
