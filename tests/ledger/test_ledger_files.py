"""What ``--ledger FILE`` may point at. A file that is not a ledger (not SQLite, another
application's SQLite, a directory, a missing folder, a ledger newer than this cloudapc, a damaged
ledger, no file at all for a read command) ends every command in one line
``cloudapc-market: error: ...`` with exit status 2 and leaves the file exactly as it was. And a
ledger is a plain SQLite file: sqlite-utils and Datasette open it and read its tables."""

from __future__ import annotations

import asyncio
import json
import sqlite3
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import sqlite_utils
from ledger_support import COMPETE, ROOT, cli, cli_many, compete_args, error_line, snapshot

from cloudapc.ledger import Ledger
from cloudapc.ledger.chain import head, row_hash
from cloudapc.ledger.migrations import LATEST, ledger_tables

TABLES = ledger_tables()
#: read commands that take --ledger
READERS = [("ledger", "verify"), ("ledger", "show"), ("ledger", "runs"), ("ledger", "payments"),
           ("ratings",)]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One real run's ledger, copied by each test that needs a ledger."""
    path = tmp_path_factory.mktemp("files") / "recorded.db"
    proc = cli(*compete_args(path))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert not Path(f"{path}-wal").exists()
    return path


def _refused(path: Path, commands: list[tuple[object, ...]], phrase: str) -> None:
    """Each command on ``path``: one error line naming the file and ``phrase``, exit status 2,
    and ``path`` (and any write-ahead log it has) byte for byte as it was."""
    before = snapshot(path)
    for proc in cli_many([(*c, "--ledger", path) for c in commands]):
        line = error_line(proc)
        assert str(path) in line, line
        assert phrase in line, line
    assert snapshot(path) == before


def test_a_file_that_is_not_sqlite_is_refused_and_untouched(tmp_path: Path) -> None:
    path = tmp_path / "notes.db"
    path.write_text("these are my notes, not a database\n" * 100, encoding="utf-8")
    _refused(path, [COMPETE, ("ledger", "verify"), ("ratings",)],
             "not a usable SQLite file")


def _other_app(path: Path) -> None:
    """An SQLite file made by some other program (rollback journal, its own tables)."""
    with sqlite3.connect(path) as conn:
        conn.execute("CREATE TABLE contacts (id INTEGER PRIMARY KEY, name TEXT, phone TEXT)")
        conn.executemany("INSERT INTO contacts (name, phone) VALUES (?, ?)",
                         [("Ann", "555-0100"), ("Bob", "555-0101")])
    conn.close()


def test_another_programs_sqlite_file_is_refused_by_the_readers_untouched(tmp_path: Path
                                                                         ) -> None:
    path = tmp_path / "contacts.db"
    _other_app(path)
    _refused(path, [("ledger", "verify"), ("ledger", "show"), ("ratings",)],
             "not a cloudapc ledger")


def test_another_programs_sqlite_file_is_refused_by_compete_untouched(tmp_path: Path) -> None:
    path = tmp_path / "contacts.db"
    _other_app(path)
    _refused(path, [COMPETE], "not a cloudapc ledger")


def test_a_directory_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / "ledger.db"
    folder.mkdir()
    (folder / "keep.txt").write_text("mine\n", encoding="utf-8")
    listing = sorted(p.name for p in tmp_path.rglob("*"))
    _refused(folder, [COMPETE, ("ledger", "verify")], "is a directory")
    assert sorted(p.name for p in tmp_path.rglob("*")) == listing


def test_a_missing_folder_is_refused_and_not_made(tmp_path: Path) -> None:
    path = tmp_path / "no" / "such" / "folder" / "ledger.db"
    compete, verify = cli_many([(*COMPETE, "--ledger", path),
                                ("ledger", "verify", "--ledger", path)])
    line = error_line(compete)
    assert f"the folder {path.parent} does not exist" in line, line
    assert f"no ledger at {path}" in error_line(verify)
    assert not (tmp_path / "no").exists()


def _from_the_future(path: Path) -> None:
    """Record a migration newer than this cloudapc knows, chained as a real one would be."""
    with sqlite3.connect(path) as conn:
        seq, prev = head(conn, TABLES)
        row: dict[str, Any] = {"version": LATEST + 1, "name": "from a newer cloudapc",
                               "applied_at": "2100-01-01T00:00:00.000000+00:00",
                               "seq": seq + 1, "prev_hash": prev}
        row["hash"] = row_hash("schema_migrations", row)
        conn.execute("INSERT INTO schema_migrations (version, name, applied_at, seq, prev_hash,"
                     " hash) VALUES (:version, :name, :applied_at, :seq, :prev_hash, :hash)", row)
    conn.close()


def test_a_ledger_newer_than_this_cloudapc_is_refused_untouched(ledger: Path) -> None:
    _from_the_future(ledger)
    with sqlite3.connect(ledger) as conn:  # a ledger as cloudapc leaves it
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    conn.close()
    _refused(ledger, [COMPETE, ("ledger", "verify"), ("ratings",)],
             f"schema version {LATEST + 1}, newer than this cloudapc knows ({LATEST})")


def test_read_commands_on_a_missing_ledger_make_no_file(tmp_path: Path) -> None:
    path = tmp_path / "ledger.db"
    for proc in cli_many([(*c, "--ledger", path) for c in READERS]):
        line = error_line(proc)
        assert f"no ledger at {path}" in line, line
    assert list(tmp_path.iterdir()) == []


def _damage(path: Path, table: str = "scores") -> None:
    """Overwrite the root page of ``table`` with garbage, as a bad disk or a stray write would;
    the file's header and schema stay readable."""
    with sqlite3.connect(path) as conn:
        root = conn.execute("SELECT rootpage FROM sqlite_master WHERE name = ?",
                            [table]).fetchone()[0]
        size = conn.execute("PRAGMA page_size").fetchone()[0]
    conn.close()
    data = bytearray(path.read_bytes())
    data[(root - 1) * size:root * size] = b"\xab" * size
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("command", [("ledger", "verify"), ("ledger", "show"), ("ratings",)],
                         ids=" ".join)
def test_a_damaged_ledger_is_reported_in_one_line_by_the_readers(
        ledger: Path, command: tuple[str, ...]) -> None:
    _damage(ledger)
    _refused(ledger, [command], "malformed")


def test_a_damaged_ledger_is_refused_by_compete_untouched(ledger: Path) -> None:
    _damage(ledger)
    _refused(ledger, [COMPETE], "malformed")


# -- a plain SQLite file -----------------------------------------------------------------------


def test_sqlite_utils_opens_a_ledger_and_lists_its_tables(ledger: Path) -> None:
    before = snapshot(ledger)
    db = sqlite_utils.Database(ledger)
    try:
        assert set(db.table_names()) == set(TABLES)
        counts = {t: db[t].count for t in TABLES}
        assert counts["runs"] == counts["run_ends"] == 1
        assert counts["horizons"] == 2 and counts["scores"] == 8  # 2 horizons x 4 controllers
        assert {"seq", "prev_hash", "hash", "total", "vendor"} <= set(db["scores"].columns_dict)
        assert {t.name for t in db.triggers} == {f"{t}_no_{op}" for t in TABLES
                                                 for op in ("update", "delete", "replace")}
        rows = list(db["scores"].rows_where("horizon = ?", [1], order_by="seq"))
        assert {r["vendor"] for r in rows} == {"local-pi", "inverse", "lmpc", "nmpc"}
    finally:
        db.close()
    # and the sqlite-utils command line, in its own process
    proc = subprocess.run([sys.executable, "-m", "sqlite_utils", "tables", "--counts",
                           str(ledger)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert {t["table"]: t["count"] for t in json.loads(proc.stdout)} == counts
    assert snapshot(ledger) == before  # reading it changed nothing
    with Ledger(ledger, readonly=True) as led:
        result, missing = led.verify()
        assert result.ok and not missing


@pytest.mark.parametrize("how", ["immutable", "mutable"])
def test_datasette_serves_the_scores_table(ledger: Path, how: str) -> None:
    from datasette.app import Datasette

    with sqlite3.connect(ledger) as conn:
        conn.row_factory = sqlite3.Row
        expected = [dict(r) for r in conn.execute("SELECT rowid, * FROM scores ORDER BY rowid")]
    conn.close()
    ds = Datasette(immutables=[str(ledger)]) if how == "immutable" else \
        Datasette(files=[str(ledger)])

    async def get(url: str) -> Any:
        response = await ds.client.get(url)
        assert response.status_code == 200, (url, response.text[:500])
        return response.json()

    async def main() -> tuple[Any, Any, Any]:
        return (await get("/ledger.json"), await get("/ledger/scores.json"),
                await get("/ledger/scores.json?_shape=array&_size=max"))

    database, table, rows = asyncio.run(main())
    assert {t["name"] for t in database["tables"]} == set(TABLES)
    assert table["table"] == "scores"
    assert {"seq", "prev_hash", "hash", "total"} <= set(table["columns"])
    assert len(table["rows"]) == len(expected)
    assert rows == expected
    with Ledger(ledger, readonly=True) as led:
        result, missing = led.verify()
        assert result.ok and not missing
