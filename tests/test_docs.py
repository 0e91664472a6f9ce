"""The README and the documentation site: the README stays a five-minute read, every Python
example in it and in docs/ runs as written (those that talk to `worldplan serve` on its
default address run against the tests' own server instead), its shell session runs against
a real `worldplan serve`, and the site builds with strict link checking and renders offline
in headless Chromium."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.browser import CHROMIUM, MISSING, rendered
from worldplan.client.local_server import free_port

TOP = Path(__file__).parents[1]
README = (TOP / "README.md").read_text()
PAGES = {
    path.relative_to(TOP).as_posix(): path.read_text()
    for path in sorted((TOP / "docs").rglob("*.md"))
    if "data" not in path.relative_to(TOP / "docs").parts
}
EXAMPLES = [
    (f"{name} example {index}", block)
    for name, text in {"README.md": README, **PAGES}.items()
    for index, block in enumerate(re.findall(r"```python\n(.*?)```", text, flags=re.S))
]
DEFAULT_URL = "http://127.0.0.1:8000"
SPEC = json.loads((TOP / "openapi" / "openapi.json").read_text())


def test_the_readme_is_a_five_minute_read_in_a_users_order():
    assert len(README.splitlines()) <= 250
    headings = re.findall(r"^## (.+)$", README, flags=re.M)
    assert headings[:3] == ["Status", "Install", "A first run"], headings
    assert "Thrun, Knut Möller and Alexander Linden" in README and "NIPS 1990" in README
    assert "../shared" not in README


def test_the_docs_have_examples_for_the_core_and_the_service():
    assert len(EXAMPLES) >= 5
    assert sum(DEFAULT_URL in block for _, block in EXAMPLES) >= 4


@pytest.mark.parametrize("name,block", EXAMPLES, ids=[name for name, _ in EXAMPLES])
@pytest.mark.slow
def test_python_example_runs(name, block, live_url, capsys):
    exec(compile(block.replace(DEFAULT_URL, live_url), name, "exec"), {})
    printed = capsys.readouterr().out
    assert printed  # every example prints what it shows
    if "WorldModel(" in block:
        assert "model error" in printed
    if "websockets" in block:
        assert "422" in printed and "must have shape (2,)" in printed


@pytest.mark.slow
def test_the_readme_shell_session_runs_against_a_real_server(tmp_path):
    session = re.search(r"## The service\n\n```\n(.*?)```", README, flags=re.S).group(1)
    port = free_port()  # instead of 8000, which may be taken
    script = session.replace("localhost:8000", f"127.0.0.1:{port}").replace(
        "worldplan serve", f"{Path(sys.executable).parent / 'worldplan'} serve --port {port}"
    )
    env = {**os.environ, "WORLDPLAN_JIT": "0"}
    done = subprocess.run(
        ["bash", "-c", "set -e\n" + script + "\nwait"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env=env,
    )
    assert done.returncode in (0, 143), done.stderr  # 143: the server's SIGTERM exit
    replies = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    assert len(replies) == 2 and all(len(reply["action"]) == 1 for reply in replies)


def build_site(folder: Path) -> Path:
    subprocess.run(
        [Path(sys.executable).parent / "mkdocs", "build", "--strict", "--quiet", "-d", folder],
        cwd=TOP,
        check=True,
        capture_output=True,
        timeout=300,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    return folder


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The site, built once for the tests that read it."""
    return build_site(tmp_path_factory.mktemp("docs") / "site")


def test_the_site_builds_strictly_and_holds_every_setting_and_route(site):
    settings = (site / "reference" / "settings.html").read_text()
    for section in ("AgentCreate", "ModelSettings", "PlannerSettings", "ValueSettings"):
        for field in SPEC["components"]["schemas"][section]["properties"]:
            assert f"<code>{field}</code>" in settings, (section, field)
    api = (site / "reference" / "api.html").read_text()
    for path, item in SPEC["paths"].items():  # one heading per operation
        for method in item:
            anchor = f"{method}-" + re.sub(r"[/{}]", "", path)
            assert f'id="{anchor}"' in api, (method, path)
    assert "Status" in (site / "index.html").read_text()


@pytest.mark.skipif(CHROMIUM is None, reason=MISSING)
def test_the_site_renders_offline_in_a_browser(site):
    dom = rendered((site / "results" / "arm-ball.html").as_uri(), budget_ms=10000)
    assert "md-nav" in dom and "Where the targets stand" in dom  # the theme's navigation
    images = re.findall(r'<img[^>]+src="([^"]+)"', dom)
    assert images and all((site / "results" / src).resolve().exists() for src in images)


def test_the_first_run_s_lines_are_the_reference_run_s():
    """The two lines the README says `worldplan run cartpole balance --steps 10000 --episodes
    10 --seed 0` ends with are those of the checked-in run of that command."""
    run = json.loads(
        (TOP / "docs/data/runs/cartpole-balance-10k-gamma99/seed0/results.json").read_text()
    )
    assert (run["args"]["steps"], run["args"]["episodes"], run["args"]["seed"]) == (10000, 10, 0)
    assert run["args"]["agent"] == {}
    returns = [round(episode["return"], 1) for episode in run["episodes"]]
    last = [episode["return"] for episode in run["episodes"]][-3:]
    assert f"returns per episode: {returns}; results and plots in runs/cartpole-balance" in README
    summary = (
        f"best {max(returns):.1f}, last three {sum(last) / len(last):.1f}; random actions "
        f"{run['random_return']:.1f} on average"
    )
    assert summary in README


def test_every_checked_in_result_the_docs_name_is_in_the_repository():
    """Each docs/data path the README and the pages name (placeholders in capitals left out)
    exists, and git would keep it: a path that .gitignore swallows is missing from every
    clone, however well it reads here."""
    named = {
        path.rstrip(".,")
        for text in (README, *PAGES.values())
        for path in re.findall(r"docs/data/[\w./-]+", text)
        if not re.search(r"[A-Z]|\.\.\.", path.split("docs/data/", 1)[1])
    }
    assert len(named) > 50
    missing = [path for path in sorted(named) if not (TOP / path).exists()]
    assert not missing, f"named in the docs, not in the tree: {missing}"
    if (TOP / ".git").exists():
        ignored = subprocess.run(
            ["git", "check-ignore", *sorted(named)], cwd=TOP, capture_output=True, text=True
        ).stdout.split()
        assert not ignored, f"named in the docs, ignored by git: {ignored}"
