"""Durable agents: one SQLite file that keeps, for every agent, its creation request, its
latest snapshot and the log of what it was told since.

An agent is its creation request, then everything it was told in order (steps, transition
batches, objective swaps), applied by deterministic code. So the store commits each
acknowledged request to the log before the reply goes out, and now and then a snapshot of
all the agent's numbers (`Agent.state_dict`: weights, optimiser moments, normalisers,
replay, generators, statistics, the shifted plan and the context), after which the log
before it is dropped. Recovery loads the snapshot and applies the log after it
(`Agent.apply`): the agent is, bit for bit, the one that would have existed without the
crash. Only the latest snapshot is kept, so the replay is stored once.

SQLite in WAL mode: a committed transaction survives a killed process; with
`synchronous=FULL` it also survives a power loss (https://www.sqlite.org/wal.html).
"""

from __future__ import annotations

import io
import json
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from models.errors import WorldplanError

SCHEMA_VERSION = 1
"""`PRAGMA user_version` of the layout below; a store of another version is refused."""
SCHEMA = """
CREATE TABLE agents (
    id TEXT PRIMARY KEY,
    created REAL NOT NULL,
    request TEXT NOT NULL            -- the creation body, every default filled in (JSON)
);
CREATE TABLE snapshots (
    agent_id TEXT PRIMARY KEY REFERENCES agents (id) ON DELETE CASCADE,
    sequence INTEGER NOT NULL,       -- the last log entry the snapshot includes
    taken REAL NOT NULL,
    request TEXT NOT NULL,           -- the agent's settings then (its objective swapped in)
    state BLOB NOT NULL              -- Agent.state_dict as an .npz archive (no pickles)
);
CREATE TABLE log (
    agent_id TEXT NOT NULL REFERENCES agents (id) ON DELETE CASCADE,
    sequence INTEGER NOT NULL,
    kind TEXT NOT NULL,              -- step, steps, plan, transitions, objective, refit
    body TEXT NOT NULL,              -- its arguments (JSON; floats round-trip exactly)
    PRIMARY KEY (agent_id, sequence)
) WITHOUT ROWID;
"""
MEMORY = ":memory:"
"""`--data :memory:`: no store; agents live and die with the process."""
FILE_NAME = "agents.sqlite3"


class StoreError(WorldplanError):
    """The store cannot be read or written; `status` is the HTTP status to answer with
    (503: unavailable; 507: full)."""

    def __init__(self, message: str, status: int = 503) -> None:
        super().__init__(message)
        self.status = status


def encode_state(state: dict[str, NDArray]) -> bytes:
    """An agent's numbers as an .npz archive."""
    buffer = io.BytesIO()
    np.savez(buffer, **state)
    return buffer.getvalue()


def decode_state(data: bytes) -> dict[str, NDArray]:
    """The inverse of `encode_state`; refuses pickled objects."""
    with np.load(io.BytesIO(data), allow_pickle=False) as archive:
        return {name: archive[name] for name in archive.files}


class AgentStore:
    """The SQLite file under `folder`, opened and checked at once: a folder that cannot be
    written, a file that is not a database and a store of another schema version are each a
    `StoreError` that names the file."""

    def __init__(self, folder: Path, synchronous: str = "NORMAL") -> None:
        self.path = Path(folder).expanduser() / FILE_NAME
        self._lock = threading.Lock()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(
                self.path, check_same_thread=False, isolation_level=None, timeout=10
            )
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute(f"PRAGMA synchronous={synchronous}")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._migrate()
        except (OSError, sqlite3.Error) as exc:
            raise StoreError(f"store {self.path}: {exc}") from None

    def _migrate(self) -> None:
        (version,) = self._db.execute("PRAGMA user_version").fetchone()
        tables = self._db.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
        if version == 0 and tables == 0:  # a new store
            self._db.executescript(
                f"BEGIN IMMEDIATE; {SCHEMA} PRAGMA user_version={SCHEMA_VERSION}; COMMIT;"
            )
            return
        if version != SCHEMA_VERSION:
            raise StoreError(
                f"schema version {version}, this worldplan reads version {SCHEMA_VERSION} "
                "(written by another version; refused rather than misread)"
            )
        self._db.execute("SELECT id, request FROM agents LIMIT 1").fetchall()  # readable?

    def _transaction(self) -> Any:
        return _Transaction(self._db)

    @contextmanager
    def _guarded(self) -> Iterator[None]:
        """Under the lock; an SQLite error becomes a StoreError naming the file (507 when
        the database or disk is full, else 503)."""
        with self._lock:
            try:
                yield
            except sqlite3.Error as exc:
                full = getattr(exc, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL
                raise StoreError(f"store {self.path}: {exc}", 507 if full else 503) from None

    def _write(self, statements: list[tuple[str, tuple]]) -> None:
        """Run `statements` as one committed transaction."""
        with self._guarded(), self._transaction():
            for sql, parameters in statements:
                self._db.execute(sql, parameters)

    # ---- what the registry and the journals call ---------------------------------------

    def add_agent(self, agent_id: str, request: dict, state: bytes) -> None:
        """Store a new agent: its creation request and its first snapshot (log entry 0)."""
        self._write(
            [
                (
                    "INSERT INTO agents VALUES (?, ?, ?)",
                    (agent_id, time.time(), json.dumps(request)),
                ),
                (
                    "INSERT INTO snapshots VALUES (?, 0, ?, ?, ?)",
                    (agent_id, time.time(), json.dumps(request), state),
                ),
            ]
        )

    def append(self, agent_id: str, sequence: int, kind: str, body: dict) -> None:
        """Commit one log entry."""
        self._write(
            [
                (
                    "INSERT INTO log VALUES (?, ?, ?, ?)",
                    (agent_id, sequence, kind, json.dumps(body)),
                )
            ]
        )

    def snapshot(self, agent_id: str, sequence: int, request: dict, state: bytes) -> None:
        """Replace the agent's snapshot and drop the log entries it includes."""
        self._write(
            [
                (
                    "INSERT OR REPLACE INTO snapshots VALUES (?, ?, ?, ?, ?)",
                    (agent_id, sequence, time.time(), json.dumps(request), state),
                ),
                ("DELETE FROM log WHERE agent_id = ? AND sequence <= ?", (agent_id, sequence)),
            ]
        )

    def delete(self, agent_id: str) -> None:
        """Forget the agent: request, snapshot and log."""
        self._write([("DELETE FROM agents WHERE id = ?", (agent_id,))])

    def agent(self, agent_id: str) -> StoredAgent:
        """One stored agent (it must exist)."""
        with self._guarded():
            return self._stored(agent_id)

    def agents(self) -> list[StoredAgent]:
        """Every stored agent, oldest first."""
        with self._guarded():
            rows = self._db.execute("SELECT id FROM agents ORDER BY created, id").fetchall()
            return [self._stored(agent_id) for (agent_id,) in rows]

    def _stored(self, agent_id: str) -> StoredAgent:
        sequence, settings, state = self._db.execute(
            "SELECT sequence, request, state FROM snapshots WHERE agent_id = ?", (agent_id,)
        ).fetchone()
        log = self._db.execute(
            "SELECT sequence, kind, body FROM log WHERE agent_id = ? ORDER BY sequence",
            (agent_id,),
        ).fetchall()
        return StoredAgent(
            agent_id,
            json.loads(settings),
            sequence,
            bytes(state),
            [(number, kind, json.loads(body)) for number, kind, body in log],
        )

    def size_bytes(self) -> int:
        """The database's pages in use, in bytes."""
        with self._lock:
            pages = self._db.execute("PRAGMA page_count").fetchone()[0]
            free = self._db.execute("PRAGMA freelist_count").fetchone()[0]
            size = self._db.execute("PRAGMA page_size").fetchone()[0]
        return (pages - free) * size

    def close(self) -> None:
        with self._lock:
            self._db.close()


@dataclass(frozen=True, slots=True)
class StoredAgent:
    """What the store holds of one agent: its latest snapshot and the log after it."""

    id: str
    request: dict
    """The agent's settings at the snapshot (the creation body, objective swaps applied)."""
    sequence: int
    """The last log entry the snapshot includes."""
    state: bytes
    log: list[tuple[int, str, dict]]


class _Transaction:
    """BEGIN IMMEDIATE ... COMMIT, or ROLLBACK on an exception."""

    def __init__(self, db: sqlite3.Connection) -> None:
        self.db = db

    def __enter__(self) -> None:
        if not self.db.in_transaction:
            self.db.execute("BEGIN IMMEDIATE")

    def __exit__(self, kind: Any, *_: Any) -> None:
        if not self.db.in_transaction:
            return
        if kind is None:
            self.db.execute("COMMIT")
        else:
            self.db.execute("ROLLBACK")
