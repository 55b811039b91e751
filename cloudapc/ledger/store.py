"""The ledger file: a plain SQLite database kept with sqlite-utils, append-only and hash-chained.

One ``Ledger`` per process and file. Every write is one ``BEGIN IMMEDIATE`` transaction that
reads the chain's head, appends its rows and commits, so a run killed at any moment leaves every
committed horizon whole, and two runs writing one file at once queue on SQLite's lock (WAL mode
lets readers on meanwhile) and both land whole. ``docs/ledger.md`` describes every table.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sqlite3
import subprocess
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import sqlite_utils

from cloudapc import __version__
from cloudapc.ledger.chain import Verification, canonical, head, row_hash, verify
from cloudapc.ledger.migrations import (
    LATEST,
    MIGRATIONS,
    guard_triggers,
    ledger_tables,
)
from cloudapc.ledger.ratings import (
    COUNTS_SQL,
    FAULTS_SQL,
    INCIDENTS_SQL,
    PAID_SQL,
    History,
    histories,
)
from cloudapc.ledger.runs import RunRecorder
from cloudapc.ledger.runs import clip as _clip
from cloudapc.ledger.runs import now as _now

if TYPE_CHECKING:  # the records a run leaves (cloudapc/records.py)
    from cloudapc.scenarios import Scenario

ENV = "CLOUDAPC_LEDGER"


class LedgerError(Exception):
    """A ledger that cannot be opened or written; the message says which file and what to do."""


def default_path() -> Path:
    """``$CLOUDAPC_LEDGER``, else ``$XDG_DATA_HOME/cloudapc/ledger.db``
    (``~/.local/share/cloudapc/ledger.db``)."""
    if os.environ.get(ENV):
        return Path(os.environ[ENV])
    base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local",
                                                            "share")
    return Path(base) / "cloudapc" / "ledger.db"


def code_version() -> str:
    """The package version, and the git commit when running from a checkout."""
    here = Path(__file__).resolve().parents[2]
    if (here / ".git").exists():
        with contextlib.suppress(OSError, subprocess.SubprocessError):
            out = subprocess.run(["git", "-C", str(here), "rev-parse", "--short=12", "HEAD"],
                                 capture_output=True, text=True, timeout=5, check=True)
            dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain",
                                    "--untracked-files=no"], capture_output=True, text=True,
                                   timeout=5).stdout.strip()
            return f"{__version__}+g{out.stdout.strip()}{'.dirty' if dirty else ''}"
    return __version__


@dataclass(frozen=True)
class VendorEntry:
    """A controller requested for a run: who made it, its signature, price, how it ran."""

    name: str
    signature_status: str  # verified | unsigned | refused | site
    signature_reason: str = ""
    distribution: str | None = None
    version: str | None = None
    vendor: str | None = None
    key_id: str | None = None
    price: float | None = None
    currency: str | None = None
    hosting: str | None = None
    admitted: bool = True
    refused_reason: str | None = None


@dataclass(frozen=True)
class RememberedPass:
    """A vendor version's latest conformance record, a pass: when, and the step-response
    figures it measured (JSON list of ``{output, settling, bandwidth}``; None in a record from
    before ledger schema 3, which the platform measures again)."""

    checked_at: str
    loops: str | None


class Ledger:
    """An open ledger file, created and migrated on first use; ``readonly`` opens an existing
    one for reading only (``ratings``, ``ledger show``, ``ledger verify``) and never writes."""

    def __init__(self, path: Path | str, timeout_s: float = 60.0, readonly: bool = False
                 ) -> None:
        self.path = Path(path)
        self.readonly = readonly
        if self.path.is_dir():
            raise LedgerError(f"ledger {self.path} is a directory; give a file name")
        if readonly and not self.path.is_file():
            raise LedgerError(f"no ledger at {self.path}; run `cloudapc-market compete` first "
                              f"or give --ledger FILE")
        if not self.path.parent.is_dir():
            raise LedgerError(f"ledger {self.path}: the folder {self.path.parent} does not "
                              f"exist")
        self.timeout_s = timeout_s
        self._types: dict[str, dict[str, str]] = {}
        self._seq, self._prev = 0, ""
        try:
            if readonly:
                conn = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True,
                                       timeout=timeout_s, check_same_thread=False)
            else:
                conn = sqlite3.connect(self.path, timeout=timeout_s, check_same_thread=False)
            self.db = sqlite_utils.Database(conn)
        except sqlite3.DatabaseError as exc:
            raise LedgerError(f"ledger {self.path} cannot be opened as SQLite ({exc}); "
                              f"give another file") from None
        try:
            self._check_schema(older_ok=not readonly)  # before anything is written to it
            if not readonly:
                self._enable_wal()
                self._migrate()
        except sqlite3.DatabaseError as exc:
            self.close()
            raise LedgerError(f"ledger {self.path} is not a usable SQLite file ({exc}); give "
                              f"another file") from None
        except BaseException:
            self.close()
            raise

    def _applied(self) -> set[int]:
        """The migrations this file has; LedgerError if it is not a ledger at all."""
        names = set(self.db.table_names())
        if "schema_migrations" in names:
            return {int(r["version"]) for r in
                    self.db.query("SELECT version FROM schema_migrations")}
        if names:
            raise LedgerError(f"{self.path} is an SQLite file but not a cloudapc ledger "
                              f"(tables {sorted(names)[:5]}); give another file")
        return set()

    def _check_schema(self, older_ok: bool) -> None:
        applied = self._applied()
        newest = max(applied, default=0)
        if newest > LATEST:
            raise LedgerError(f"ledger {self.path} has schema version {newest}, newer than "
                              f"this cloudapc knows ({LATEST}); upgrade cloudapc")
        if newest < LATEST and not older_ok:
            raise LedgerError(f"ledger {self.path} has schema version {newest} (this cloudapc "
                              f"writes {LATEST}); the next `compete` on it migrates it")

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> Ledger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writing -------------------------------------------------------------------------------

    @contextlib.contextmanager
    def _write(self) -> Iterator[None]:
        """One transaction holding the write lock, with the chain's head read inside it."""
        if self.readonly:
            raise LedgerError(f"ledger {self.path} is open for reading only")
        conn = self.db.conn
        try:
            conn.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:
            raise LedgerError(f"ledger {self.path}: {exc} (another process held it for "
                              f"{self.timeout_s:g} s); try again") from None
        try:
            present = set(self.db.table_names())
            self._seq, self._prev = head(conn, tuple(t for t in ledger_tables() if t in present))
            yield
            conn.execute("COMMIT")
        except BaseException as exc:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            if isinstance(exc, sqlite3.DatabaseError):
                raise LedgerError(f"ledger {self.path}: cannot write ({exc}); nothing of this "
                                  f"write was kept") from None
            raise

    def _column_types(self, table: str) -> dict[str, str]:
        if table not in self._types:
            self._types[table] = {c.name: c.type.upper() for c in self.db[table].columns}
        return self._types[table]

    def _append(self, table: str, rows: Sequence[Mapping[str, Any]]) -> list[int]:
        """Chain and insert ``rows`` (inside ``_write``); the seq of each."""
        types = self._column_types(table)
        chained, seqs = [], []
        for row in rows:
            unknown = set(row) - set(types)
            if unknown:
                raise LedgerError(f"ledger {self.path}: table {table} has no column(s) "
                                  f"{sorted(unknown)}")
            values = {k: canonical(v, types[k]) for k, v in row.items()}
            self._seq += 1
            values["seq"] = self._seq
            values["prev_hash"] = self._prev
            values["hash"] = self._prev = row_hash(table, values)
            chained.append(values)
            seqs.append(self._seq)
        if chained:
            self.db.table(table).insert_all(chained)
        return seqs

    def _enable_wal(self) -> None:
        """WAL mode; a new file's first switch can meet SQLITE_BUSY from another process doing
        the same, which SQLite does not wait on: retry until the timeout."""
        give_up = time.monotonic() + self.timeout_s
        while True:
            try:
                self.db.enable_wal()
                return
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) and "busy" not in str(exc):
                    raise
                if time.monotonic() > give_up:
                    raise LedgerError(f"ledger {self.path}: {exc} (another process held it for "
                                      f"{self.timeout_s:g} s); try again") from None
                time.sleep(0.05)

    def _migrate(self) -> None:
        with self._write():
            applied = self._applied()
            newest = max(applied, default=0)
            if newest > LATEST:
                raise LedgerError(f"ledger {self.path} has schema version {newest}, newer than "
                                  f"this cloudapc knows ({LATEST}); upgrade cloudapc")
            for m in MIGRATIONS:
                if m.version in applied:
                    continue
                for statement in m.statements:
                    self.db.conn.execute(statement)
                self._types.clear()
                self._append("schema_migrations", [{"version": m.version, "name": m.name,
                                                    "applied_at": _now()}])

    def begin_run(self, scenario: Scenario, vendors: Sequence[VendorEntry],
                  settings: Mapping[str, Any] | None = None) -> RunRecorder:
        """Record a run's start and its vendors; the recorder writes its horizons."""
        text = scenario.model_dump_json()
        version = code_version()  # before the lock: it may ask git
        with self._write():
            run_id = int(self.db.execute("SELECT coalesce(max(id), 0) + 1 FROM runs")
                         .fetchone()[0])
            self._append("runs", [{
                "id": run_id, "started_at": _now(), "scenario": scenario.name,
                "plant": scenario.plant,
                "scenario_sha256": hashlib.sha256(text.encode()).hexdigest(),
                "settings": json.dumps({"scenario": json.loads(text), **(settings or {})}),
                "code_version": version, "horizon_h": scenario.horizon_h,
                "horizons_planned": scenario.n_samples // scenario.horizon_samples,
                "time_unit": scenario.model.time_unit,
            }])
            self._append("vendors", [{"run_id": run_id, **{
                k: (_clip(v) if isinstance(v, str) else v) for k, v in asdict(e).items()}}
                for e in vendors])
        return RunRecorder(self, run_id)

    def record_conformance(self, row: Mapping[str, Any]) -> None:
        """One admission run of the kit's hard checks on one vendor version."""
        with self._write():
            self._append("conformance", [{"checked_at": _now(), **row}])

    def conformance_passed(self, distribution: str, version: str, key_id: str | None,
                           plant: str, kit_version: str, deadline_s: float | None,
                           scaled: bool = False) -> RememberedPass | None:
        """When this vendor version (signed with this key) last passed the hard checks on this
        plant with this kit and tick deadline, in these units (physical or scaled), and what it
        measured, if the latest record of it is a pass."""
        rows = self.rows("SELECT checked_at, passed, loops FROM conformance WHERE "
                         "distribution = ? AND version = ? AND key_id IS ? AND plant = ? AND "
                         "kit_version = ? AND deadline_s IS ? AND coalesce(scaled, 0) = ? "
                         "ORDER BY seq DESC LIMIT 1",
                         [distribution, version, key_id, plant, kit_version,
                          None if deadline_s is None else float(deadline_s), int(scaled)])
        if not rows or not rows[0]["passed"]:
            return None
        return RememberedPass(rows[0]["checked_at"], rows[0]["loops"])

    # -- reading -------------------------------------------------------------------------------

    @contextlib.contextmanager
    def _reading(self) -> Iterator[None]:
        """A damaged file is a one-line error naming it, not a traceback."""
        try:
            yield
        except sqlite3.DatabaseError as exc:
            missing = [t for t in ledger_tables() if t not in self.db.table_names()]
            if missing:
                raise LedgerError(f"ledger {self.path} has lost table(s) {', '.join(missing)}: "
                                  f"it was tampered with; `ledger verify` says more") from None
            raise LedgerError(f"ledger {self.path} cannot be read ({exc}): it is damaged; "
                              f"restore it from a copy (`sqlite3 FILE .recover` may save the "
                              f"rest)") from None

    @contextlib.contextmanager
    def snapshot(self) -> Iterator[None]:
        """Several reads that see one state of the file, whatever other writers commit."""
        conn = self.db.conn
        with self._reading():
            if conn.in_transaction:  # already inside one
                yield
                return
            conn.execute("BEGIN")
            try:
                yield
            finally:
                conn.execute("ROLLBACK")

    def histories(self) -> dict[str, History]:
        """Every vendor's record across the whole ledger (the counts behind its rating)."""
        with self.snapshot():
            return histories({k: list(self.db.query(sql)) for k, sql in (
                ("counts", COUNTS_SQL), ("incidents", INCIDENTS_SQL), ("faults", FAULTS_SQL),
                ("paid", PAID_SQL))})

    def verify(self) -> tuple[Verification, list[str]]:
        """Walk the chain (one consistent snapshot); also list the append-only triggers that
        are missing or altered."""
        with self.snapshot():
            triggers = {r["name"]: r["sql"] for r in
                        self.db.query("SELECT name, sql FROM sqlite_master "
                                      "WHERE type = 'trigger'")}
            missing = [name + ("" if name not in triggers else " (altered)")
                       for name, sql in guard_triggers().items()
                       if " ".join(str(triggers.get(name)).split()) != " ".join(sql.split())]
            present = set(self.db.table_names())
            lost = [t for t in ledger_tables() if t not in present]
            if lost:
                return Verification(rows=0, head="", problem=f"table(s) {', '.join(lost)} "
                                    f"dropped", table=lost[0]), missing
            return verify(self.db.conn, ledger_tables()), missing

    def runs(self) -> list[dict[str, Any]]:
        """Every run, with its end (None while running, or when it was killed)."""
        return self.rows("""
            SELECT r.id, r.started_at, r.scenario, r.plant, r.code_version, r.horizon_h,
                   r.horizons_planned, r.time_unit, e.ended_at, e.status, e.detail,
                   e.sse_total, e.wall_s,
                   (SELECT count(*) FROM horizons h WHERE h.run_id = r.id) AS horizons
            FROM runs r LEFT JOIN run_ends e ON e.run_id = r.id ORDER BY r.id""")

    def latest_run(self) -> int | None:
        got = self.rows("SELECT max(id) AS id FROM runs")[0]["id"]
        return None if got is None else int(got)

    def calibrated_gains(self, scenario: str, plant: str) -> CalibratedGains | None:
        """The gains the latest finished run of ``scenario`` on ``plant`` that calibrated any
        ended its last horizon with (None: no such run in the ledger; a failed or unfinished
        run does not count)."""
        got = self.rows(CALIBRATED_SQL, (scenario, plant))
        if not got:
            return None
        return CalibratedGains(int(got[0]["run_id"]), int(got[0]["horizon"]),
                               {r["input"]: float(r["gain"]) for r in got},
                               {r["input"]: float(r["std"]) for r in got})

    def rows(self, sql: str, params: Sequence[Any] = ()) -> list[dict[str, Any]]:
        with self._reading():
            return list(self.db.query(sql, params))


#: the last horizon's gains of the latest finished run of a scenario and plant that calibrated
CALIBRATED_SQL = """
WITH last AS (
    SELECT c.run_id, max(c.horizon) AS horizon FROM calibration c JOIN runs r ON r.id = c.run_id
    JOIN run_ends e ON e.run_id = r.id AND e.status = 'finished'
    WHERE r.scenario = ? AND r.plant = ?
    GROUP BY c.run_id ORDER BY c.run_id DESC LIMIT 1
)
SELECT c.run_id, c.horizon, c.input, c.gain, c.std FROM calibration c
JOIN last ON last.run_id = c.run_id AND last.horizon = c.horizon ORDER BY c.seq
"""


@dataclass(frozen=True)
class CalibratedGains:
    """What a calibrated run left in the ledger: its id, the horizon the gains are from, and
    each calibrated input's gain and standard deviation."""

    run_id: int
    horizon: int
    gains: dict[str, float]
    std: dict[str, float]

    def as_json(self) -> dict[str, Any]:
        return {"from_run": self.run_id, "horizon": self.horizon, "gains": self.gains,
                "std": self.std}
