"""worldplan's tests; importing `models` first holds numpy at one instruction set."""

import worldplan.models  # noqa: F401
