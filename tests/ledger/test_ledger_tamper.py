"""Append-only and tamper-evident: the triggers refuse ``UPDATE`` and ``DELETE`` with a clear
message from any SQLite client, and every change forced past them (a score's total edited, a row
deleted, a forged row inserted, two rows' places swapped, a hash edited) is caught by
``Ledger.verify()`` and by ``cloudapc-market ledger verify`` (exit status 1), naming the table
and ``seq`` of the first row that does not match; a removed trigger is reported too."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import sqlite3
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
import sqlite_utils
from ledger_support import SHORT, cli, cli_many, compete_args, flat

from cloudapc.ledger import Ledger, Verification
from cloudapc.ledger.migrations import ledger_tables

TABLES = ledger_tables()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One real run's ledger (2 horizons, every table filled: the selector calibrates), copied
    by each test."""
    folder = tmp_path_factory.mktemp("tamper")
    path = folder / "recorded.db"
    calibrating = folder / "short_calibrated.toml"
    calibrating.write_text(SHORT.read_text() + "\n[selector]\ncalibrate = true\n")
    proc = cli(*compete_args(path, calibrating))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert not Path(f"{path}-wal").exists()  # closed cleanly: the file alone is the ledger
    with Ledger(path) as led:  # an in-process run admits without the kit: one admission row
        led.record_conformance({
            "name": "lmpc", "distribution": "cloudapc-vendor-lmpc", "version": "0.1.0",
            "key_id": "253f67946dc5d6e8", "plant": "surge-tank", "kit_version": "1",
            "passed": True, "failed": "[]", "counts": json.dumps({"ran": 12}), "seconds": 20.0})
    with sqlite3.connect(path) as conn:
        for t in TABLES:
            assert conn.execute(f"SELECT count(*) FROM {t}").fetchone()[0] > 0, t
    return path


def _connect(path: Path) -> sqlite3.Connection:
    """A plain client, as an auditor (or an attacker) would use: autocommit, no sqlite-utils."""
    return sqlite3.connect(path, isolation_level=None)


def _dump(path: Path) -> dict[str, list[tuple[object, ...]]]:
    with _connect(path) as conn:
        return {t: conn.execute(f"SELECT rowid, * FROM {t} ORDER BY rowid").fetchall()
                for t in TABLES}


def _verify(path: Path) -> tuple[Verification, list[str]]:
    with Ledger(path, readonly=True) as led:
        return led.verify()


# -- refused ---------------------------------------------------------------------------------


@pytest.mark.parametrize("table", TABLES)
def test_update_and_delete_are_refused_on_every_table(ledger: Path, table: str) -> None:
    before = _dump(ledger)
    conn = _connect(ledger)
    try:
        seq = conn.execute(f"SELECT seq FROM {table} ORDER BY seq LIMIT 1").fetchone()[0]
        with pytest.raises(sqlite3.IntegrityError,
                           match=f"^the ledger is append-only: {table} rows cannot be changed$"):
            conn.execute(f"UPDATE {table} SET prev_hash = 'x' WHERE seq = ?", [seq])
        with pytest.raises(sqlite3.IntegrityError,
                           match=f"^the ledger is append-only: {table} rows cannot be deleted$"):
            conn.execute(f"DELETE FROM {table} WHERE seq = ?", [seq])
        with pytest.raises(sqlite3.IntegrityError, match="cannot be deleted"):
            conn.execute(f"DELETE FROM {table}")
    finally:
        conn.close()
    assert _dump(ledger) == before
    result, missing = _verify(ledger)
    assert result.ok and not missing


def test_an_update_of_a_score_is_refused_through_sqlite_utils_too(ledger: Path) -> None:
    """The library the ledger is kept with, used directly: update, delete, upsert and
    insert-or-replace of a score are all refused, and nothing changes."""
    before = _dump(ledger)
    db = sqlite_utils.Database(ledger)
    try:
        row = next(db.query("SELECT * FROM scores ORDER BY seq LIMIT 1"))  # seq is the rowid
        with pytest.raises(sqlite3.IntegrityError, match="scores rows cannot be changed"):
            db["scores"].update(row["seq"], {"total": 0.0})
        with pytest.raises(sqlite3.IntegrityError, match="scores rows cannot be deleted"):
            db["scores"].delete_where("seq = ?", [row["seq"]])
        forged = dict(row) | {"total": 0.0}
        with pytest.raises(sqlite3.IntegrityError, match="append-only"):
            db["scores"].insert(forged, replace=True)
        with pytest.raises(sqlite3.IntegrityError, match="append-only"):
            db["scores"].upsert(forged, pk="seq")
    finally:
        db.close()
    assert _dump(ledger) == before
    result, missing = _verify(ledger)
    assert result.ok and not missing


def _replace_a_score(conn: sqlite3.Connection) -> int:
    """``INSERT OR REPLACE`` a score row with its own ``seq`` and a changed total."""
    cur = conn.execute("SELECT * FROM scores WHERE total IS NOT NULL ORDER BY seq LIMIT 1")
    cols = [c[0] for c in cur.description]
    row = dict(zip(cols, cur.fetchone(), strict=True))
    row["total"] += 1.0
    conn.execute(f"INSERT OR REPLACE INTO scores ({', '.join(cols)}) "
                 f"VALUES ({', '.join('?' * len(cols))})", [row[c] for c in cols])
    return int(row["seq"])


def test_insert_or_replace_of_a_score_is_refused_by_a_plain_client(ledger: Path) -> None:
    before = _dump(ledger)
    conn = _connect(ledger)
    try:
        with pytest.raises(sqlite3.IntegrityError, match="append-only"):
            _replace_a_score(conn)
    finally:
        conn.close()
    assert _dump(ledger) == before


# -- forced past the triggers, caught by verify ------------------------------------------------


def _seq(conn: sqlite3.Connection, sql: str) -> int:
    return int(conn.execute(sql).fetchone()[0])


def _table_at(conn: sqlite3.Connection, seq: int) -> str:
    hits = [t for t in TABLES if conn.execute(f"SELECT 1 FROM {t} WHERE seq = ?", [seq])
            .fetchone()]
    assert len(hits) == 1, hits
    return hits[0]


def _head(conn: sqlite3.Connection) -> tuple[int, str]:
    return max(conn.execute(f"SELECT seq, hash FROM {t} ORDER BY seq DESC LIMIT 1").fetchone()
               for t in TABLES)


def edit_a_score_total(conn: sqlite3.Connection) -> tuple[str, int, str]:
    conn.execute("DROP TRIGGER scores_no_update")
    seq = _seq(conn, "SELECT seq FROM scores WHERE horizon = 1 AND total IS NOT NULL "
                     "ORDER BY seq LIMIT 1")
    old = conn.execute("SELECT total FROM scores WHERE seq = ?", [seq]).fetchone()[0]
    conn.execute("UPDATE scores SET total = total + 1.0 WHERE seq = ?", [seq])
    assert conn.execute("SELECT total FROM scores WHERE seq = ?", [seq]).fetchone()[0] != old
    return "scores", seq, "do not match its hash"


def delete_a_score(conn: sqlite3.Connection) -> tuple[str, int, str]:
    conn.execute("DROP TRIGGER scores_no_delete")
    seq = _seq(conn, "SELECT seq FROM scores WHERE horizon = 0 ORDER BY seq LIMIT 1")
    conn.execute("DELETE FROM scores WHERE seq = ?", [seq])
    return _table_at(conn, seq + 1), seq + 1, f"seq {seq}..{seq} are missing"


def delete_a_payment_and_its_horizon(conn: sqlite3.Connection) -> tuple[str, int, str]:
    conn.execute("DROP TRIGGER horizons_no_delete")
    conn.execute("DROP TRIGGER payments_no_delete")
    seq = _seq(conn, "SELECT seq FROM horizons WHERE idx = 1")
    conn.execute("DELETE FROM horizons WHERE idx = 1")
    conn.execute("DELETE FROM payments WHERE horizon = 1")
    # the row that follows it (the oracle's first score of the horizon) is found unlinked
    return _table_at(conn, seq + 1), seq + 1, f"seq {seq}..{seq} are missing"


def append_a_forged_payment(conn: sqlite3.Connection) -> tuple[str, int, str]:
    seq, prev = _head(conn)
    conn.execute("INSERT INTO payments (run_id, horizon, vendor, hours, price, amount, currency,"
                 " seq, prev_hash, hash) VALUES (1, 1, 'lmpc', 0.5, 5.0, 1000.0, 'USD', ?, ?, ?)",
                 [seq + 1, prev, hashlib.sha256(b"made up").hexdigest()])
    return "payments", seq + 1, "do not match its hash"


def forge_a_payment_in_the_middle(conn: sqlite3.Connection) -> tuple[str, int, str]:
    """A forged row taking the place of an existing score (``seq`` is unique per table only)."""
    seq = _seq(conn, "SELECT seq FROM scores WHERE horizon = 1 ORDER BY seq LIMIT 1")
    prev = conn.execute("SELECT prev_hash FROM scores WHERE seq = ?", [seq]).fetchone()[0]
    conn.execute("INSERT INTO payments (run_id, horizon, vendor, hours, price, amount, currency,"
                 " seq, prev_hash, hash) VALUES (1, 1, 'lmpc', 0.5, 5.0, 1000.0, 'USD', ?, ?, ?)",
                 [seq, prev, "f" * 64])
    return "payments", seq, "out of order or repeated"


def swap_seq_across_tables(conn: sqlite3.Connection) -> tuple[str, int, str]:
    """The horizon row and the row after it (the oracle's first score) change places."""
    conn.execute("DROP TRIGGER horizons_no_update")
    conn.execute("DROP TRIGGER oracle_scores_no_update")
    seq = _seq(conn, "SELECT seq FROM horizons WHERE idx = 1")
    assert _table_at(conn, seq + 1) == "oracle_scores"
    conn.execute("UPDATE horizons SET seq = ? WHERE seq = ?", [seq + 1, seq])
    conn.execute("UPDATE oracle_scores SET seq = ? WHERE seq = ?", [seq, seq + 1])
    return "oracle_scores", seq, "does not link"


def swap_seq_of_two_scores(conn: sqlite3.Connection) -> tuple[str, int, str]:
    conn.execute("DROP TRIGGER scores_no_update")
    seq = _seq(conn, "SELECT seq FROM scores WHERE horizon = 0 ORDER BY seq LIMIT 1")
    assert _table_at(conn, seq + 1) == "scores"
    conn.execute("UPDATE scores SET seq = -1 WHERE seq = ?", [seq])
    conn.execute("UPDATE scores SET seq = ? WHERE seq = ?", [seq, seq + 1])
    conn.execute("UPDATE scores SET seq = ? WHERE seq = -1", [seq + 1])
    return "scores", seq, "does not link"


def edit_a_hash(conn: sqlite3.Connection) -> tuple[str, int, str]:
    conn.execute("DROP TRIGGER runs_no_update")
    seq = _seq(conn, "SELECT seq FROM runs WHERE id = 1")
    conn.execute("UPDATE runs SET hash = ? WHERE seq = ?", ["0" * 63 + "1", seq])
    return "runs", seq, "do not match its hash"


def edit_a_prev_hash(conn: sqlite3.Connection) -> tuple[str, int, str]:
    conn.execute("DROP TRIGGER events_no_update")
    seq = _seq(conn, "SELECT min(seq) FROM events")
    conn.execute("UPDATE events SET prev_hash = ? WHERE seq = ?", ["a" * 64, seq])
    return "events", seq, "does not link"


def replace_a_score(conn: sqlite3.Connection) -> tuple[str, int, str]:
    conn.execute("DROP TRIGGER scores_no_replace")
    return "scores", _replace_a_score(conn), "do not match its hash"


TAMPERS: list[Callable[[sqlite3.Connection], tuple[str, int, str]]] = [
    edit_a_score_total, delete_a_score, delete_a_payment_and_its_horizon,
    append_a_forged_payment, forge_a_payment_in_the_middle, swap_seq_across_tables,
    swap_seq_of_two_scores, edit_a_hash, edit_a_prev_hash, replace_a_score]


@dataclass(frozen=True)
class Tampered:
    """What ``verify`` must say about a tampered ledger."""

    path: Path
    table: str  # of the first row that does not match
    seq: int  # and its place
    why: str  # a phrase of its problem
    rows: int  # rows verified before it
    dropped: list[str]  # the append-only triggers removed on the way


def _tamper(path: Path, tamper: Callable[[sqlite3.Connection], tuple[str, int, str]]
            ) -> Tampered:
    result, missing = _verify(path)
    assert result.ok and not missing
    conn = _connect(path)
    try:
        table, seq, why = tamper(conn)
        triggers = {r[0] for r in conn.execute("SELECT name FROM sqlite_master "
                                               "WHERE type = 'trigger'")}
    finally:
        conn.close()
    dropped = sorted(f"{t}_no_{op}" for t in TABLES for op in ("update", "delete", "replace")
                     if f"{t}_no_{op}" not in triggers)
    # every row before the first bad one verifies: a gap of one row, or a repeat of a good one
    rows = seq - 2 if "missing" in why else seq if "repeated" in why else seq - 1
    return Tampered(path, table, seq, why, rows, dropped)


@pytest.mark.parametrize("tamper", TAMPERS, ids=lambda f: f.__name__)
def test_tampering_forced_past_the_triggers_is_caught_at_its_first_row(
        ledger: Path, tamper: Callable[[sqlite3.Connection], tuple[str, int, str]]) -> None:
    t = _tamper(ledger, tamper)
    result, missing = _verify(ledger)
    assert not result.ok
    assert (result.table, result.seq) == (t.table, t.seq), result.problem
    assert t.why in (result.problem or ""), result.problem
    assert f"{t.table} row " in (result.problem or "") and f"(seq {t.seq})" in result.problem
    assert result.rows == t.rows
    assert sorted(missing) == t.dropped


#: the tamperings read through the command line too (each is a second of CPU; the rest take
#: the same path through ``views.verify``): text for each, ``--json`` for the first two
ON_CLI = (edit_a_score_total, delete_a_score, append_a_forged_payment, swap_seq_across_tables,
          edit_a_hash)
AS_JSON = ("edit_a_score_total", "delete_a_score")


def test_ledger_verify_names_the_first_bad_row_of_every_tampering(
        recorded: Path, tmp_path: Path) -> None:
    """``cloudapc-market ledger verify`` on a copy tampered each way (a score's total edited, a
    row deleted, a forged row appended, two rows' seq swapped, a hash edited): exit status 1,
    TAMPERED, the table and seq of the first bad row, and the triggers that were removed."""
    cases = {}
    for tamper in ON_CLI:
        path = tmp_path / f"{tamper.__name__}.db"
        shutil.copyfile(recorded, path)
        cases[tamper.__name__] = _tamper(path, tamper)
    commands = [("ledger", "verify", "--ledger", t.path) for t in cases.values()]
    commands += [("ledger", "verify", "--json", "--ledger", cases[n].path) for n in AS_JSON]
    procs = cli_many(commands)
    for (name, t), proc in zip(cases.items(), procs, strict=False):
        assert proc.returncode == 1, (name, proc.stdout, proc.stderr)
        out = flat(proc.stdout)
        assert "TAMPERED" in out, (name, out)
        assert re.search(rf"first row that does not match: .*\b{t.table} row \d+ "
                         rf"\(seq {t.seq}\)", out), (name, out)
        assert t.why in out, (name, out)
        assert f"({t.rows} rows before it verified)" in out, (name, out)
        if t.dropped:
            assert f"triggers missing or altered: {', '.join(t.dropped)}" in out, (name, out)
        else:
            assert "append-only guard removed" not in out, (name, out)
    for name, proc in zip(AS_JSON, procs[len(cases):], strict=True):
        t = cases[name]
        assert proc.returncode == 1, (name, proc.stdout, proc.stderr)
        v = json.loads(proc.stdout)
        assert (v["ok"], v["table"], v["seq"], v["rows"]) == (False, t.table, t.seq, t.rows)
        assert t.why in v["problem"]
        assert sorted(v["missing_triggers"]) == t.dropped


def test_a_dropped_trigger_is_reported_even_with_every_row_intact(ledger: Path) -> None:
    before = _dump(ledger)
    conn = _connect(ledger)
    try:
        conn.execute("DROP TRIGGER events_no_delete")
        conn.execute("DROP TRIGGER scores_no_update")
    finally:
        conn.close()
    assert _dump(ledger) == before
    result, missing = _verify(ledger)
    assert result.ok  # the chain itself holds
    assert sorted(missing) == ["events_no_delete", "scores_no_update"]

    text, as_json = cli_many([("ledger", "verify", "--ledger", ledger),
                              ("ledger", "verify", "--json", "--ledger", ledger)])
    assert text.returncode == 1, text.stdout + text.stderr
    out = flat(text.stdout)
    assert "append-only guard removed" in out and "TAMPERED" not in out
    assert "events_no_delete" in out and "scores_no_update" in out
    assert as_json.returncode == 1
    v = json.loads(as_json.stdout)
    assert v["ok"] is False and v["problem"] is None
    assert sorted(v["missing_triggers"]) == ["events_no_delete", "scores_no_update"]


def test_removing_the_newest_rows_leaves_a_chain_whose_head_has_moved(ledger: Path) -> None:
    """The limit of a chain with no outside anchor: cutting rows off its end (here the newest
    row, trigger put back afterwards) leaves a chain that verifies. What gives it away is
    the head ``verify`` prints: an auditor who noted it before sees it change."""
    good, missing = _verify(ledger)
    assert good.ok and not missing
    conn = _connect(ledger)
    try:
        seq, head = _head(conn)
        table = _table_at(conn, seq)
        sql = conn.execute(f"SELECT sql FROM sqlite_master WHERE name = '{table}_no_delete'"
                           ).fetchone()[0]
        conn.execute(f"DROP TRIGGER {table}_no_delete")
        conn.execute(f"DELETE FROM {table} WHERE seq = ?", [seq])
        conn.execute(sql)
    finally:
        conn.close()
    assert good.head == head
    after = cli("ledger", "verify", "--json", "--ledger", ledger)
    assert after.returncode == 0, after.stdout
    v = json.loads(after.stdout)
    assert v["ok"] and not v["missing_triggers"] and v["rows"] == good.rows - 1
    assert v["head"] != good.head


def test_a_trigger_replaced_by_one_that_does_nothing_is_reported_altered(ledger: Path) -> None:
    conn = _connect(ledger)
    try:
        conn.execute("DROP TRIGGER scores_no_update")
        conn.execute("CREATE TRIGGER scores_no_update BEFORE UPDATE ON scores BEGIN SELECT 1; END")
    finally:
        conn.close()
    result, missing = _verify(ledger)
    assert result.ok and missing == ["scores_no_update (altered)"]


@pytest.mark.parametrize("value", [b"\x00\xff", 9e999], ids=["bytes", "infinity"])
def test_contents_the_ledger_never_writes_are_named_not_crashed_on(ledger: Path,
                                                                   value: object) -> None:
    conn = _connect(ledger)
    try:
        conn.execute("DROP TRIGGER events_no_update")
        seq = _seq(conn, "SELECT min(seq) FROM events")
        conn.execute("UPDATE events SET detail = ? WHERE seq = ?", [value, seq])
    finally:
        conn.close()
    result, missing = _verify(ledger)
    assert not result.ok and result.seq == seq and "do not match its hash" in result.problem
    proc = cli("ledger", "verify", "--ledger", ledger)
    assert proc.returncode == 1 and "TAMPERED" in proc.stdout and "Traceback" not in proc.stderr


def test_a_dropped_table_is_tampering_not_damage(ledger: Path) -> None:
    conn = _connect(ledger)
    try:
        conn.execute("DROP TABLE payments")
    finally:
        conn.close()
    result, missing = _verify(ledger)
    assert not result.ok and "payments" in (result.problem or "") and result.table == "payments"
    assert {"payments_no_update", "payments_no_delete", "payments_no_replace"} <= set(missing)
    proc = cli("ledger", "verify", "--ledger", ledger)
    assert proc.returncode == 1 and "TAMPERED" in flat(proc.stdout), proc.stdout + proc.stderr
    ratings = cli("ratings", "--ledger", ledger)
    assert ratings.returncode == 2 and "lost table(s) payments" in ratings.stderr
