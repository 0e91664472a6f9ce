"""Replay memory of observed transitions, sampled as windows that never cross an episode.

Transitions may arrive from several environments interleaved (a batched step): each stored
transition links to the next one of its own episode, so windows and n-step sequences follow
one environment's stream whatever came between. The buffer writes one stream at a time;
`cursor` parks and resumes the others. With a single stream the links are i -> i + 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

FIELDS = ("states", "actions", "next_states", "reinforcements", "contexts", "terminals")
"""What each stored transition holds; `terminals` is 1 where the transition ended its episode."""


class Transitions(NamedTuple):
    """A batch of observed transitions, one row each, in `WorldModel.record`'s order (so
    `model.record(*batch)`); the service's batches and its log use it too."""

    states: ArrayLike
    actions: ArrayLike
    next_states: ArrayLike
    reinforcements: ArrayLike
    terminals: ArrayLike | None = None
    """1 where the transition ended its episode in an absorbing state."""
    truncated: ArrayLike | None = None
    """1 where the episode was cut by a time limit (not absorbing)."""

    def to_json(self) -> dict[str, list | None]:
        """Plain lists, as the service logs a batch."""
        return {k: None if v is None else np.asarray(v).tolist() for k, v in self._asdict().items()}

    @classmethod
    def from_json(cls, data: dict[str, list | None]) -> Transitions:
        """Inverse of `to_json`."""
        return cls(**{k: None if v is None else np.asarray(v) for k, v in data.items()})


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


NONE = -1
"""A link to no transition: the episode ends here (or starts here), or it is not stored."""


class ReplayBuffer:
    """A ring of the newest `capacity` transitions, each with the context it was seen in."""

    def __init__(self, capacity: int, dims: dict[str, int]) -> None:
        self.capacity = capacity
        dims = {**dims, "terminals": 1}
        self.data = {name: np.zeros((capacity, dims[name])) for name in FIELDS}
        self.episode_start = np.zeros(capacity, dtype=np.int64)
        """Logical index of the first transition of each stored transition's episode."""
        self.successor = np.full(capacity, NONE, dtype=np.int64)
        """Logical index of the next transition of the same episode (NONE: none yet)."""
        self.predecessor = np.full(capacity, NONE, dtype=np.int64)
        """Logical index of the previous transition of the same episode (NONE: the first)."""
        self.total = 0
        self._current_start = NONE
        """Where the writing stream's running episode began (NONE: the next append begins one)."""
        self._last = NONE
        """The writing stream's newest transition in its running episode."""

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
        index, slot = self.total, self.total % self.capacity
        absorbing = terminal if absorbing is None else absorbing
        transition = {**transition, "terminals": float(absorbing)}
        for name in FIELDS:
            self.data[name][slot] = transition[name]
        if self._current_start == NONE:
            self._current_start = index
        linked = self._last != NONE and self._last > index - self.capacity  # still stored
        if linked:
            self.successor[self._last % self.capacity] = index
        self.predecessor[slot] = self._last if linked else NONE
        self.successor[slot] = NONE
        self.episode_start[slot] = self._current_start
        self.total += 1
        self._last = index
        if terminal:
            self.end_episode()

    def end_episode(self) -> None:
        """Start a new episode with the writing stream's next transition."""
        self._current_start = self._last = NONE

    @property
    def cursor(self) -> tuple[int, int]:
        """The writing stream's place: where its running episode began and its newest
        transition (NONE, NONE between episodes). Set it to write another stream."""
        return self._current_start, self._last

    @cursor.setter
    def cursor(self, value: tuple[int, int]) -> None:
        self._current_start, self._last = self.checked_cursor(value)

    def checked_cursor(self, value: tuple[int, int]) -> tuple[int, int]:
        """`value` as a cursor, or a ValueError if no stream of this buffer can be there."""
        current, last = (int(v) for v in value)
        if not _writing(current, last, self.total):
            raise ValueError(f"replay cursor {value}: not a stream of {self.total} transitions")
        return current, last

    def newest_starts(self, count: int, length: int) -> NDArray[np.int64]:
        """Starts of the windows that end at each of the `count` newest transitions."""
        starts = np.arange(max(self.oldest, self.total - count), self.total)
        for _ in range(length - 1):  # back along each one's own stream, within its episode
            back = self.predecessor[starts % self.capacity]
            starts = np.where(back >= self.oldest, back, starts)
        return starts

    def _follow(self, starts: NDArray[np.int64], length: int) -> tuple[NDArray, NDArray]:
        """The slots of `length` transitions along each start's stream, and where they are
        in its episode (False from the episode's end on; the start's slot fills those)."""
        index = np.empty((len(starts), length), dtype=np.int64)
        index[:, 0] = starts
        for k in range(1, length):
            index[:, k] = self.successor[index[:, k - 1] % self.capacity]
            index[:, k] = np.where(index[:, k - 1] == NONE, NONE, index[:, k])
        valid = index != NONE
        return np.where(valid, index, starts[:, None]) % self.capacity, valid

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
            rows = [self.data[name][slots][:, None, :] for name in FIELDS[:4]]
            return Windows(*rows, self.data["contexts"][slots], np.ones((len(starts), 1)))
        slots, valid = self._follow(starts, length)
        mask = valid.astype(np.float64)
        return Windows(
            states=self.data["states"][slots],
            actions=self.data["actions"][slots],
            next_states=self.data["next_states"][slots],
            reinforcements=self.data["reinforcements"][slots],
            contexts=self.data["contexts"][starts % self.capacity],
            mask=mask,
        )

    def sequences(
        self, starts: NDArray[np.int64], length: int, fields: tuple[str, ...] = FIELDS
    ) -> tuple[dict[str, NDArray[np.float64]], NDArray[np.float64]]:
        """The `fields` (default: all) of `length` consecutive transitions from each of
        `starts`, as (B, length, dim) arrays, and the (B, length) mask that is 0 from where
        the window leaves its episode (or passes the newest transition) on."""
        slots, valid = self._follow(starts, length)
        return {name: self.data[name][slots] for name in fields}, valid.astype(np.float64)

    def copy(self) -> ReplayBuffer:
        """An independent buffer with the same contents."""
        twin = ReplayBuffer.__new__(ReplayBuffer)
        twin.capacity, twin.total = self.capacity, self.total
        twin._current_start, twin._last = self.cursor
        twin.data = {name: array.copy() for name, array in self.data.items()}
        for name in LINKS:
            setattr(twin, name, getattr(self, name).copy())
        return twin

    def state_dict(self) -> dict[str, NDArray]:
        """Stored transitions in chronological order plus the episode bookkeeping."""
        order = np.arange(self.oldest, self.total) % self.capacity
        state: dict[str, NDArray] = {name: self.data[name][order] for name in FIELDS}
        for name in LINKS:
            state[name] = getattr(self, name)[order]
        state["total"] = np.array(self.total)
        state["current_start"] = np.array(self._current_start)
        state["last"] = np.array(self._last)
        return state

    def load_state_dict(self, state: dict[str, NDArray]) -> None:
        """Restore what `state_dict` returned (a ValueError if its links are not a stored
        stream's). A state from before the links, of one stream, gets them rebuilt."""
        total = int(state["total"])
        oldest = max(0, total - self.capacity)
        index = np.arange(oldest, total)
        start = np.asarray(state["episode_start"], dtype=np.int64)
        current = int(state["current_start"])
        if "successor" in state:
            successor = np.asarray(state["successor"], dtype=np.int64)
            predecessor = np.asarray(state["predecessor"], dtype=np.int64)
            last = int(state["last"])
        else:  # consecutive transitions of one episode follow each other
            same = start[1:] == start[:-1]
            successor = np.append(np.where(same, index[1:], NONE), NONE)
            predecessor = np.insert(np.where(same, index[:-1], NONE), 0, NONE)
            last, current = (total - 1, current) if 0 <= current < total else (NONE, NONE)
        _check_links(index, start, successor, predecessor, current, last, total)
        self.total, self._current_start, self._last = total, current, last
        order = index % self.capacity
        for name in FIELDS:
            self.data[name][order] = state[name]
        self.episode_start[order] = start
        self.successor[order] = successor
        self.predecessor[order] = predecessor


LINKS = ("episode_start", "successor", "predecessor")
"""The episode bookkeeping stored beside each transition."""


def _check_links(index, start, successor, predecessor, current, last, total) -> None:
    """Links run forward in time, within one episode, between stored transitions."""
    if not (
        start.shape == successor.shape == predecessor.shape == index.shape
        and np.all(start <= index)
        and np.all((successor == NONE) | ((successor > index) & (successor < total)))
        and np.all((predecessor == NONE) | (predecessor < index))
        and _writing(current, last, total)
    ):
        raise ValueError("replay: its episode links are inconsistent")


def _writing(current: int, last: int, total: int) -> bool:
    """Whether (episode start, newest transition) is a place a stream can write on from."""
    return (current, last) == (NONE, NONE) or 0 <= current <= last < total
