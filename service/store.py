"""Durable agents: a database that keeps, for every agent, its creation request, its latest
snapshot and the log of what it was told since. One SQLite file on one machine
(`SqliteStore`), or a PostgreSQL database that every node of a cluster reaches
(`PostgresStore`); the schema and the durability promise are the same.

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
PostgreSQL commits through its write-ahead log (`synchronous_commit=on`, its default): a
committed transaction survives a crash of either side.
"""

from __future__ import annotations

import io
import json
import sqlite3
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import numpy as np
from numpy.typing import NDArray

from worldplan.models.errors import WorldplanError

SCHEMA_VERSION = 2
"""The version of the layout below (SQLite: `PRAGMA user_version`; PostgreSQL: the table
`worldplan_schema`); a store of version 1 gains the `owner` column (`MIGRATIONS`), one of
any other version is refused."""
SCHEMA = """
CREATE TABLE agents (
    id TEXT PRIMARY KEY,
    created {real} NOT NULL,
    request TEXT NOT NULL,           -- the creation body, every default filled in (JSON)
    owner TEXT NOT NULL DEFAULT ''   -- the tenant that created it ('' without authentication)
);
CREATE TABLE snapshots (
    agent_id TEXT PRIMARY KEY REFERENCES agents (id) ON DELETE CASCADE,
    sequence BIGINT NOT NULL,        -- the last log entry the snapshot includes
    taken {real} NOT NULL,
    request TEXT NOT NULL,           -- the agent's settings then (its objective swapped in)
    state {blob} NOT NULL            -- Agent.state_dict as an .npz archive (no pickles)
);
CREATE TABLE log (
    agent_id TEXT NOT NULL REFERENCES agents (id) ON DELETE CASCADE,
    sequence BIGINT NOT NULL,
    kind TEXT NOT NULL,              -- step, steps, plan, transitions, objective, refit
    body TEXT NOT NULL,              -- its arguments (JSON; floats round-trip exactly)
    PRIMARY KEY (agent_id, sequence)
){table_options};
"""
MIGRATIONS = {1: "ALTER TABLE agents ADD COLUMN owner TEXT NOT NULL DEFAULT ''"}
"""The statement that brings a store of version N to N + 1."""
MEMORY = ":memory:"
"""`--data :memory:`: no store; agents live and die with the process."""
FILE_NAME = "agents.sqlite3"


class RegistryFull(WorldplanError):
    """No room for another agent (of the whole service, or of one tenant)."""


def check_room(
    agents: int,
    max_agents: int | None,
    owned: int = 0,
    max_owned: int | None = None,
    owner: str = "",
) -> None:
    """`RegistryFull` if one more agent would pass the service's limit (`agents` of
    `max_agents`) or its tenant's (`owned` of `max_owned`, `owner`'s); None: no limit."""
    if max_agents is not None and agents >= max_agents:
        raise RegistryFull(f"at most {max_agents} agents; delete one first")
    if max_owned is not None and owned >= max_owned:
        raise RegistryFull(
            f"at most {max_owned} agents per tenant, and {owner!r} has them; delete one first"
        )


class StoreError(WorldplanError):
    """The store cannot be read or written; `status` is the HTTP status to answer with
    (503: unavailable; 507: full)."""

    def __init__(self, message: str, status: int = 503) -> None:
        super().__init__(message)
        self.status = status

    def __reduce__(self):  # pickled whole (status too) from an agent's process
        return type(self), (self.args[0], self.status)


def encode_state(state: dict[str, NDArray]) -> bytes:
    """An agent's numbers as an .npz archive."""
    buffer = io.BytesIO()
    np.savez(buffer, **state)
    return buffer.getvalue()


def decode_state(data: bytes) -> dict[str, NDArray]:
    """The inverse of `encode_state`; refuses pickled objects."""
    with np.load(io.BytesIO(data), allow_pickle=False) as archive:
        return {name: archive[name] for name in archive.files}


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
    owner: str = ""
    """The tenant that created it."""


def open_store(data: str, database: str | None = None, synchronous: str = "NORMAL") -> AgentStore:
    """The store the settings name: PostgreSQL at `database` (a postgresql:// URL) if given,
    else the SQLite file in the folder `data`."""
    if database is not None:
        return PostgresStore(database)
    return SqliteStore(Path(data), synchronous)


class AgentStore(ABC):
    """What the registry and the journals call, in SQL both databases run (`?` stands for
    a parameter). A subclass connects, runs one statement and one transaction, and says
    which of its errors mean "full"; every error is a `StoreError` naming the store."""

    where: str
    """The store as messages name it: the file, or the URL without its password."""

    def __init__(self) -> None:
        self._lock = threading.Lock()

    @abstractmethod
    def _run(self, sql: str, parameters: tuple = ()) -> list[tuple]:
        """Run one statement (inside the current transaction, if any); its rows."""

    @abstractmethod
    def _transaction(self, write: bool = True) -> Any:
        """A context manager: one committed transaction, rolled back on an exception (a
        read-only one reads one consistent state of the store)."""

    @abstractmethod
    def _full(self, exc: Exception) -> bool | None:
        """True when `exc` says the store is full; None when it is not this database's
        error at all (it propagates)."""

    @abstractmethod
    def size_bytes(self) -> int:
        """The space the agents take in the database, in bytes."""

    @abstractmethod
    def close(self) -> None:
        """Close the connection."""

    @contextmanager
    def _guarded(self) -> Iterator[None]:
        """Under the lock; a database error becomes a StoreError naming the store (507 when
        the database or disk is full, else 503)."""
        with self._lock:
            try:
                yield
            except Exception as exc:
                full = self._full(exc)
                if full is None:
                    raise
                status = 507 if full else 503
                raise StoreError(f"store {self.where}: {_line(exc)}", status) from None

    def _write(self, statements: list[tuple[str, tuple]]) -> None:
        """Run `statements` as one committed transaction."""
        with self._guarded(), self._transaction():
            for sql, parameters in statements:
                self._run(sql, parameters)

    def add_agent(
        self,
        agent_id: str,
        request: dict,
        state: bytes,
        owner: str = "",
        max_agents: int | None = None,
        max_owned: int | None = None,
    ) -> None:
        """Store a new agent: its creation request, its owner and its first snapshot (log
        entry 0); `RegistryFull` if the store holds `max_agents` agents, or `max_owned` of
        `owner`'s, counted in the same transaction as the insert (creations are serialised:
        exact however many servers share the store)."""
        with self._guarded(), self._transaction():
            self._serialise_creations()
            ((agents, owned),) = self._run(
                "SELECT count(*), count(*) FILTER (WHERE owner = ?) FROM agents", (owner,)
            )
            check_room(agents, max_agents, owned, max_owned, owner)
            self._run(
                "INSERT INTO agents (id, created, request, owner) VALUES (?, ?, ?, ?)",
                (agent_id, time.time(), json.dumps(request), owner),
            )
            self._run(
                "INSERT INTO snapshots VALUES (?, 0, ?, ?, ?)",
                (agent_id, time.time(), json.dumps(request), state),
            )

    @abstractmethod
    def _serialise_creations(self) -> None:
        """Make concurrent creations wait for each other, inside the transaction."""

    def owner(self, agent_id: str) -> str | None:
        """The tenant a stored agent belongs to, or None if the store does not hold it."""
        with self._guarded(), self._transaction(write=False):
            rows = self._run("SELECT owner FROM agents WHERE id = ?", (agent_id,))
        return rows[0][0] if rows else None

    def summaries(self) -> list[tuple[str, str, dict]]:
        """Every stored agent's id, owner and settings (its latest snapshot's), oldest
        first, without its numbers: what a listing shows of an agent not in memory."""
        with self._guarded(), self._transaction(write=False):
            rows = self._run(
                "SELECT a.id, a.owner, s.request FROM agents a JOIN snapshots s "
                "ON s.agent_id = a.id ORDER BY a.created, a.id"
            )
        return [(agent_id, owner, json.loads(request)) for agent_id, owner, request in rows]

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
                    "INSERT INTO snapshots VALUES (?, ?, ?, ?, ?) ON CONFLICT (agent_id) DO "
                    "UPDATE SET sequence = excluded.sequence, taken = excluded.taken, "
                    "request = excluded.request, state = excluded.state",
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
        with self._guarded(), self._transaction(write=False):
            return self._stored(agent_id)

    def _stored(self, agent_id: str) -> StoredAgent:
        rows = self._run(
            "SELECT s.sequence, s.request, s.state, a.owner FROM snapshots s JOIN agents a "
            "ON a.id = s.agent_id WHERE s.agent_id = ?",
            (agent_id,),
        )
        if not rows:
            raise KeyError(agent_id)
        ((sequence, settings, state, owner),) = rows
        log = self._run(
            "SELECT sequence, kind, body FROM log WHERE agent_id = ? ORDER BY sequence",
            (agent_id,),
        )
        return StoredAgent(
            agent_id,
            json.loads(settings),
            sequence,
            bytes(state),
            [(number, kind, json.loads(body)) for number, kind, body in log],
            owner,
        )


class SqliteStore(AgentStore):
    """The SQLite file under `folder`, opened and checked at once: a folder that cannot be
    written, a file that is not a database and a store of another schema version are each a
    `StoreError` that names the file."""

    def __init__(self, folder: Path, synchronous: str = "NORMAL") -> None:
        super().__init__()
        self.path = Path(folder).expanduser() / FILE_NAME
        self.where = str(self.path)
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
            schema = SCHEMA.format(real="REAL", blob="BLOB", table_options=" WITHOUT ROWID")
            self._db.executescript(
                f"BEGIN IMMEDIATE; {schema} PRAGMA user_version={SCHEMA_VERSION}; COMMIT;"
            )
            return
        if version in MIGRATIONS:
            self._db.executescript(
                f"BEGIN IMMEDIATE; {MIGRATIONS[version]}; PRAGMA user_version={version + 1}; "
                "COMMIT;"
            )
            version += 1
        _check_version(self.where, version)
        self._db.execute("SELECT id, request, owner FROM agents LIMIT 1").fetchall()  # readable?

    def _run(self, sql: str, parameters: tuple = ()) -> list[tuple]:
        return self._db.execute(sql, parameters).fetchall()

    def _serialise_creations(self) -> None:
        """BEGIN IMMEDIATE has: one writer at a time."""

    def _transaction(self, write: bool = True) -> Any:
        return _SqliteTransaction(self._db, "BEGIN IMMEDIATE" if write else "BEGIN")

    def _full(self, exc: Exception) -> bool | None:
        if not isinstance(exc, sqlite3.Error):
            return None
        return getattr(exc, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL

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


class _SqliteTransaction:
    """BEGIN [IMMEDIATE] ... COMMIT, or ROLLBACK on an exception."""

    def __init__(self, db: sqlite3.Connection, begin: str) -> None:
        self.db, self.begin = db, begin

    def __enter__(self) -> None:
        if not self.db.in_transaction:
            self.db.execute(self.begin)

    def __exit__(self, kind: Any, *_: Any) -> None:
        if not self.db.in_transaction:
            return
        if kind is None:
            self.db.execute("COMMIT")
        else:
            self.db.execute("ROLLBACK")


class PostgresStore(AgentStore):
    """The PostgreSQL database at `url` (`postgresql://user@host:port/name`, libpq's
    connection URI), through psycopg 3. The tables are made on first use, under an
    advisory lock so that several processes starting at once make them once. A connection
    that breaks (the server restarted) is opened again on the next call; the call that
    met the break is a 503, and nothing it did was committed."""

    LOCK_KEY = 0x776F726C64  # "world": the advisory lock held while the tables are made

    def __init__(self, url: str) -> None:
        super().__init__()
        self.url = url
        parts = urlsplit(url)
        if parts.scheme not in ("postgresql", "postgres"):
            raise ValueError(f"database: {url!r} is not a postgresql:// URL")
        netloc = parts.netloc.rpartition("@")[2]
        user = parts.username
        self.where = urlunsplit(
            parts._replace(netloc=f"{user}@{netloc}" if user else netloc)
        )  # no password in a message
        try:
            import psycopg  # only a PostgreSQL store needs it
        except ImportError:
            raise StoreError(
                f"store {self.where}: psycopg is not installed: pip install 'worldplan[postgresql]'"
            ) from None
        self._psycopg, self._db = psycopg, None
        try:
            self._connect()
            with self._db.transaction():
                self._db.execute("SELECT pg_advisory_xact_lock(%s)", (self.LOCK_KEY,))
                self._migrate()
        except psycopg.Error as exc:
            raise StoreError(f"store {self.where}: {_line(exc)}") from None

    def _connect(self) -> None:
        self._db = self._psycopg.connect(self.url, autocommit=True, connect_timeout=10)

    def _serialise_creations(self) -> None:
        self._run("SELECT pg_advisory_xact_lock(?)", (self.LOCK_KEY + 1,))

    def _migrate(self) -> None:
        exists = self._db.execute("SELECT to_regclass('worldplan_schema')").fetchone()[0]
        if exists is None:
            self._db.execute(SCHEMA.format(real="DOUBLE PRECISION", blob="BYTEA", table_options=""))
            self._db.execute("CREATE TABLE worldplan_schema (version INTEGER NOT NULL)")
            self._db.execute("INSERT INTO worldplan_schema VALUES (%s)", (SCHEMA_VERSION,))
            return
        (version,) = self._db.execute("SELECT version FROM worldplan_schema").fetchone()
        if version in MIGRATIONS:
            self._db.execute(MIGRATIONS[version])
            self._db.execute("UPDATE worldplan_schema SET version = %s", (version + 1,))
            version += 1
        _check_version(self.where, version)

    def _run(self, sql: str, parameters: tuple = ()) -> list[tuple]:
        cursor = self._db.execute(sql.replace("?", "%s"), parameters)
        return cursor.fetchall() if cursor.description is not None else []

    @contextmanager
    def _transaction(self, write: bool = True) -> Iterator[None]:
        if self._db is None or self._db.closed:
            self._connect()
        with self._db.transaction():
            yield

    def _full(self, exc: Exception) -> bool | None:
        errors = self._psycopg.errors
        if not isinstance(exc, self._psycopg.Error):
            return None
        if self._db is not None and self._db.broken:
            self._db = None  # opened again on the next call
        return isinstance(exc, errors.DiskFull | errors.OutOfMemory | errors.ProgramLimitExceeded)

    def size_bytes(self) -> int:
        """The three tables with their indexes and TOAST data, in bytes."""
        with self._guarded(), self._transaction(write=False):
            rows = self._run(
                "SELECT sum(pg_total_relation_size(c)) FROM unnest(?::regclass[]) AS c",
                (["agents", "snapshots", "log"],),
            )
        return int(rows[0][0])

    def close(self) -> None:
        with self._lock:
            if self._db is not None:
                self._db.close()


def _line(exc: Exception) -> str:
    """An error's message on one line (libpq's run over several)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def _check_version(where: str, version: int) -> None:
    if version != SCHEMA_VERSION:
        raise StoreError(
            f"store {where}: schema version {version}, this worldplan reads version "
            f"{SCHEMA_VERSION} (written by another version; refused rather than misread)"
        )
