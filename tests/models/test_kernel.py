"""Compiled kernels compute what the interpreted graphs compute, bit for bit, and planning
never waits."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time

import casadi as ca
import numpy as np
import pytest

from worldplan.models import (
    ExperienceConfig,
    ExperienceNetwork,
    ModelConfig,
    Planner,
    PlannerConfig,
    WorldModel,
    networks,
)
from worldplan.models import kernel as kernel_module
from worldplan.models.kernel import Kernel
from worldplan.models.value import Backup, ValueConfig, ValueFunction

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def test_compiled_planner_matches_the_interpreted_one(monkeypatch, tmp_path):
    monkeypatch.setenv("WORLDPLAN_JIT", "1")
    monkeypatch.setenv("WORLDPLAN_CACHE_DIR", str(tmp_path))
    model = WorldModel(ModelConfig(state_dim=3, action_dim=1, hidden_sizes=(8,), jit=False))
    config = PlannerConfig(horizon=3, iterations=5, tolerance=1e-300)  # the stepwise kernel
    compiled = Planner(model, config)
    interpreted = Planner(
        model, PlannerConfig(horizon=3, iterations=5, tolerance=1e-300, jit=False)
    )
    state = np.array([0.3, -0.2, 0.1])
    first = compiled.plan(state)  # answers at once, before the compiler is done
    assert compiled.wait_compiled(timeout=120)
    assert any(tmp_path.glob("descent_adam_reverse-*.so")), "the build is cached on disk"
    again, reference = compiled.plan(state), interpreted.plan(state)
    for result in (first, again):  # before and after the swap: the same numbers
        np.testing.assert_array_equal(result.actions, reference.actions)
        np.testing.assert_array_equal(result.energies, reference.energies)


def test_the_graphs_tanh_is_tanh_and_its_slope_stays_finite():
    x = ca.SX.sym("x", 13)
    y = networks.tanh(x)
    function = ca.Function("tanh_only", [x], [y, ca.jacobian(ca.sum1(y), x)])
    values = np.array(
        [-np.inf, -1e300, -30, -20.5, -19.9, -0.7, -1e-9, 0, 3e-12, 0.97, 20.5, 1e300, np.inf]
    )
    value, slope = (np.asarray(v).ravel() for v in function(values))
    np.testing.assert_allclose(value, np.tanh(values), rtol=0, atol=4e-16)
    assert np.all(np.abs(value[np.abs(values) >= 20]) == 1.0)  # exactly saturated
    np.testing.assert_allclose(slope[1:-1], 1 - np.tanh(values[1:-1]) ** 2, rtol=1e-9, atol=1e-16)
    assert np.all(np.isfinite(slope[1:-1]))


def _kernels() -> dict[str, ca.Function]:
    """Every kind of Function the project compiles, in small shapes: the plans of each solver
    and gradient mode, the model's step and fused gradient steps (feed-forward and Elman,
    Adam and momentum, with the twin), J's value and fused TD steps (with the novelty drive
    and with model backups), the drive's batch, the experience network's proposals."""
    functions: dict[str, ca.Function] = {}
    for kind in ("mlp", "elman"):
        model = WorldModel(
            ModelConfig(
                state_dim=3,
                action_dim=1,
                hidden_sizes=(6,),
                kind=kind,
                window=2 if kind == "elman" else 1,
                batch_size=4,
                jit=False,
            )
        )
        for kernel in model.kernels:  # the step and the fused gradient steps with Adam
            functions[f"{kind}: {kernel.function.name()}"] = kernel.function
    twin = WorldModel(
        ModelConfig(
            state_dim=3,
            action_dim=1,
            hidden_sizes=(6,),
            batch_size=4,
            optimizer="momentum",
            smoothing_weight_decay=0.01,
            jit=False,
        )
    )
    functions["twin, momentum"] = twin.kernels[-1].function
    model = WorldModel(ModelConfig(state_dim=3, action_dim=1, hidden_sizes=(6,), jit=False))
    driven = ValueFunction(ValueConfig(hidden_sizes=(5,), novelty_weight=0.1, jit=False), 3)
    backed = ValueFunction(ValueConfig(hidden_sizes=(5,), model_actions=2, jit=False), 3)
    backup = Backup(model.graph.step, model.theta, model.norm_vector(), -np.ones(1), np.ones(1))
    driven.prepare(1, 2)
    backed.prepare(1, 2, backup)
    for name, value in (("drive", driven), ("backups", backed)):
        for kernel in value.kernels:
            functions[f"J {name}: {kernel.function.name()}"] = kernel.function
    settings = {"horizon": 3, "iterations": 3, "jit": False}
    for name, overrides in {
        "descent reverse, J": {},
        "descent forward": {"gradient": "forward"},
        "descent fixed stepwise": {"step_rule": "fixed", "tolerance": 1e-300},
        "cem": {"solver": "cem", "samples": 8, "elites": 2},
        "mppi": {"solver": "mppi", "samples": 8},
        "cem+gradient": {"solver": "cem+gradient", "samples": 8, "elites": 2},
    }.items():
        value = backed if name.endswith(", J") else None
        planner = Planner(model, PlannerConfig(**settings, **overrides), value=value)
        for kernel in planner.kernels:
            functions[f"{name}: {kernel.function.name()}"] = kernel.function
    experience = ExperienceNetwork(
        ExperienceConfig(hidden_sizes=(5,), batch_size=4, jit=False), 3, 0, -np.ones(1), np.ones(1)
    )
    for kernel in experience.kernels:  # its proposal and its batch loss's gradient
        functions[f"experience: {kernel.function.name()}"] = kernel.function
    functions["experience: the backups' proposals"] = experience.graph.mapped_policy(4)
    functions["experience: the initial plan"] = experience.plan_rollout(model.graph, 3)
    return functions


@pytest.mark.slow
def test_every_compiled_kernel_equals_its_interpreted_function_bit_for_bit(monkeypatch, tmp_path):
    """The rule that makes a run a function of its seed: whether a kernel runs compiled or
    interpreted, and when the swap came, changes no bit of any output."""
    monkeypatch.setenv("WORLDPLAN_CACHE_DIR", str(tmp_path))
    functions = _kernels()
    assert len(functions) >= 18, sorted(functions)
    rng = np.random.default_rng(0)
    for name, function in functions.items():
        compiled = kernel_module.compile_function(function)
        assert compiled is not None, name
        for trial in range(3):
            inputs = [rng.uniform(0.05, 1.5, function.size_in(i)) for i in range(function.n_in())]
            if trial == 2:  # large, saturating and signed-zero entries too
                for array in inputs:
                    array.ravel()[::3] *= 1e3
                    array.ravel()[1::5] = -0.0
            theirs = [np.asarray(out) for out in function.call(inputs)]
            ours = [np.asarray(out) for out in compiled.call(inputs)]
            for k, (a, b) in enumerate(zip(ours, theirs, strict=True)):
                assert np.array_equal(a, b, equal_nan=True), (name, function.name_out(k), trial)
                finite = np.isfinite(b).any() or not b.size
                assert finite or trial == 2, (name, function.name_out(k))  # a test of numbers


def test_a_compilation_over_the_memory_limit_falls_back_to_the_interpreted_graph(
    monkeypatch, tmp_path
):
    monkeypatch.setenv("WORLDPLAN_JIT", "1")
    monkeypatch.setenv("WORLDPLAN_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("WORLDPLAN_JIT_MEMORY_MB", "16")  # too little to start the generator
    x = ca.SX.sym("x", 3)
    kernel = Kernel(ca.Function("starved", [x], [2 * x + 1]), jit=True)
    assert not kernel.wait_compiled(timeout=120)
    assert kernel.failed and not kernel.compiled and not kernel.pending
    (result,) = kernel(np.array([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(result.ravel(), [3.0, 5.0, 7.0])  # interpreted, still right
    assert not list(tmp_path.glob("*.tmp"))


def test_stale_partial_libraries_are_removed_and_live_ones_kept(monkeypatch, tmp_path):
    import os

    from worldplan.models.kernel import remove_stale_partials

    monkeypatch.setenv("WORLDPLAN_CACHE_DIR", str(tmp_path))
    dead = tmp_path / "energy-0123abcd.4194303.tmp"  # above any pid this kernel hands out
    live = tmp_path / f"energy-0123abcd.{os.getpid()}.tmp"
    built = tmp_path / "energy-0123abcd.so"
    for path in (dead, live, built):
        path.write_bytes(b"")
    assert remove_stale_partials() == 1
    assert not dead.exists() and live.exists() and built.exists()


def _tiny(name: str) -> ca.Function:
    x = ca.SX.sym("x", 2)
    return ca.Function(name, [x], [ca.tanh(x) * 2])


def test_the_cache_keeps_its_size_by_dropping_the_least_recently_used(monkeypatch, tmp_path):
    monkeypatch.setenv("WORLDPLAN_JIT", "1")
    monkeypatch.setenv("WORLDPLAN_CACHE_DIR", str(tmp_path))
    first = Kernel(_tiny("first"), jit=True)
    assert first.wait_compiled()
    (library,) = tmp_path.glob("first-*.so")
    monkeypatch.setenv("WORLDPLAN_CACHE_MAX_MB", "0")  # room for the newest library only
    second = Kernel(_tiny("second"), jit=True)
    assert second.wait_compiled()
    assert not library.exists() and len(list(tmp_path.glob("second-*.so"))) == 1
    np.testing.assert_allclose(first([0.5, -1.0])[0].ravel(), 2 * np.tanh([0.5, -1.0]))


def test_the_cache_key_holds_the_cpu(monkeypatch, tmp_path):
    """-march=native builds for this CPU: another CPU must not find the library."""
    monkeypatch.setenv("WORLDPLAN_JIT", "1")
    monkeypatch.setenv("WORLDPLAN_CACHE_DIR", str(tmp_path))
    assert Kernel(_tiny("cpu"), jit=True).wait_compiled()
    monkeypatch.setattr(kernel_module, "cpu_identity", lambda: "another CPU")
    assert Kernel(_tiny("cpu"), jit=True).wait_compiled()
    assert len(list(tmp_path.glob("cpu-*.so"))) == 2


def test_two_processes_build_a_library_once(monkeypatch, tmp_path):
    """Both wait on the library's build lock; the second finds the first's build and reuses
    it."""
    monkeypatch.setenv("WORLDPLAN_JIT", "1")
    monkeypatch.setenv("WORLDPLAN_CACHE_DIR", str(tmp_path))
    script = (
        "import time\n"
        "import casadi as ca\n"
        "import worldplan.models.kernel as m\n"
        "builds, build = [], m._build\n"  # a slow build: the other process arrives meanwhile
        "m._build = lambda *args: builds.append(1) or time.sleep(2) or build(*args)\n"
        "x = ca.SX.sym('x', 2)\n"
        "assert m.Kernel(ca.Function('shared', [x], [ca.tanh(x) * 2]), jit=True).wait_compiled()\n"
        "print(len(builds))\n"
    )
    children = [
        subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    builds = [int(child.communicate(timeout=300)[0]) for child in children]
    assert sorted(builds) == [0, 1]
    assert len(list(tmp_path.glob("shared-*.so"))) == 1
    assert not list(tmp_path.glob("*.tmp"))


def test_a_long_build_does_not_hold_up_another_library(monkeypatch, tmp_path):
    """Different libraries build side by side: while one process is still inside its build,
    another builds and loads a different kernel."""
    monkeypatch.setenv("WORLDPLAN_JIT", "1")
    monkeypatch.setenv("WORLDPLAN_CACHE_DIR", str(tmp_path))
    go, building = tmp_path / "go", tmp_path / "building"
    script = (
        "import sys, time\n"
        "from pathlib import Path\n"
        "import casadi as ca\n"
        "import worldplan.models.kernel as m\n"
        "stripe, hold = sys.argv[1], sys.argv[2] == 'hold'\n"
        "m._build_lock = lambda digest: m.cache_dir() / f'.build-{stripe}.lock'\n"
        "build = m._build\n"
        "def held(*args):\n"
        f"    Path({str(building)!r}).touch()\n"
        "    for _ in range(600):\n"  # at most 60 s
        f"        if not hold or Path({str(go)!r}).exists():\n"
        "            break\n"
        "        time.sleep(0.1)\n"
        "    return build(*args)\n"
        "m._build = held\n"
        "x = ca.SX.sym('x', 2)\n"
        "f = ca.Function('k' + stripe, [x], [ca.tanh(x) * 3])\n"
        "print(m.Kernel(f, jit=True).wait_compiled())\n"
    )
    slow = subprocess.Popen(
        [sys.executable, "-c", script, "a", "hold"], stdout=subprocess.PIPE, text=True
    )
    try:
        for _ in range(1200):  # the slow one is inside its build (at most 120 s)
            if building.exists():
                break
            time.sleep(0.1)
        assert building.exists()
        fast = subprocess.run(
            [sys.executable, "-c", script, "b", "free"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert fast.stdout.strip() == "True"
        assert slow.poll() is None  # still building when the other was done
    finally:
        go.touch()
        assert slow.communicate(timeout=120)[0].strip() == "True"
    assert len(list(tmp_path.glob("k*.so"))) == 2
