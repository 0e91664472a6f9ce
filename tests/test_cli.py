"""The command line as a new user meets it: a version, defaults in --help, one-line errors
for a task that does not exist and a service that does not answer, and runs that leave
nothing behind on a shared server."""

from __future__ import annotations

import json
import subprocess
import sys

import httpx
import pytest

WORLDPLAN = [sys.executable, "-m", "worldplan.cli"]


def _worldplan(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*WORLDPLAN, *args], capture_output=True, text=True, timeout=300)


def test_version_and_defaults_in_help():
    assert _worldplan("--version").stdout.startswith("worldplan ")
    helped = _worldplan("run", "--help").stdout
    assert "(default: 3)" in helped and "(default: 0)" in helped


def test_an_unknown_task_is_one_line_not_a_traceback():
    done = _worldplan("run", "cartpole", "balanc")
    assert done.returncode == 2
    assert "no task cartpole balanc (e.g. " in done.stderr and "arm_ball reach" in done.stderr
    assert "Traceback" not in done.stderr


def test_an_unreachable_service_is_one_line_not_a_traceback():
    done = _worldplan("run", "cartpole", "balance", "--url", "http://127.0.0.1:9", "--steps", "5")
    assert done.returncode == 2
    assert "cannot reach http://127.0.0.1:9" in done.stderr
    assert "Traceback" not in done.stderr


def test_arm_ball_rows_must_be_rows_of_the_table():
    done = _worldplan("experiment", "arm-ball", "--seeds", "0", "--rows", "paper,nope")
    assert done.returncode == 1
    assert "--rows: unknown ['nope']; the rows are ['paper'" in done.stderr
    assert "Traceback" not in done.stderr
    done = _worldplan("experiment", "suite", "--rows", "paper")
    assert "--rows: only for arm-ball with --seeds" in done.stderr


def test_probes_take_one_task_and_name_a_bad_setting():
    done = _worldplan("experiment", "probes", "--tasks", "pendulum-swingup,reacher-easy")
    assert done.returncode == 2
    assert (
        "worldplan experiment probes: --tasks: probes runs one task, not "
        "['pendulum-swingup', 'reacher-easy']" in done.stderr
    )
    done = _worldplan("experiment", "probes", "--tasks", "pendulum", "--episodes", "3")
    assert "worldplan experiment probes: task='pendulum': not a dm-control task" in done.stderr
    done = _worldplan("experiment", "probes", "--episodes", "0")  # not the default's 20
    assert "worldplan experiment probes: episodes=0: must be at least 1" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.slow
def test_run_against_a_shared_server_deletes_its_agent_and_says_what_ran(live_url, tmp_path):
    before = httpx.get(live_url + "/v1/agents").json()["agents"]
    done = subprocess.run(
        [*WORLDPLAN, "run", "cartpole", "balance", "--url", live_url, "--steps", "20"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    assert "creating the agent" in done.stderr
    assert httpx.get(live_url + "/v1/agents").json()["agents"] == before
    results = json.loads((tmp_path / "runs" / "cartpole-balance" / "results.json").read_text())
    assert results["agent_config"]["planner"]["horizon"] >= 1  # every default filled in
    assert results["version"] and results["finished"].endswith("+00:00")
    assert results["commit"] is None or len(results["commit"].split("+")[0]) == 40


def test_every_experiment_is_one_module_with_the_same_four_names():
    """`worldplan experiment NAME` needs of a module only its entry in EXPERIMENTS: settings
    (`Args`), them from the command's flags (`args_from`), `run` and `summary`."""
    from worldplan import experiments
    from worldplan.cli.main import _parser

    parser = _parser()
    for name in experiments.EXPERIMENTS:
        module = experiments.load(name)
        for attribute in ("Args", "args_from", "run", "summary"):
            assert callable(getattr(module, attribute)), f"{name}: {attribute}"
        flags = parser.parse_args(["experiment", name])
        assert isinstance(module.args_from(flags), module.Args)


def test_the_arm_ball_settings_flag_offers_the_domains_settings(capsys):
    from worldplan.cli.main import _parser
    from worldplan.sims.arm_ball import SETTINGS

    parser = _parser()
    for setting in SETTINGS:
        flags = parser.parse_args(["experiment", "arm-ball", "--setting", setting])
        assert flags.setting == setting
    with pytest.raises(SystemExit):
        parser.parse_args(["experiment", "arm-ball", "--setting", "lake"])
    assert "invalid choice: 'lake'" in capsys.readouterr().err
