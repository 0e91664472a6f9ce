"""Replay memory of observed transitions, sampled as windows that never cross an episode."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FIELDS = ("states", "actions", "next_states", "reinforcements", "contexts", "terminals")
"""What each stored transition holds; `terminals` is 1 where the transition ended its episode."""


def columns(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """(B, L, d) windows to the (d, B*L) column layout of the mapped losses: each window's L
    columns side by side."""
    return x.reshape(-1, x.shape[-1]).T


@dataclass(slots=True)
class Windows:
    """A batch of B windows of L consecutive transitions; `mask` is 0 past an episode's end."""

    states: NDArray[np.float64]
    """(B, L, state_dim)"""
    actions: NDArray[np.float64]
    """(B, L, action_dim)"""
    next_states: NDArray[np.float64]
    """(B, L, state_dim)"""
    reinforcements: NDArray[np.float64]
    """(B, L, reinforcement_dim)"""
    contexts: NDArray[np.float64]
    """(B, context_dim): the model's context before each window's first transition."""
    mask: NDArray[np.float64]
    """(B, L): 1 where the transition belongs to the window."""


class ReplayBuffer:
    """A ring of the newest `capacity` transitions, each with the context it was seen in."""

    def __init__(self, capacity: int, dims: dict[str, int]) -> None:
        self.capacity = capacity
        dims = {**dims, "terminals": 1}
        self.data = {name: np.zeros((capacity, dims[name])) for name in FIELDS}
        self.episode_start = np.zeros(capacity, dtype=np.int64)
        self.total = 0
        self._current_start = 0

    def __len__(self) -> int:
        return min(self.total, self.capacity)

    @property
    def oldest(self) -> int:
        """Logical index of the oldest stored transition."""
        return max(0, self.total - self.capacity)

    def append(
        self,
        transition: dict[str, NDArray[np.float64]],
        terminal: bool,
        absorbing: bool | None = None,
    ) -> None:
        """Store one transition; `terminal` ends its episode, and it is `absorbing` (stored in
        `terminals`; default: `terminal`) unless the episode ended by a time limit."""
        slot = self.total % self.capacity
        absorbing = terminal if absorbing is None else absorbing
        transition = {**transition, "terminals": float(absorbing)}
        for name in FIELDS:
            self.data[name][slot] = transition[name]
        self.episode_start[slot] = self._current_start
        self.total += 1
        if terminal:
            self._current_start = self.total

    def end_episode(self) -> None:
        """Start a new episode with the next transition."""
        self._current_start = self.total

    def newest_starts(self, count: int, length: int) -> NDArray[np.int64]:
        """Starts of the windows that end at each of the `count` newest transitions."""
        ends = np.arange(max(self.oldest, self.total - count), self.total)
        first = np.maximum(self.episode_start[ends % self.capacity], self.oldest)
        return np.maximum(ends - length + 1, first)

    def transitions(self, indices: NDArray[np.int64]) -> dict[str, NDArray[np.float64]]:
        """The stored rows at logical `indices`, field by field (each (len(indices), dim))."""
        slots = indices % self.capacity
        return {name: self.data[name][slots] for name in FIELDS}

    def random_starts(self, rng: np.random.Generator, count: int) -> NDArray[np.int64]:
        """Uniformly drawn window starts."""
        return rng.integers(self.oldest, self.total, size=count)

    def windows(self, starts: NDArray[np.int64], length: int) -> Windows:
        """Gather windows of `length` transitions from logical indices `starts`."""
        if length == 1:  # feed-forward models: single transitions, every one valid
            slots = starts % self.capacity
            rows = {name: self.data[name][slots][:, None, :] for name in FIELDS}
            return Windows(
                rows["states"],
                rows["actions"],
                rows["next_states"],
                rows["reinforcements"],
                self.data["contexts"][slots],
                np.ones((len(starts), 1)),
            )
        index = starts[:, None] + np.arange(length)[None, :]
        valid = index < self.total
        slots = np.where(valid, index, starts[:, None]) % self.capacity
        same = self.episode_start[slots] == self.episode_start[starts % self.capacity][:, None]
        mask = (valid & same).astype(np.float64)
        return Windows(
            states=self.data["states"][slots],
            actions=self.data["actions"][slots],
            next_states=self.data["next_states"][slots],
            reinforcements=self.data["reinforcements"][slots],
            contexts=self.data["contexts"][starts % self.capacity],
            mask=mask,
        )

    def sequences(
        self, starts: NDArray[np.int64], length: int
    ) -> tuple[dict[str, NDArray[np.float64]], NDArray[np.float64]]:
        """Every field of `length` consecutive transitions from each of `starts`, as
        (B, length, dim) arrays, and the (B, length) mask that is 0 from where the window
        leaves its episode (or passes the newest transition) on."""
        index = starts[:, None] + np.arange(length)[None, :]
        valid = index < self.total
        slots = np.where(valid, index, starts[:, None]) % self.capacity
        same = self.episode_start[slots] == self.episode_start[starts % self.capacity][:, None]
        mask = np.cumprod(valid & same, axis=1).astype(np.float64)
        return {name: self.data[name][slots] for name in FIELDS}, mask

    def copy(self) -> ReplayBuffer:
        """An independent buffer with the same contents."""
        twin = ReplayBuffer.__new__(ReplayBuffer)
        twin.capacity, twin.total, twin._current_start = (
            self.capacity,
            self.total,
            self._current_start,
        )
        twin.data = {name: array.copy() for name, array in self.data.items()}
        twin.episode_start = self.episode_start.copy()
        return twin

    def state_dict(self) -> dict[str, NDArray]:
        """Stored transitions in chronological order plus the episode bookkeeping."""
        order = np.arange(self.oldest, self.total) % self.capacity
        state: dict[str, NDArray] = {name: self.data[name][order] for name in FIELDS}
        state["episode_start"] = self.episode_start[order]
        state["total"] = np.array(self.total)
        state["current_start"] = np.array(self._current_start)
        return state

    def load_state_dict(self, state: dict[str, NDArray]) -> None:
        """Restore what `state_dict` returned."""
        self.total = int(state["total"])
        self._current_start = int(state["current_start"])
        order = np.arange(self.oldest, self.total) % self.capacity
        for name in FIELDS:
            self.data[name][order] = state[name]
        self.episode_start[order] = state["episode_start"]
