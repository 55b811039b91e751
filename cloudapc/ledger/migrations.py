"""The ledger's schema, as numbered migrations that are only ever appended to.

A migration is a list of SQL statements applied in one transaction and recorded in
``schema_migrations``. Never edit or reorder a published migration: ledgers in the field were
built by it. Add the next number instead (a new table, or ``ALTER TABLE ... ADD COLUMN``; the
row hash covers only non-null columns, so old rows still verify after a column is added).

Every ledger table carries ``seq`` (one sequence across all tables, 1, 2, 3, ...; the rowid of
every table but ``runs``), ``prev_hash`` (the hash of the row with the previous ``seq``) and
``hash`` (``cloudapc.ledger.chain``), and triggers that refuse ``UPDATE``, ``DELETE`` and an
``INSERT`` onto a row that exists (``INSERT OR REPLACE`` deletes without firing delete triggers
unless ``recursive_triggers`` is on, which plain clients leave off).
"""

from __future__ import annotations

from dataclasses import dataclass

#: the chain columns every ledger table ends with (``runs`` has its own ``id`` as rowid)
CHAIN = "seq INTEGER PRIMARY KEY, prev_hash TEXT NOT NULL, hash TEXT NOT NULL"
CHAIN_WITH_ID = "seq INTEGER NOT NULL UNIQUE, prev_hash TEXT NOT NULL, hash TEXT NOT NULL"

#: the append-only guards of every table, by trigger name suffix
GUARDS = ("no_update", "no_delete", "no_replace")


def append_only(table: str, keys: tuple[str, ...] = ("seq",)) -> list[str]:
    """Triggers that refuse changing, removing or replacing a row of ``table``."""
    taken = " OR ".join(f"{k} = NEW.{k}" for k in keys)
    return [
        f"CREATE TRIGGER {table}_no_update BEFORE UPDATE ON {table} BEGIN "
        f"SELECT RAISE(ABORT, 'the ledger is append-only: {table} rows cannot be changed'); END",
        f"CREATE TRIGGER {table}_no_delete BEFORE DELETE ON {table} BEGIN "
        f"SELECT RAISE(ABORT, 'the ledger is append-only: {table} rows cannot be deleted'); END",
        f"CREATE TRIGGER {table}_no_replace BEFORE INSERT ON {table} "
        f"WHEN EXISTS (SELECT 1 FROM {table} WHERE {taken}) BEGIN "
        f"SELECT RAISE(ABORT, 'the ledger is append-only: {table} rows cannot be replaced'); END",
    ]


@dataclass(frozen=True)
class Migration:
    version: int
    name: str
    tables: tuple[str, ...]  # the ledger tables it creates
    statements: tuple[str, ...]


def _initial() -> Migration:
    tables = {
        "schema_migrations": """
            version INTEGER NOT NULL, name TEXT NOT NULL, applied_at TEXT NOT NULL""",
        "runs": """
            id INTEGER PRIMARY KEY, started_at TEXT NOT NULL, scenario TEXT NOT NULL,
            plant TEXT NOT NULL, scenario_sha256 TEXT NOT NULL, settings TEXT NOT NULL,
            code_version TEXT NOT NULL, horizon_h REAL NOT NULL, horizons_planned INTEGER NOT NULL,
            time_unit TEXT NOT NULL""",
        "run_ends": """
            run_id INTEGER NOT NULL REFERENCES runs(id), ended_at TEXT NOT NULL,
            status TEXT NOT NULL, detail TEXT NOT NULL, sse_total REAL, wall_s REAL""",
        "vendors": """
            run_id INTEGER NOT NULL REFERENCES runs(id), name TEXT NOT NULL,
            distribution TEXT, version TEXT, vendor TEXT, key_id TEXT,
            signature_status TEXT NOT NULL, signature_reason TEXT NOT NULL, price REAL,
            currency TEXT, hosting TEXT, admitted INTEGER NOT NULL, refused_reason TEXT""",
        "horizons": """
            run_id INTEGER NOT NULL REFERENCES runs(id), idx INTEGER NOT NULL,
            start REAL NOT NULL, "end" REAL NOT NULL, active TEXT NOT NULL,
            winner TEXT NOT NULL, recorded_at TEXT NOT NULL""",
        "scores": """
            run_id INTEGER NOT NULL REFERENCES runs(id), horizon INTEGER NOT NULL,
            vendor TEXT NOT NULL, performance_index REAL, move_penalty REAL, price_term REAL,
            total REAL, violations INTEGER NOT NULL, faults TEXT NOT NULL,
            eligible INTEGER NOT NULL, reason TEXT NOT NULL, rating REAL""",
        "events": """
            run_id INTEGER NOT NULL REFERENCES runs(id), horizon INTEGER NOT NULL,
            k INTEGER NOT NULL, t REAL NOT NULL, kind TEXT NOT NULL, controller TEXT NOT NULL,
            while_active INTEGER NOT NULL, verdict TEXT, detail TEXT NOT NULL""",
        "payments": """
            run_id INTEGER NOT NULL REFERENCES runs(id), horizon INTEGER NOT NULL,
            vendor TEXT NOT NULL, hours REAL NOT NULL, price REAL NOT NULL,
            amount REAL NOT NULL, currency TEXT NOT NULL""",
    }
    statements = []
    for name, columns in tables.items():
        chain, keys = (CHAIN_WITH_ID, ("id", "seq")) if name == "runs" else (CHAIN, ("seq",))
        statements.append(f"CREATE TABLE {name} ({columns.strip()}, {chain})")
        statements += append_only(name, keys)
    statements += [
        "CREATE INDEX scores_by_run ON scores(run_id, horizon)",
        "CREATE INDEX scores_by_vendor ON scores(vendor)",
        "CREATE INDEX horizons_by_run ON horizons(run_id, idx)",
        "CREATE INDEX events_by_run ON events(run_id, horizon)",
        "CREATE INDEX payments_by_vendor ON payments(vendor)",
        "CREATE INDEX vendors_by_run ON vendors(run_id)",
        "CREATE INDEX run_ends_by_run ON run_ends(run_id)",
    ]
    return Migration(1, "initial schema", tuple(tables), tuple(statements))


def _conformance() -> Migration:
    """The conformance kit's hard checks, run when a vendor version first competes (issue 6)."""
    return Migration(2, "conformance at admission", ("conformance",), (
        "CREATE TABLE conformance (checked_at TEXT NOT NULL, name TEXT NOT NULL, "
        "distribution TEXT NOT NULL, version TEXT NOT NULL, key_id TEXT, plant TEXT NOT NULL, "
        "kit_version TEXT NOT NULL, deadline_s REAL, passed INTEGER NOT NULL, "
        "failed TEXT NOT NULL, "
        f"counts TEXT NOT NULL, seconds REAL, {CHAIN})",
        *append_only("conformance"),
        "CREATE INDEX conformance_by_version ON conformance(distribution, version, plant)",
    ))


def _stability() -> Migration:
    """The step-response figures measured at admission, kept with the conformance outcome so
    that a remembered pass still has them for the stability guard (issue 7, docs/stability.md),
    and whether the vendor was checked in scaled units (docs/scaling.md). No defaults: rows from
    before read back NULL, as they were hashed (NULL units: physical)."""
    return Migration(3, "closed-loop figures and units at admission", (), (
        "ALTER TABLE conformance ADD COLUMN loops TEXT",
        "ALTER TABLE conformance ADD COLUMN scaled INTEGER",
    ))


def _excursion() -> Migration:
    """Outputs past their hard bounds enter a score by how far and how long (issue 14,
    docs/ratings.md): the excursion term of each score row. Rows from before read back NULL, as
    they were hashed; they counted an excursion among their violations."""
    return Migration(4, "excursion past the output bounds in the score", (), (
        "ALTER TABLE scores ADD COLUMN excursion REAL",
    ))


def _oracle() -> Migration:
    """The oracle's replay of each horizon on the true plant (issue 14, docs/oracle.md): its
    winner, whether the shadows agreed, the platform's real index, its regret and the cost of
    the shadows' choice on each horizon row, and every controller's score there (or why it was
    not replayed). Horizons from before, or of runs without an oracle, read back NULL."""
    return Migration(5, "the oracle's replay of each horizon", ("oracle_scores",), (
        "ALTER TABLE horizons ADD COLUMN oracle_winner TEXT",
        "ALTER TABLE horizons ADD COLUMN agrees INTEGER",
        "ALTER TABLE horizons ADD COLUMN real_index REAL",
        "ALTER TABLE horizons ADD COLUMN regret REAL",
        "ALTER TABLE horizons ADD COLUMN miss REAL",
        "CREATE TABLE oracle_scores (run_id INTEGER NOT NULL REFERENCES runs(id), "
        "horizon INTEGER NOT NULL, vendor TEXT NOT NULL, replayed INTEGER NOT NULL, "
        "performance_index REAL, move_penalty REAL, excursion REAL, total REAL, "
        "violations INTEGER, faults TEXT NOT NULL, eligible INTEGER, reason TEXT NOT NULL, "
        f"{CHAIN})",
        *append_only("oracle_scores"),
        "CREATE INDEX oracle_scores_by_run ON oracle_scores(run_id, horizon)",
    ))


def _calibration() -> Migration:
    """The input gains the selector calibrated from plant data, at each horizon's end, with
    their standard deviations (docs/calibration.md): the record a later run shares with its
    vendors when the site sets ``vendor_model = "calibrated"``."""
    return Migration(6, "the calibrated input gains at each horizon's end", ("calibration",), (
        "CREATE TABLE calibration (run_id INTEGER NOT NULL REFERENCES runs(id), "
        "horizon INTEGER NOT NULL, input TEXT NOT NULL, gain REAL NOT NULL, "
        f"std REAL NOT NULL, {CHAIN})",
        *append_only("calibration"),
        "CREATE INDEX calibration_by_run ON calibration(run_id, horizon)",
    ))


MIGRATIONS: tuple[Migration, ...] = (_initial(), _conformance(), _stability(), _excursion(),
                                     _oracle(), _calibration())


def ledger_tables() -> tuple[str, ...]:
    """Every chained table, in the order the migrations made them."""
    return tuple(t for m in MIGRATIONS for t in m.tables)


def guard_triggers() -> dict[str, str]:
    """Every append-only trigger's name and the SQL that made it."""
    out = {}
    for m in MIGRATIONS:
        for statement in m.statements:
            if statement.startswith("CREATE TRIGGER "):
                out[statement.split()[2]] = statement
    return out


LATEST = MIGRATIONS[-1].version
