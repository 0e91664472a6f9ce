"""The `worldplan` command line, on top of every other layer."""

import worldplan.models  # noqa: E402,F401 - first: it holds numpy at one instruction set (models/cpu.py)
