"""worldplan's tests; importing `models` first holds numpy at one instruction set."""

import models  # noqa: F401
