"""numpy runs the same kernels on every machine of this kind: the project holds it at AVX2
before it is imported (`models/cpu.py`), in the tests, the command line and its servers."""

from __future__ import annotations

import os
import subprocess
import sys

from worldplan.models import cpu


def _pinned_in_a_fresh_process(code: str) -> str:
    env = {k: v for k, v in os.environ.items() if k not in cpu.SETTINGS}  # as a user's shell
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    return done.stdout.strip()


def test_the_tests_run_numpy_without_its_avx512_kernels():
    assert cpu.pinned()


def test_the_command_line_pins_numpy_before_importing_it():
    code = "import worldplan.cli.main, numpy; from worldplan.models import cpu; print(cpu.pinned())"
    assert _pinned_in_a_fresh_process(code) == "True"


def test_a_program_that_imports_numpy_first_is_warned_where_numpy_runs_avx512():
    code = (
        "import warnings; warnings.simplefilter('always'); import numpy\n"
        "with warnings.catch_warnings(record=True) as seen:\n"
        "    import worldplan.models\n"
        "from worldplan.models import cpu\n"
        "print(cpu.pinned(), any('AVX-512' in str(w.message) for w in seen))"
    )
    pinned, warned = _pinned_in_a_fresh_process(code).split()
    assert warned == str(pinned == "False")  # warned exactly where numpy is not held
