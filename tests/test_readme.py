"""The README's Python examples run as written: those that talk to `worldplan serve` on its
default address run against the tests' own server instead."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = (Path(__file__).parents[1] / "README.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", README, flags=re.S)
DEFAULT_URL = "http://127.0.0.1:8000"


def test_the_readme_has_examples_for_the_core_and_the_service():
    assert len(BLOCKS) >= 4
    assert sum(DEFAULT_URL in block for block in BLOCKS) >= 3


@pytest.mark.parametrize("index", range(len(BLOCKS)))
@pytest.mark.slow
def test_readme_python_example_runs(index, live_url, capsys):
    block = BLOCKS[index].replace(DEFAULT_URL, live_url)
    exec(compile(block, f"README.md example {index}", "exec"), {})
    printed = capsys.readouterr().out
    assert printed  # every example prints what it shows
    if "WorldModel(" in block:
        assert "model error" in printed
    if "websockets" in block:
        assert "422" in printed and "must have shape (2,)" in printed
