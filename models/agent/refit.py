"""The cost-to-go's re-fit after an objective swap (section 3's objective changed without
retraining the world model): a copy of J fitted on a snapshot of the replay in a background
thread, installed by the next request that steps, plans or learns."""

from __future__ import annotations

import threading
from dataclasses import dataclass

from worldplan.models.value import ValueFunction


@dataclass(slots=True)
class Refit:
    """A copy of J being fitted in the background for a swapped objective."""

    fitted: ValueFunction
    thread: threading.Thread | None = None
    finished: bool = False
    """The fit ran to the end (not superseded by a newer swap, nor stopped by a delete)."""


class Refitting:
    """The agent's re-fit of J (`Agent` mixes it in): started on a swap, superseded by a newer
    one, stopped by a delete, settled under the agent's lock."""

    def wait_refit(self, timeout: float | None = None) -> bool:
        """Block until a running re-fit of the cost-to-go has ended, and put it back (as the
        next step would); False on timeout."""
        pending = self._refit
        if pending is not None and pending.thread is not None:
            pending.thread.join(timeout)
            if pending.thread.is_alive():
                return False
        with self.lock:
            self._settle_refit()
        return True

    def _start_refit(self) -> None:
        """Train a copy of J on a snapshot of the replay, off the lock, in the background. A
        newer swap supersedes an older re-fit, which stops within REFIT_CHUNK TD steps.
        Where J comes back is the next request that steps, plans or learns, which waits for
        the fit to end: not the moment the fit ends, which depends on the machine's speed."""
        self._cancel_refit()
        fitted, inputs = self._refit_inputs()
        pending = Refit(fitted)

        def run() -> None:
            pending.finished = fitted.refit(*inputs, cancelled=lambda: self._refit is not pending)

        pending.thread = threading.Thread(target=run, name=f"refit-{self.id}", daemon=True)
        self._refit = pending
        pending.thread.start()

    def _cancel_refit(self) -> None:
        """Stop a running re-fit (within REFIT_CHUNK TD steps) and forget it."""
        pending, self._refit = self._refit, None
        if pending is not None and pending.thread is not None:
            pending.thread.join()

    def _settle_refit(self) -> None:
        """Wait for a running re-fit to end and install it (the caller holds `lock`)."""
        pending = self._refit
        if pending is None:
            return
        if pending.thread is not None:
            pending.thread.join()
        if self._refit is pending and pending.finished:
            self._install(pending.fitted)
            self._logged("refit", {})

    def _refit_inputs(self) -> tuple[ValueFunction, tuple]:
        """A copy of J to re-fit, and what it learns from: the replay as it is now, the state
        normaliser and the new objective's stage arrays. Marks J as re-fitting."""
        backup = self._backup()
        backup = None if backup is None else backup.snapshot()
        inputs = (self.model.replay.copy(), self._norm_s(), self._stage_arrays(), backup)
        fitted = self.value.copy()
        self.value.refitting = True
        return fitted, inputs

    def _install(self, fitted: ValueFunction) -> None:
        self.value.load_state_dict(fitted.state_dict())
        self.value.refitting = False
        self._refit = None
