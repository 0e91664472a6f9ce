"""The light client: its wire types are the contract's, and importing it loads no more than
httpx and websockets."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from worldplan.client import StepReply, Transition

CONTRACT = json.loads((Path(__file__).parents[2] / "openapi" / "openapi.json").read_text())


@pytest.mark.parametrize(
    ("type_", "schema"), [(StepReply, "PlanResponse"), (Transition, "Transition")]
)
def test_the_client_types_have_the_contract_s_fields(type_, schema):
    component = CONTRACT["components"]["schemas"][schema]
    fields = {field.name: field for field in dataclasses.fields(type_)}
    assert set(fields) == set(component["properties"]), schema
    required = {name for name, f in fields.items() if f.default is dataclasses.MISSING}
    if type_ is Transition:  # a request: what the client must send is what the server needs
        assert required == set(component["required"])
    else:  # a reply: every field the server may leave out has a default here, and no other
        assert required <= set(component["properties"])
        assert set(component["required"]) <= required


def test_importing_the_client_loads_none_of_the_heavy_packages():
    heavy = ["casadi", "numpy", "mujoco", "dm_control", "matplotlib", "fastapi", "pydantic"]
    script = (
        "import sys\n"
        "import worldplan.client\n"
        f"loaded = [name for name in {heavy!r} if name in sys.modules]\n"
        "print(','.join(loaded))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True
    )
    assert done.stdout.strip() == ""


def test_server_timing_is_read_by_name():
    from worldplan.client.http import _timings

    assert _timings("work;dur=1.25, db;desc=x;dur=0.5, cache, bad;dur=x") == {
        "work": 1.25,
        "db": 0.5,
    }
    assert _timings("") == {}


CLIENT_FILES = ("__init__.py", "http.py", "local_server.py")


def test_the_client_builds_alone_with_only_httpx_and_websockets(tmp_path):
    """`pip install ./client` installs the client without the planner's dependencies."""
    import zipfile

    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
        + ["-w", str(tmp_path), str(Path(__file__).parents[2] / "client")],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("worldplan_client-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = archive.namelist()
        metadata = archive.read(next(n for n in names if n.endswith("/METADATA"))).decode()
        archive.extractall(tmp_path / "site")
    modules = sorted(n for n in names if not n.split("/")[0].endswith(".dist-info"))
    assert modules == [f"worldplan/client/{name}" for name in CLIENT_FILES]  # no top level
    requires = sorted(
        line.split(": ")[1] for line in metadata.splitlines() if "Requires-Dist" in line
    )
    assert requires == ["httpx>=0.27", "websockets>=12"]
    script = (
        "import sys, worldplan.client as client; "
        "print(client.__file__); print(client.PlannerClient.__name__)"
    )
    done = subprocess.run(
        [sys.executable, "-c", script],
        cwd=tmp_path,
        env={"PYTHONPATH": str(tmp_path / "site")},
        capture_output=True,
        text=True,
        check=True,
    )
    assert done.stdout.split() == [
        str(tmp_path / "site" / "worldplan" / "client" / "__init__.py"),
        "PlannerClient",
    ]


def test_a_launched_server_does_not_outlive_its_launcher_even_when_it_is_killed():
    """SIGKILL the process that started a `LocalServer`: the server notices it was orphaned
    and shuts down by itself (as on SIGTERM), freeing its port and memory."""
    import os
    import signal
    import time

    launcher = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import time\n"
            "from worldplan.client import LocalServer\n"
            "server = LocalServer()\n"
            "server.start()\n"
            "print('PID', server._process.pid, flush=True)\n"
            "time.sleep(300)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).parents[2],
    )
    try:
        line = ""
        while not line.startswith("PID "):  # the server's own banner shares the pipe
            line = launcher.stdout.readline()
            assert line, "the launcher ended before it started the server"
        server = int(line.split()[1])
    finally:
        launcher.kill()
        launcher.wait()

    def running(pid: int) -> bool:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            return False
        return state != "Z"  # a zombie has exited; whoever adopted it reaps it

    for _ in range(300):  # at most 30 s
        if not running(server):
            break
        time.sleep(0.1)
    else:
        os.kill(server, signal.SIGKILL)
        raise AssertionError("the orphaned server was still running after 30 s")
