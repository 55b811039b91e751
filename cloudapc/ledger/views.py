"""What the ``ratings`` and ``ledger`` commands show, read from a ledger as plain data (JSON)."""

from __future__ import annotations

import json
from typing import Any

from cloudapc.ledger.store import Ledger, LedgerError


def ratings(ledger: Ledger) -> list[dict[str, Any]]:
    """One object per vendor, best rated first: the rating and the counts behind it."""
    rows = [h.as_row(vendor) for vendor, h in ledger.histories().items()]
    return sorted(rows, key=lambda r: (-r["rating"], r["vendor"]))


def _run_id(ledger: Ledger, run: int | None) -> int:
    if run is None:
        latest = ledger.latest_run()
        if latest is None:
            raise LedgerError(f"ledger {ledger.path} has no runs yet; run `cloudapc-market "
                              f"compete` first")
        return latest
    if not ledger.rows("SELECT 1 FROM runs WHERE id = ?", [run]):
        known = [r["id"] for r in ledger.rows("SELECT id FROM runs ORDER BY id")]
        span = f"{known[0]}..{known[-1]}" if known else "none"
        raise LedgerError(f"ledger {ledger.path} has no run {run} (runs: {span}); see "
                          f"`cloudapc-market ledger runs`")
    return run


def run(ledger: Ledger, run: int | None = None) -> dict[str, Any]:
    """A run (the latest by default): its record, vendors and every horizon with its scores,
    events and payments, the seed's Table 3 as data."""
    with ledger.snapshot():
        return _run(ledger, _run_id(ledger, run))


def _run(ledger: Ledger, run_id: int) -> dict[str, Any]:
    head = next(r for r in ledger.runs() if r["id"] == run_id)
    settings = ledger.rows("SELECT settings FROM runs WHERE id = ?", [run_id])[0]["settings"]
    head["settings"] = json.loads(settings)
    head["status"] = head["status"] or "incomplete"  # no end recorded: killed, or still running
    chain = ("seq", "prev_hash", "hash")

    def clean(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [{k: v for k, v in r.items() if k not in chain and k != "run_id"} for r in rows]

    vendors = clean(ledger.rows("SELECT * FROM vendors WHERE run_id = ? ORDER BY seq",
                                [run_id]))
    for v in vendors:
        v["admitted"] = bool(v["admitted"])
    horizons = []
    for h in clean(ledger.rows("SELECT * FROM horizons WHERE run_id = ? ORDER BY idx",
                               [run_id])):
        scores = {}
        for s in clean(ledger.rows("SELECT * FROM scores WHERE run_id = ? AND horizon = ? "
                                   "ORDER BY seq", [run_id, h["idx"]])):
            name = s.pop("vendor")
            s.pop("horizon")
            s["faults"] = json.loads(s["faults"])
            s["eligible"] = bool(s["eligible"])
            scores[name] = s
        events = clean(ledger.rows("SELECT * FROM events WHERE run_id = ? AND horizon = ? "
                                   "ORDER BY seq", [run_id, h["idx"]]))
        for e in events:
            e.pop("horizon")
            e["while_active"] = bool(e["while_active"])
        payments = clean(ledger.rows("SELECT * FROM payments WHERE run_id = ? AND horizon = ? "
                                     "ORDER BY seq", [run_id, h["idx"]]))
        for p in payments:
            p.pop("horizon")
        horizons.append({"index": h["idx"], "start": h["start"], "end": h["end"],
                         "active": h["active"], "winner": h["winner"],
                         "recorded_at": h["recorded_at"], "scores": scores, "events": events,
                         "payments": payments, "oracle": _oracle(ledger, run_id, h),
                         "calibration": {r["input"]: {"gain": r["gain"], "std": r["std"]}
                                         for r in ledger.rows(
                                             "SELECT input, gain, std FROM calibration WHERE "
                                             "run_id = ? AND horizon = ? ORDER BY seq",
                                             [run_id, h["idx"]])} or None})
    return {"run": head, "vendors": vendors, "horizons": horizons,
            "oracle": _oracle_summary(horizons),
            "vendor_model": head["settings"].get("vendor_model", {"given": "nominal"})}


def _oracle(ledger: Ledger, run_id: int, h: dict[str, Any]) -> dict[str, Any] | None:
    """The oracle's replay of a horizon (docs/oracle.md); None where none ran."""
    if h.get("oracle_winner") is None:
        return None
    scores, missing = {}, {}
    for s in ledger.rows("SELECT * FROM oracle_scores WHERE run_id = ? AND horizon = ? "
                         "ORDER BY seq", [run_id, h["idx"]]):
        if not s["replayed"]:
            missing[s["vendor"]] = s["reason"]
            continue
        scores[s["vendor"]] = {"total": s["total"], "performance_index": s["performance_index"],
                               "excursion": s["excursion"], "violations": s["violations"],
                               "faults": json.loads(s["faults"]),
                               "eligible": bool(s["eligible"]), "reason": s["reason"]}
    agrees = h["agrees"]
    return {"winner": h["oracle_winner"], "agrees": None if agrees is None else bool(agrees),
            "real_index": h["real_index"], "regret": h["regret"], "miss": h["miss"],
            "scores": scores,
            "missing": missing}


def _oracle_summary(horizons: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The run's agreement (share of the horizons the oracle could judge) and regret."""
    replayed = [h["oracle"] for h in horizons if h["oracle"] is not None]
    if not replayed:
        return None
    said = [o["agrees"] for o in replayed if o["agrees"] is not None]
    return {"horizons": len(replayed), "judged": len(said),
            "agreement": sum(said) / len(said) if said else None,
            "regret": sum(o["regret"] for o in replayed if o["regret"] is not None)}


def payments(ledger: Ledger, run: int | None = None) -> dict[str, Any]:
    """Every payment (of one run, or of the whole ledger) and the totals per vendor."""
    with ledger.snapshot():
        return _payments(ledger, run)


def _payments(ledger: Ledger, run: int | None) -> dict[str, Any]:
    where, params = ("WHERE run_id = ?", [_run_id(ledger, run)]) if run is not None else ("", [])
    rows = ledger.rows(f"SELECT run_id, horizon, vendor, hours, price, amount, currency "
                       f"FROM payments {where} ORDER BY seq", params)
    totals = ledger.rows(f"SELECT vendor, currency, sum(hours) AS hours, sum(amount) AS amount, "
                         f"count(*) AS horizons FROM payments {where} "
                         f"GROUP BY vendor, currency ORDER BY vendor, currency", params)
    return {"run": run, "payments": rows, "totals": totals}


def verify(ledger: Ledger) -> dict[str, Any]:
    """The chain walked: ``ok`` only with every row matching and every trigger in place."""
    result, missing = ledger.verify()
    return {"ledger": str(ledger.path), "ok": result.ok and not missing, "rows": result.rows,
            "head": result.head, "problem": result.problem, "table": result.table,
            "seq": result.seq, "missing_triggers": missing}
