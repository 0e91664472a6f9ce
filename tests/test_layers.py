"""The folders are the layers, and each imports only the layers below it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BELOW = {
    "models": set(),  # the core: CasADi graphs, the planner, the solvers
    "service": {"models"},  # the FastAPI service around the core
    "client": set(),  # the light client: httpx and websockets only
    "sims": {"client"},  # simulators, which reach the planner through the client
    "experiments": {"models", "client", "sims"},  # experiments: the service over HTTP
    "bench": {"models", "service", "client", "sims", "experiments"},  # benchmarks
    "cli": {"models", "service", "client", "sims", "experiments", "bench"},  # on top
}
LIGHT = {"httpx", "websockets"}
"""What the client may import beyond the standard library."""


def _top(module: str) -> str:
    """The layer or top-level package a module belongs to: worldplan.models.x -> models."""
    parts = module.split(".")
    return parts[1] if parts[0] == "worldplan" and len(parts) > 1 else parts[0]


def _imports(path: Path) -> set[str]:
    """Layers and top-level packages of every module `path` imports, at any depth."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {_top(alias.name) for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "worldplan":  # from worldplan import models
                names |= {alias.name for alias in node.names}
            else:
                names.add(_top(node.module))
    return names


@pytest.mark.parametrize("layer", sorted(BELOW))
def test_each_layer_imports_only_the_layers_below_it(layer):
    for path in sorted((ROOT / layer).rglob("*.py")):
        found = _imports(path) & set(BELOW)
        wrong = found - BELOW[layer] - {layer}
        assert not wrong, f"{path.relative_to(ROOT)} imports {sorted(wrong)}"


def test_the_client_needs_only_httpx_and_websockets():
    import sys

    for path in sorted((ROOT / "client").rglob("*.py")):
        third_party = _imports(path) - set(sys.stdlib_module_names) - {"client", "__future__"}
        assert third_party <= LIGHT, f"{path.relative_to(ROOT)} imports {sorted(third_party)}"


def test_the_solvers_know_nothing_of_the_planner():
    """Each solver takes only its own settings (`models/solvers/settings.py`): no module of
    models/solvers/ imports models.planner, even for its types."""
    for path in sorted((ROOT / "models" / "solvers").rglob("*.py")):
        modules = {
            node.module
            for node in ast.walk(ast.parse(path.read_text(), str(path)))
            if isinstance(node, ast.ImportFrom) and node.module
        }
        assert "worldplan.models.planner" not in modules, f"{path.relative_to(ROOT)} imports it"


def test_every_package_installs_under_the_worldplan_namespace():
    """pyproject.toml lists each folder with an __init__.py as worldplan.FOLDER, and only
    those: nothing installs as a top-level `models` or `service`."""
    import tomllib

    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    folders = {
        "worldplan." + ".".join(init.parent.relative_to(ROOT).parts)
        for layer in BELOW
        for init in (ROOT / layer).rglob("__init__.py")
        if "build" not in init.relative_to(ROOT).parts  # a wheel's build of the client
    }
    assert listed == folders


@pytest.mark.slow
def test_the_wheel_installs_beside_a_users_own_package_called_models(tmp_path):
    """The built wheel holds only `worldplan/...`, and imported from it, worldplan's core and
    service stand beside a user's own top-level `models`, which stays theirs."""
    import subprocess
    import sys
    import zipfile

    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
        + ["-w", str(tmp_path), str(ROOT)],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("worldplan-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        tops = {name.split("/")[0] for name in archive.namelist()}
        archive.extractall(tmp_path / "site")
    assert {top for top in tops if not top.endswith(".dist-info")} == {"worldplan"}
    theirs = tmp_path / "project" / "models"
    theirs.mkdir(parents=True)
    (theirs / "__init__.py").write_text('OWNER = "theirs"\n')
    script = (
        "import models, worldplan.models, worldplan.service.app; "
        "from worldplan.models import Planner; "
        "print(models.OWNER); print(worldplan.models.__file__)"
    )
    done = subprocess.run(
        [sys.executable, "-c", script],
        cwd=tmp_path / "project",
        env={"PYTHONPATH": str(tmp_path / "site"), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        check=True,
    )
    assert done.stdout.split() == [
        "theirs",
        str(tmp_path / "site" / "worldplan" / "models" / "__init__.py"),
    ]
