"""The hash chain that makes the ledger tamper-evident.

Every row of every ledger table has a place ``seq`` in one sequence across all tables and
carries ``hash = sha256(canonical JSON of [table, the row's non-null columns])``, where the
columns include ``seq`` and ``prev_hash``, the hash of the row before it (``GENESIS`` for the
first). Changing, removing, inserting or reordering any row breaks the chain at that row or the
next; ``verify`` walks it and names the first row that does not match. Only non-null columns are
hashed, so a later migration that adds a column leaves old rows verifiable.
"""

from __future__ import annotations

import hashlib
import heapq
import json
import math
import sqlite3
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

GENESIS = "0" * 64

Value = int | float | str | None


def canonical(value: object, sql_type: str) -> Value:
    """``value`` as SQLite will give it back from a column of ``sql_type``, so that the hash of
    a row written equals the hash of the row read. Non-finite numbers become NULL."""
    if value is None:
        return None
    if sql_type == "INTEGER":
        return int(value)  # type: ignore[call-overload]
    if sql_type == "REAL":
        f = float(value)  # type: ignore[arg-type]
        if not math.isfinite(f):
            return None
        return 0.0 if f == 0.0 else f  # SQLite keeps no sign on zero
    return str(value)


def row_hash(table: str, row: Mapping[str, Value]) -> str:
    """The hash of one row (``row`` holds every column but ``hash``, ``prev_hash`` included)."""
    data = {k: v for k, v in row.items() if v is not None and k != "hash"}
    text = json.dumps([table, data], sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def head(conn: sqlite3.Connection, tables: tuple[str, ...]) -> tuple[int, str]:
    """The last ``seq`` and its hash (``0, GENESIS`` on an empty ledger)."""
    best = (0, GENESIS)
    for t in tables:
        got = conn.execute(f"SELECT seq, hash FROM {t} ORDER BY seq DESC LIMIT 1").fetchone()
        if got is not None and got[0] > best[0]:
            best = (int(got[0]), str(got[1]))
    return best


@dataclass(frozen=True)
class Verification:
    """The outcome of walking the chain: ``problem`` is None when every row matched."""

    rows: int
    head: str
    problem: str | None = None
    table: str | None = None
    seq: int | None = None

    @property
    def ok(self) -> bool:
        return self.problem is None


def _rows(conn: sqlite3.Connection, table: str) -> Iterator[tuple[int, str, dict[str, Value]]]:
    cur = conn.execute(f"SELECT rowid AS _rowid, * FROM {table} ORDER BY seq")
    names = [c[0] for c in cur.description]
    for values in cur:
        row = dict(zip(names, values, strict=True))
        rowid = row.pop("_rowid")
        seq = row["seq"]
        yield (seq if isinstance(seq, int) else -1, table, {**row, "_rowid": rowid})


def _hash_or_none(table: str, row: Mapping[str, Value]) -> str | None:
    """None for contents the ledger never writes (bytes, an infinity put in by hand)."""
    try:
        return row_hash(table, row)
    except (TypeError, ValueError):
        return None


def verify(conn: sqlite3.Connection, tables: tuple[str, ...]) -> Verification:
    """Walk every row in ``seq`` order and check its place, its link and its hash."""
    expected, prev, n = 1, GENESIS, 0
    for seq, table, row in heapq.merge(*(_rows(conn, t) for t in tables),
                                       key=lambda item: item[0]):
        rowid = row.pop("_rowid")
        where = f"{table} row {rowid} (seq {row['seq']})"
        problem = None
        if seq < expected:
            problem = f"{where}: seq out of order or repeated (expected {expected})"
        elif seq > expected:
            problem = f"rows with seq {expected}..{seq - 1} are missing (removed?) before {where}"
        elif row["prev_hash"] != prev:
            problem = f"{where}: does not link to the row before it (prev_hash differs)"
        elif _hash_or_none(table, row) != row["hash"]:
            problem = f"{where}: its contents do not match its hash (changed after writing)"
        if problem is not None:
            return Verification(rows=n, head=prev, problem=problem, table=table, seq=seq)
        prev = str(row["hash"])
        expected += 1
        n += 1
    return Verification(rows=n, head=prev)
