"""The arm-ball experiment through the real service on loopback."""

import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from worldplan.client import PlannerClient
from worldplan.experiments.arm_ball_experiment import (
    Args,
    _ratio_where,
    episode,
    hover_objective,
    paper_agent,
    run,
    summary,
)
from worldplan.sims.arm_ball import load
from worldplan.sims.runner import agent_body, flatten


@pytest.mark.slow
def test_the_elman_model_learns_to_predict_the_ball(live_url):
    """The ball's velocity is hidden; the recurrent model's one-step ball prediction error
    falls as it learns online."""
    with PlannerClient(live_url) as planner:
        agent = planner.create_agent(**agent_body(load(0), 0, paper_agent()))["agent_id"]
        env = load(0)
        with planner.stream(agent) as stream:
            episodes = [episode(env, stream) for _ in range(6)]
        planner.delete_agent(agent)
    errors = [e["ball_error"] for e in episodes]
    assert np.mean(errors[-3:]) < 0.5 * errors[0]
    ratios = [e["ball_error_ratio"] for e in episodes]
    assert ratios[-1] < 1.0  # better than "the ball stays put": it infers the velocity
    assert all("ball_error_ratio_moving" in e for e in episodes)


def test_the_moving_ball_ratio_counts_only_the_steps_where_it_rolls():
    errors, moves = [1.0, 2.0, 3.0], [0.5, 0.0, 1.0]
    assert _ratio_where(errors, moves, np.array([True, False, True])) == 4.0 / 1.5
    assert _ratio_where(errors, moves, np.zeros(3, dtype=bool)) is None


@pytest.mark.slow
def test_switching_the_objective_changes_the_plan_and_nothing_learned(live_url):
    with PlannerClient(live_url) as planner:
        body = agent_body(load(1), 1, paper_agent())
        agent = planner.create_agent(**body)["agent_id"]
        env = load(1)
        with planner.stream(agent) as stream:
            for _ in range(2):
                episode(env, stream)
        weights = planner.get_model(agent)
        state = flatten(load(7).reset().observation)
        before = planner.plan(agent, state)
        planner.set_objective(agent, **hover_objective(0.16))
        after = planner.plan(agent, state)
        assert planner.get_model(agent) == weights
        assert planner.get_agent(agent)["config"]["objective"]["terms"]
        planner.delete_agent(agent)
    assert not np.allclose(before.plan, after.plan)
    # The hover objective pulls the hand over the ball at its height: the planned final
    # horizontal offset shrinks more, and the height comes nearer 0.16, than by default.
    ball = np.asarray(state[4:6])

    def offset(reply):
        return np.linalg.norm(np.asarray(reply.predicted_states[-1][:2]) - ball)

    assert offset(after) < offset(before)
    assert abs(after.predicted_states[-1][2] - 0.16) < abs(before.predicted_states[-1][2] - 0.16)


@pytest.mark.slow
def test_a_short_experiment_writes_every_field_and_figure(tmp_path, live_url):
    with PlannerClient(live_url) as planner:
        before = {agent["agent_id"] for agent in planner.list_agents()}
    results = run(Args(learn_episodes=2, eval_episodes=2, runs_dir=tmp_path), live_url)
    for key in ("greedy_steps", "planning_steps", "from_above_fraction", "default_above_fraction"):
        assert key in results
    assert len(results["greedy_steps"]) == len(results["planning_steps"]) == 2
    # no controller beats the bound: every strategy takes at least its steps
    for strategy in ("greedy_steps", "planning_steps", "from_above_steps"):
        assert all(s >= b for s, b in zip(results[strategy], results["min_steps"], strict=True))
    assert results["faster_fraction_bound"] == np.mean(
        np.greater(results["greedy_steps"], results["min_steps"])
    )
    assert results["models_untouched_by_the_switch"] is True
    refinement = results["refinement"]  # Fig. 3b: one predicted hand path per iterate
    assert len(refinement["paths"]) == len(refinement["energies"]) > 1
    assert all(path[0] == refinement["paths"][0][0] for path in refinement["paths"])
    assert f"greedy {results['greedy_mean_steps']:.1f}" in summary(results)
    assert str(tmp_path / "arm-ball") in summary(results)
    folder = tmp_path / "arm-ball"
    assert (folder / "results.json").exists()
    for figure in ("learning.png", "refinement.png", "steps.png", "approaches.png"):
        assert (folder / figure).stat().st_size > 0
    with PlannerClient(live_url) as planner:  # its agents are gone again
        assert {agent["agent_id"] for agent in planner.list_agents()} == before


VIDEO = """
import sys
from pathlib import Path
from PIL import Image
from worldplan.sims.arm_ball import load
from worldplan.experiments.arm_ball_experiment import _video
env = load(3)
env.reset()
start = env.physics.data.qpos.copy()
moved = start.copy()
moved[1] += 0.3
runs = [[{"qpos": [start, moved][: n + 1]}] for n in range(3)]  # 1, 2 and 2 frames
_video(Path(sys.argv[1]), 0, [3], *runs)
print(Image.open(sys.argv[1]).n_frames)
"""


def test_the_video_replays_each_strategy_side_by_side(tmp_path):
    """Rendered headless through EGL where the machine has it (`make video` installs it)."""
    path = tmp_path / "approaches.gif"
    done = subprocess.run(
        [sys.executable, "-c", VIDEO, str(path)],
        env={**os.environ, "MUJOCO_GL": "egl"},
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0 and ("EGL" in done.stderr or "OpenGL" in done.stderr):
        pytest.skip(f"no EGL rendering here: {done.stderr.strip().splitlines()[-1]}")
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["2"]  # the longest strategy's frames; the others hold
    assert Image.open(path).size == (3 * 240, 200)
