"""SQLite (WAL) storage: shows, the fleet assignment, the loaded/started show.

Every write is one transaction, so a show is stored whole or not at all and a
crash never leaves a half-written assignment. Methods are synchronous and
thread-safe; the API calls them through ``asyncio.to_thread``.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from shared.admission import Finding

__all__ = ["FleetPlan", "ShowRecord", "Store"]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS shows (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    drones INTEGER NOT NULL,
    duration REAL NOT NULL,
    created REAL NOT NULL,
    filename TEXT NOT NULL,
    sha256 TEXT NOT NULL,
    original BLOB NOT NULL,
    canonical BLOB NOT NULL,
    report TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS assignment (
    slot INTEGER PRIMARY KEY,
    sysid INTEGER NOT NULL UNIQUE
);
CREATE TABLE IF NOT EXISTS state (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
"""


class ShowRecord(BaseModel):
    """A stored show's description: what ``GET /shows`` lists (with ``loaded``)."""

    model_config = ConfigDict(frozen=True)

    id: str
    name: str
    drones: int
    duration: float = Field(description="s")
    created: float = Field(description="UTC seconds since the epoch")
    filename: str
    sha256: str
    format: str = ""
    warnings: list[Finding] = []
    notes: list[str] = []

    def report_json(self) -> str:
        """The admission summary as the ``report`` column holds it."""
        return self.model_dump_json(include={"format", "warnings", "notes"})


@dataclass(frozen=True)
class FleetPlan:
    """What the fleet is set up to fly (survives restarts)."""

    show_id: str | None
    assignment: dict[int, int]
    """slot → sysid"""
    neighbour_key: str | None
    start_at: float | None
    """UTC seconds, once started"""


class Store:
    def __init__(self, path: Path | str) -> None:
        self._lock = threading.Lock()
        self._db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        # FULL: NORMAL does not sync the WAL at commit, so a power loss rolls the last
        # commits back (a start time, a show the API reported stored)
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(_SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _tx(self, statements: list[tuple[str, tuple[Any, ...]]]) -> None:
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                for sql, args in statements:
                    self._db.execute(sql, args)
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    def _rows(self, sql: str, args: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
        with self._lock:
            return list(self._db.execute(sql, args).fetchall())

    # -- shows ---------------------------------------------------------------
    def add_show(
        self,
        rec: ShowRecord,
        original: bytes,
        canonical: bytes,
    ) -> None:
        self._tx(
            [
                (
                    "INSERT INTO shows VALUES (?,?,?,?,?,?,?,?,?,?)",
                    (
                        rec.id,
                        rec.name,
                        rec.drones,
                        rec.duration,
                        rec.created or time.time(),
                        rec.filename,
                        rec.sha256,
                        original,
                        canonical,
                        rec.report_json(),
                    ),
                )
            ]
        )

    _COLS = "id, name, drones, duration, created, filename, sha256, report"

    @staticmethod
    def _rec(row: tuple[Any, ...]) -> ShowRecord:
        fields = ("id", "name", "drones", "duration", "created", "filename", "sha256")
        return ShowRecord(**dict(zip(fields, row[:7], strict=True)), **json.loads(row[7]))

    def list_shows(self) -> list[ShowRecord]:
        return [
            self._rec(r) for r in self._rows(f"SELECT {self._COLS} FROM shows ORDER BY created")
        ]

    def get_show(self, show_id: str) -> ShowRecord | None:
        rows = self._rows(f"SELECT {self._COLS} FROM shows WHERE id = ?", (show_id,))
        return self._rec(rows[0]) if rows else None

    def show_bytes(self, show_id: str, which: str = "canonical") -> bytes | None:
        col = "canonical" if which == "canonical" else "original"
        rows = self._rows(f"SELECT {col} FROM shows WHERE id = ?", (show_id,))
        return bytes(rows[0][0]) if rows else None

    def delete_show(self, show_id: str) -> Literal["deleted", "loaded", "missing"]:
        """Delete a show unless it is the loaded one (checked in the same transaction)."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                loaded = self._db.execute(
                    "SELECT 1 FROM state WHERE key = 'show_id' AND value = ?", (show_id,)
                ).fetchone()
                n = 0
                if loaded is None:
                    n = self._db.execute("DELETE FROM shows WHERE id = ?", (show_id,)).rowcount
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")
        if loaded is not None:
            return "loaded"
        return "deleted" if n > 0 else "missing"

    # -- fleet plan ----------------------------------------------------------
    def set_plan(self, show_id: str, assignment: dict[int, int], neighbour_key: str) -> None:
        stmts: list[tuple[str, tuple[Any, ...]]] = [("DELETE FROM assignment", ())]
        stmts += [("INSERT INTO assignment VALUES (?, ?)", (s, v)) for s, v in assignment.items()]
        stmts += [
            ("INSERT OR REPLACE INTO state VALUES ('show_id', ?)", (show_id,)),
            ("INSERT OR REPLACE INTO state VALUES ('neighbour_key', ?)", (neighbour_key,)),
            ("DELETE FROM state WHERE key = 'start_at'", ()),
        ]
        self._tx(stmts)

    def put_plan(self, plan: FleetPlan) -> None:
        """Put back a plan exactly as ``plan()`` returned it (start time included)."""
        stmts: list[tuple[str, tuple[Any, ...]]] = [
            ("DELETE FROM assignment", ()),
            ("DELETE FROM state WHERE key IN ('show_id', 'neighbour_key', 'start_at')", ()),
        ]
        stmts += [
            ("INSERT INTO assignment VALUES (?, ?)", (s, v)) for s, v in plan.assignment.items()
        ]
        for key, value in (
            ("show_id", plan.show_id),
            ("neighbour_key", plan.neighbour_key),
            ("start_at", None if plan.start_at is None else repr(plan.start_at)),
        ):
            if value is not None:
                stmts.append(("INSERT INTO state VALUES (?, ?)", (key, value)))
        self._tx(stmts)

    def set_start(self, start_at: float) -> None:
        self._tx([("INSERT OR REPLACE INTO state VALUES ('start_at', ?)", (repr(start_at),))])

    def clear_start(self, start_at: float) -> None:
        """Forget the start time, if it is still ``start_at`` (not a later start's)."""
        sql = "DELETE FROM state WHERE key = 'start_at' AND value = ?"
        self._tx([(sql, (repr(start_at),))])

    def plan(self) -> FleetPlan:
        state = dict(self._rows("SELECT key, value FROM state"))
        assignment = {int(s): int(v) for s, v in self._rows("SELECT slot, sysid FROM assignment")}
        start = state.get("start_at")
        return FleetPlan(
            show_id=state.get("show_id"),
            assignment=assignment,
            neighbour_key=state.get("neighbour_key"),
            start_at=float(start) if start is not None else None,
        )
