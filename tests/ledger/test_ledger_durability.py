"""The ledger survives what happens to real runs: a ``compete`` killed with SIGKILL half-way, a
writer killed while it is always in the middle of a write, two runs writing one file at once,
and readers (``ledger verify``, ``ratings``, ``ledger show``) while a run writes. Every process
here is real, every file a real SQLite file, every kill a real SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from ledger_support import (
    ADMITTED,
    ROOT,
    argv,
    cli,
    cli_many,
    compete_args,
    env,
    readonly,
    scenario,
)

from cloudapc.ledger import Ledger, views

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")


def _start(args: list[object], log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as out:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(argv(*args), cwd=ROOT, env=env(), stdout=out,
                                stderr=subprocess.STDOUT)


def _horizons(path: Path, run_id: int) -> int:
    """Horizons of ``run_id`` committed so far (0 while the file or its tables do not exist)."""
    try:
        with readonly(path) as conn:
            return int(conn.execute("SELECT count(*) FROM horizons WHERE run_id = ?",
                                    [run_id]).fetchone()[0])
    except sqlite3.Error:
        return 0


def _wait_for_horizons(path: Path, run_id: int, n: int, proc: subprocess.Popen[bytes],
                       log: Path, timeout_s: float = 90.0) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = _horizons(path, run_id)
        if got >= n:
            return got
        if proc.poll() is not None:
            pytest.fail(f"the run ended (status {proc.returncode}) before {n} horizons were "
                        f"committed:\n{log.read_text(errors='replace')[-3000:]}")
        time.sleep(0.02)
    pytest.fail(f"no {n} horizons committed within {timeout_s} s")


def _kill(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=30)


def _assert_whole(led: Ledger, run_id: int) -> dict[str, object]:
    """Every horizon recorded for ``run_id`` is whole: a score per admitted vendor, payments that
    add up to who drove the plant, handovers that match the next horizon's driver, and its rows
    one unbroken block of the chain (one transaction). Returns ``views.run``."""
    view = views.run(led, run_id)
    vendors = {v["name"]: v for v in view["vendors"]}
    admitted = {n for n, v in vendors.items() if v["admitted"]}
    assert admitted == ADMITTED
    horizon_h = view["run"]["horizon_h"]
    horizons = view["horizons"]
    assert [h["index"] for h in horizons] == list(range(len(horizons)))
    for h in horizons:
        where = f"run {run_id} horizon {h['index']}"
        assert set(h["scores"]) == admitted, where
        assert h["active"] in admitted and h["winner"] in admitted, where
        hours = {p["vendor"]: p["hours"] for p in h["payments"]}
        assert "local-pi" not in hours, where  # the site's own controller is not paid
        for p in h["payments"]:
            assert p["amount"] == pytest.approx(vendors[p["vendor"]]["price"] * p["hours"]), where
        hours["local-pi"] = horizon_h - sum(hours.values())
        assert hours["local-pi"] >= -1e-9, where
        assert hours[h["active"]] == pytest.approx(max(hours.values())), where
        assert all(e["controller"] in admitted for e in h["events"]), where
    for h, nxt in zip(horizons, horizons[1:], strict=False):
        handovers = [e["controller"] for e in h["events"] if e["kind"] == "handover"]
        if nxt["active"] != h["active"]:
            assert handovers[-1:] == [nxt["active"]], f"run {run_id} horizon {h['index']}"
        else:
            assert not handovers or handovers[-1] == nxt["active"]
    blocks = led.rows("""
        SELECT idx AS h, seq FROM horizons WHERE run_id = ?
        UNION ALL SELECT horizon, seq FROM scores WHERE run_id = ?
        UNION ALL SELECT horizon, seq FROM events WHERE run_id = ?
        UNION ALL SELECT horizon, seq FROM payments WHERE run_id = ?
        UNION ALL SELECT horizon, seq FROM oracle_scores WHERE run_id = ?""", [run_id] * 5)
    for h in horizons:
        seqs = sorted(b["seq"] for b in blocks if b["h"] == h["index"])
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), \
            f"run {run_id} horizon {h['index']} was not written as one block: {seqs}"
    return view


def _verify_cli(path: Path) -> dict[str, object]:
    proc = cli("ledger", "verify", "--json", "--ledger", path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result = json.loads(proc.stdout)
    assert result["ok"] and not result["missing_triggers"], result
    return result


def test_a_run_killed_with_sigkill_keeps_every_horizon_it_finished(tmp_path: Path) -> None:
    scen = scenario(tmp_path, duration_h=2.5, horizon_h=0.25)  # 10 horizons, some 4 s in all
    path, log = tmp_path / "ledger.db", tmp_path / "killed.log"
    proc = _start(compete_args(path, scen), log)
    try:
        seen = _wait_for_horizons(path, 1, 2, proc, log)
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        _kill(proc)
    assert (tmp_path / "ledger.db-wal").exists()  # killed: nobody checkpointed or cleaned up

    # read before anything writes the file again: a reader alone copes with the killed WAL
    first = _verify_cli(path)
    with Ledger(path, readonly=True) as led:
        view = _assert_whole(led, 1)
        assert view["run"]["status"] == "incomplete"
        assert view["run"]["ended_at"] is None
        assert not led.rows("SELECT * FROM run_ends")
        kept = len(view["horizons"])
        assert seen <= kept < view["run"]["horizons_planned"] == 10

    # the next run on the same file appends after the killed one, and the chain still holds
    proc2 = cli(*compete_args(path, scen))
    assert proc2.returncode == 0, proc2.stdout + proc2.stderr
    after = _verify_cli(path)
    assert after["rows"] > first["rows"]
    with Ledger(path, readonly=True) as led:
        runs = {r["id"]: r for r in led.runs()}
        assert set(runs) == {1, 2}
        assert runs[1]["status"] is None and runs[1]["horizons"] == kept
        assert runs[2]["status"] == "finished" and runs[2]["horizons"] == 10
        again = _assert_whole(led, 2)
        # the scenario is deterministic: what the killed run kept is what a whole run computes
        for h, h2 in zip(view["horizons"], again["horizons"], strict=False):
            assert (h["active"], h["winner"]) == (h2["active"], h2["winner"])
            for name, s in h["scores"].items():
                assert s["total"] == pytest.approx(h2["scores"][name]["total"], rel=1e-12)
            assert h["payments"] == h2["payments"]


#: writes horizons as fast as it can, so a kill lands inside a write transaction most times
WRITER = textwrap.dedent("""
    import sys
    from cloudapc.ledger import Ledger, Payment, VendorEntry
    from cloudapc.runtime import Event, HorizonRecord
    from cloudapc.scenarios import load_scenario
    from cloudapc.selector import Score

    names, n_events = ("local-pi", "a", "b"), int(sys.argv[3])
    led = Ledger(sys.argv[1])
    rec = led.begin_run(load_scenario(sys.argv[2]),
                        [VendorEntry(name=n, signature_status="verified") for n in names])
    print("started", rec.run_id, flush=True)
    for i in range(10**6):
        scores = {n: Score(name=n, index=1.0 + i, move_penalty=0.0, price_term=0.0,
                           violations=0, faults=(), eligible=True, reason="") for n in names}
        h = HorizonRecord(index=i, start=0.5 * i, end=0.5 * (i + 1), active="a", scores=scores,
                          winner="a")
        events = [Event(k, 0.001 * k, "clamp", "a", f"clamp {k} of horizon {i}", active=True)
                  for k in range(n_events)]
        rec.horizon(h, events, [Payment("a", 0.5, 4.0, 2.0, "USD")], dict.fromkeys(names, 0.5))
""")


def test_a_writer_killed_in_the_middle_of_writes_leaves_only_whole_horizons(
        tmp_path: Path) -> None:
    """Three writers, each SIGKILLed at a different moment while it is always writing: every
    horizon that is in the file has all its rows, and the chain verifies after each kill."""
    script, path, n_events = tmp_path / "writer.py", tmp_path / "ledger.db", 300
    script.write_text(WRITER, encoding="utf-8")
    for run_id, wait_for in ((1, 2), (2, 5), (3, 9)):
        log = tmp_path / f"writer-{run_id}.log"
        with log.open("wb") as out:
            proc = subprocess.Popen([sys.executable, str(script), str(path),
                                     str(ROOT / "tests" / "data" / "short.toml"), str(n_events)],
                                    cwd=ROOT, env=env(), stdout=out, stderr=subprocess.STDOUT)
        try:
            _wait_for_horizons(path, run_id, wait_for, proc, log)
            time.sleep(0.003 * run_id)  # somewhere inside the next horizon's write
            os.kill(proc.pid, signal.SIGKILL)
            assert proc.wait(timeout=30) == -signal.SIGKILL
        finally:
            _kill(proc)
        with Ledger(path, readonly=True) as led:
            result, missing = led.verify()
            assert result.ok, result.problem
            assert not missing
            counts = led.rows("""
                SELECT h.idx, (SELECT count(*) FROM scores s WHERE s.run_id = h.run_id
                                   AND s.horizon = h.idx) AS scores,
                              (SELECT count(*) FROM events e WHERE e.run_id = h.run_id
                                   AND e.horizon = h.idx) AS events,
                              (SELECT count(*) FROM payments p WHERE p.run_id = h.run_id
                                   AND p.horizon = h.idx) AS payments
                FROM horizons h WHERE h.run_id = ? ORDER BY h.idx""", [run_id])
            assert len(counts) >= wait_for
            assert [c["idx"] for c in counts] == list(range(len(counts)))
            for c in counts:
                assert (c["scores"], c["events"], c["payments"]) == (3, n_events, 1), c
            # nothing of a torn horizon is left behind either
            torn = led.rows("SELECT count(*) AS n FROM events WHERE run_id = ? AND horizon >= ?",
                            [run_id, len(counts)])[0]["n"]
            assert torn == 0
            assert not led.rows("SELECT 1 FROM run_ends WHERE run_id = ?", [run_id])
    with Ledger(path, readonly=True) as led:
        assert [r["id"] for r in led.runs()] == [1, 2, 3]


def test_two_runs_writing_one_ledger_at_once_both_land_whole(tmp_path: Path) -> None:
    scen = scenario(tmp_path, duration_h=2.0, horizon_h=0.25)  # 8 horizons each
    path = tmp_path / "ledger.db"
    # an existing ledger: two processes creating a *new* file at the same moment can race
    # (see the report); this test is about two runs writing an existing ledger at once
    Ledger(path).close()
    a, b = cli_many([compete_args(path, scen), compete_args(path, scen)])
    for proc in (a, b):
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    ids = sorted(int(p.stdout.split("ledger: run ")[1].split()[0]) for p in (a, b))
    assert ids == [1, 2]
    _verify_cli(path)
    with Ledger(path, readonly=True) as led:
        runs = {r["id"]: r for r in led.runs()}
        assert [(r["status"], r["horizons"]) for r in runs.values()] == [("finished", 8)] * 2
        for run_id in (1, 2):
            _assert_whole(led, run_id)
        # they really wrote at the same time: each run's horizons interleave with the other's
        spans = {r: led.rows("SELECT min(seq) AS lo, max(seq) AS hi FROM horizons "
                             "WHERE run_id = ?", [r])[0] for r in (1, 2)}
        assert spans[1]["lo"] < spans[2]["hi"] and spans[2]["lo"] < spans[1]["hi"], spans
        # and each still ended on its own record
        ends = led.rows("SELECT run_id, status FROM run_ends ORDER BY run_id")
        assert [(e["run_id"], e["status"]) for e in ends] == [(1, "finished"), (2, "finished")]


def test_readers_see_a_whole_ledger_while_a_run_writes(tmp_path: Path) -> None:
    """``ledger verify``, ``ratings`` and ``ledger show`` in their own processes, and a
    read-only ``Ledger`` here, all while a run writes: every read succeeds, verifies and sees
    only whole horizons, and the run is neither blocked nor damaged by them."""
    scen = scenario(tmp_path, duration_h=2.0, horizon_h=0.25)  # 8 horizons
    path, log = tmp_path / "ledger.db", tmp_path / "writer.log"
    Ledger(path).close()
    proc = _start(compete_args(path, scen), log)
    seen: list[int] = []  # horizons a reader saw, in the order it saw them
    try:
        _wait_for_horizons(path, 1, 1, proc, log)
        while proc.poll() is None:
            for _ in range(5):
                with Ledger(path, readonly=True) as led:
                    result, missing = led.verify()
                    assert result.ok and not missing, result.problem
                    seen.append(len(_assert_whole(led, 1)["horizons"]))
                time.sleep(0.05)
            verify, ratings, show = cli_many([
                ("ledger", "verify", "--json", "--ledger", path),
                ("ratings", "--json", "--ledger", path),
                ("ledger", "show", "--json", "--ledger", path)])
            for p in (verify, ratings, show):
                assert p.returncode == 0, p.args[3:] + [p.stdout[-2000:], p.stderr[-3000:]]
            assert json.loads(verify.stdout)["ok"], verify.stdout
            assert {r["vendor"] for r in json.loads(ratings.stdout)} <= ADMITTED
            view = json.loads(show.stdout)
            for h in view["horizons"]:
                assert set(h["scores"]) == ADMITTED, h["index"]
            seen.append(len(view["horizons"]))
        assert proc.wait(timeout=120) == 0, log.read_text(errors="replace")[-3000:]
    finally:
        _kill(proc)
    assert any(0 < n < 8 for n in seen), f"no read happened while the run wrote: {seen}"
    assert seen == sorted(seen), f"a later read saw fewer horizons: {seen}"
    _verify_cli(path)
    with Ledger(path, readonly=True) as led:
        view = _assert_whole(led, 1)
        assert view["run"]["status"] == "finished"
        assert len(view["horizons"]) == 8
