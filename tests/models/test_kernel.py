"""Compiled kernels compute what the interpreted graphs compute, and planning never waits."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time

import casadi as ca
import numpy as np
import pytest

from models import ModelConfig, Planner, PlannerConfig, WorldModel
from models import kernel as kernel_module
from models.kernel import Kernel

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
    np.testing.assert_allclose(again.actions, reference.actions, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(again.energies, reference.energies, rtol=1e-12)
    np.testing.assert_allclose(first.actions, reference.actions, rtol=1e-12, atol=1e-14)


def test_compiled_tanh_matches_numpy_and_keeps_nan(monkeypatch, tmp_path):
    monkeypatch.setenv("WORLDPLAN_JIT", "1")
    monkeypatch.setenv("WORLDPLAN_CACHE_DIR", str(tmp_path))
    x = ca.SX.sym("x", 12)
    kernel = Kernel(ca.Function("tanh_only", [x], [ca.tanh(x)]), jit=True)
    assert kernel.wait_compiled(timeout=120)
    values = np.array(
        [-np.inf, -30, -20.5, -19.9, -0.7, -1e-9, 0, 3e-12, 0.97, 20.5, np.inf, np.nan]
    )
    (result,) = kernel(values)
    np.testing.assert_allclose(result.ravel()[:-1], np.tanh(values[:-1]), rtol=0, atol=4e-16)
    assert np.isnan(result.ravel()[-1])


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

    from models.kernel import remove_stale_partials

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
        "import models.kernel as m\n"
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
        "import models.kernel as m\n"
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
