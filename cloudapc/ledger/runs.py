"""Writing one run into the ledger (``store.Ledger.begin_run`` opens it): each horizon, with
its scores, the oracle's, its calibrated gains, events and payments, in one transaction as it
ends, and then the run's end. What is kept of a vendor's text is clipped here."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from contextlib import AbstractContextManager
from dataclasses import asdict
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any, Protocol

from cloudapc.ledger.payments import Payment
from cloudapc.ledger.ratings import faults_json

if TYPE_CHECKING:  # the records a run leaves (cloudapc/records.py)
    from cloudapc.records import Event, HorizonRecord, OracleRecord

#: longest vendor-supplied text kept in a row (fault details, reasons), and faults per score
MAX_TEXT = 2000
MAX_FAULTS = 20


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="microseconds")


def clip(text: str) -> str:
    return text if len(text) <= MAX_TEXT else text[:MAX_TEXT] + " [...]"


class Chain(Protocol):
    """The ledger's chained writes (``store.Ledger``): one transaction, rows appended in it."""

    def _write(self) -> AbstractContextManager[None]: ...

    def _append(self, table: str, rows: Sequence[Mapping[str, Any]]) -> list[int]: ...


def _oracle_rows(run: int, h: int, o: OracleRecord) -> list[dict[str, Any]]:
    """The oracle's score of every controller it replayed, and why it did not replay the rest."""
    rows: list[dict[str, Any]] = [{
        "run_id": run, "horizon": h, "vendor": name, "replayed": True,
        "performance_index": s.index, "move_penalty": s.move_penalty,
        "excursion": s.excursion, "total": s.total, "violations": s.violations,
        "faults": faults_json(clip(f) for f in s.faults[:MAX_FAULTS]),
        "eligible": s.eligible, "reason": clip(s.reason)} for name, s in o.scores.items()]
    return rows + [{"run_id": run, "horizon": h, "vendor": name, "replayed": False,
                    "faults": "[]", "reason": clip(why)} for name, why in o.missing.items()]


class RunRecorder:
    """Writes one run: each horizon in its own transaction as it ends, then the run's end."""

    def __init__(self, ledger: Chain, run_id: int) -> None:
        self.ledger = ledger
        self.run_id = run_id
        self.write_ns: list[int] = []  # time spent writing, for the benchmark

    def horizon(self, record: HorizonRecord, events: Sequence[Event],
                payments: Sequence[Payment], ratings: Mapping[str, float | None]) -> None:
        t0 = time.perf_counter_ns()
        run, h = self.run_id, record.index
        led = self.ledger
        o = record.oracle
        with led._write():
            led._append("horizons", [{"run_id": run, "idx": h, "start": record.start,
                                      "end": record.end, "active": record.active,
                                      "winner": record.winner, "recorded_at": now(),
                                      **({} if o is None else {
                                          "oracle_winner": o.winner, "agrees": o.agrees,
                                          "real_index": o.real, "regret": o.regret,
                                          "miss": o.miss})}])
            if o is not None:
                led._append("oracle_scores", _oracle_rows(run, h, o))
            if record.gains:
                led._append("calibration", [
                    {"run_id": run, "horizon": h, "input": name, "gain": g, "std": std}
                    for name, (g, std) in record.gains.items()])
            led._append("scores", [{
                "run_id": run, "horizon": h, "vendor": name,
                "performance_index": s.index, "move_penalty": s.move_penalty,
                "price_term": s.price_term, "excursion": s.excursion, "total": s.total,
                "violations": s.violations,
                "faults": faults_json(clip(f) for f in s.faults[:MAX_FAULTS]),
                "eligible": s.eligible,
                "reason": clip(s.reason), "rating": ratings.get(name),
            } for name, s in record.scores.items()])
            led._append("events", [{
                "run_id": run, "horizon": h, "k": e.k, "t": e.t, "kind": e.kind,
                "controller": e.controller, "while_active": e.active, "verdict": e.verdict,
                "detail": clip(e.detail)} for e in events])
            led._append("payments", [{"run_id": run, "horizon": h, **asdict(p)}
                                     for p in payments])
        self.write_ns.append(time.perf_counter_ns() - t0)

    def end(self, status: str, detail: str = "", sse_total: float | None = None,
            wall_s: float | None = None) -> None:
        t0 = time.perf_counter_ns()
        with self.ledger._write():
            self.ledger._append("run_ends", [{
                "run_id": self.run_id, "ended_at": now(), "status": status,
                "detail": clip(detail), "sse_total": sse_total, "wall_s": wall_s}])
        self.write_ns.append(time.perf_counter_ns() - t0)
