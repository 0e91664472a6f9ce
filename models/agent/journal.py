"""The agent's journal: every request that changed it, told to whoever keeps a log (the
service's durable registry), and replayed through the same code that first ran it."""

from __future__ import annotations

from worldplan.models.objective import Objective
from worldplan.models.replay import Transitions


class JournalReplay:
    """Logging and replaying the agent's requests (`Agent` mixes it in)."""

    def apply(self, kind: str, body: dict) -> None:
        """Replay one logged request (`journal`) through the same code that first ran it.
        An objective swap's re-fit runs here at once, on the replay as it was at the swap,
        and is installed where the log says it was."""
        if kind == "step":
            self.step(**body)
        elif kind == "steps":
            self.step_batch(**body)
        elif kind == "plan":
            self.plan(**body)
        elif kind == "transitions":
            self.add_transitions(Transitions.from_json(body))
        elif kind == "objective":
            self._swap(Objective.from_dict(body))
            if self.value is not None:
                fitted, inputs = self._refit_inputs()
                fitted.refit(*inputs, cancelled=lambda: False)
                self._replayed_fit = fitted
        elif kind == "refit":
            fitted = self._replayed_fit
            if fitted is None:  # swapped before the snapshot, which marked it as re-fitting
                fitted, inputs = self._refit_inputs()
                fitted.refit(*inputs, cancelled=lambda: False)
            self._install(fitted)
            self._replayed_fit, self._resume_refit = None, False
        else:
            raise ValueError(f"kind={kind!r}: not a logged request")

    def finish_replay(self) -> None:
        """After the log: a re-fit that was still running when the process ended installs
        what it would have (the fit of the swap's replay); one running when the snapshot
        was taken starts again."""
        if self._replayed_fit is not None and self.value.refitting:
            self._install(self._replayed_fit)
            self._logged("refit", {})
        elif self._resume_refit and self._replayed_fit is None:
            self._start_refit()  # snapshotted mid re-fit (at a shutdown, say): fit again
        self._replayed_fit, self._resume_refit = None, False

    def saved(self) -> None:
        """Tell the journal to snapshot the agent now (after `PUT .../model`, which is not
        logged as a request)."""
        self._logged("snapshot", {})

    def _logged(self, kind: str, body: dict) -> None:
        if self.journal is not None:
            self.journal(kind, body)
