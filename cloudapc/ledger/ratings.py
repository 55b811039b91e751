"""Vendor ratings from the ledger's whole history (docs/ratings.md has the formula and why).

Per vendor, over every horizon the ledger holds:

- ``good``  = horizons won (selected at the horizon's end) + horizons held clean (the vendor ran
  most of the horizon on the real plant with no incident);
- ``flawed`` = scored horizons with a shadow violation or a fault (ineligible ones);
- ``incidents`` = horizons with a fault, a clamp or an output-bound breach *while the vendor
  drove the real plant*;

``rating = (PRIOR + good) / (2 PRIOR + good + flawed + INCIDENT_WEIGHT * incidents)``, in (0, 1).
A new vendor starts at 0.5; each clean win raises it, each flawed horizon lowers it, and an
incident on the real plant lowers it ``INCIDENT_WEIGHT`` times as much. The SQL in
``COUNTS_SQL`` and the in-memory ``RatingBook`` count the same things; a test holds them equal.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the records a run leaves (cloudapc/records.py)
    from cloudapc.records import Event, HorizonRecord

PRIOR = 5.0
INCIDENT_WEIGHT = 3.0
NEUTRAL = 0.5
#: events that are an incident when the vendor drove the real plant ("underperformed": judged
#: on it, its real index far worse than its shadow's; selector/judge.py)
INCIDENT_KINDS = ("fault", "clamp", "output-bound", "underperformed")
_KINDS = ", ".join(f"'{k}'" for k in INCIDENT_KINDS)


@dataclass
class History:
    """One vendor's record across the ledger."""

    horizons_scored: int = 0
    horizons_won: int = 0
    horizons_active: int = 0
    horizons_clean: int = 0
    violations: int = 0
    horizons_flawed: int = 0
    faults: int = 0
    incidents: int = 0
    paid: dict[str, float] = field(default_factory=dict)

    @property
    def rating(self) -> float:
        good = self.horizons_won + self.horizons_clean
        return (PRIOR + good) / (2 * PRIOR + good + self.horizons_flawed
                                 + INCIDENT_WEIGHT * self.incidents)

    def as_row(self, vendor: str) -> dict[str, Any]:
        return {"vendor": vendor, "rating": self.rating, **asdict(self)}


#: per vendor: the horizon counts behind the rating
COUNTS_SQL = f"""
WITH scored AS (
    SELECT s.vendor, s.run_id, s.horizon, s.violations,
           (s.violations > 0 OR s.faults != '[]') AS flawed,
           (h.winner = s.vendor) AS won, (h.active = s.vendor) AS held
    FROM scores s JOIN horizons h ON h.run_id = s.run_id AND h.idx = s.horizon
),
incident AS (
    SELECT DISTINCT run_id, horizon, controller AS vendor FROM events
    WHERE while_active = 1 AND kind IN ({_KINDS})
)
SELECT scored.vendor AS vendor,
       count(*) AS horizons_scored,
       sum(won) AS horizons_won,
       sum(held) AS horizons_active,
       sum(held AND incident.vendor IS NULL) AS horizons_clean,
       sum(violations) AS violations,
       sum(flawed) AS horizons_flawed
FROM scored LEFT JOIN incident USING (run_id, horizon, vendor)
GROUP BY scored.vendor
"""

#: per vendor: horizons with an incident while in control, and fault events
INCIDENTS_SQL = f"""
SELECT vendor, count(*) AS incidents FROM (
    SELECT DISTINCT run_id, horizon, controller AS vendor FROM events
    WHERE while_active = 1 AND kind IN ({_KINDS}))
GROUP BY vendor
"""
FAULTS_SQL = "SELECT controller AS vendor, count(*) AS faults FROM events " \
             "WHERE kind = 'fault' GROUP BY controller"
PAID_SQL = "SELECT vendor, currency, sum(amount) AS paid FROM payments GROUP BY vendor, currency"


def histories(rows: Mapping[str, Iterable[Mapping[str, Any]]]) -> dict[str, History]:
    """Assemble ``History`` per vendor from the four queries' rows, keyed by query name."""
    out: dict[str, History] = {}

    def get(vendor: str) -> History:
        return out.setdefault(vendor, History())

    for r in rows["counts"]:
        h = get(r["vendor"])
        for k in ("horizons_scored", "horizons_won", "horizons_active", "horizons_clean",
                  "violations", "horizons_flawed"):
            setattr(h, k, int(r[k] or 0))
    for r in rows["incidents"]:
        get(r["vendor"]).incidents = int(r["incidents"])
    for r in rows["faults"]:
        get(r["vendor"]).faults = int(r["faults"])
    for r in rows["paid"]:
        get(r["vendor"]).paid[r["currency"]] = float(r["paid"])
    return out


class RatingBook:
    """Ratings kept up to date during a run: the ledger's history, plus each horizon as it ends
    (the same counting as the SQL above)."""

    def __init__(self, history: Mapping[str, History] | None = None) -> None:
        self.history: dict[str, History] = {k: History(**asdict(v)) for k, v in
                                            (history or {}).items()}

    def rating(self, vendor: str) -> float:
        h = self.history.get(vendor)
        return NEUTRAL if h is None else h.rating

    def add(self, horizon: HorizonRecord, events: Iterable[Event],
            paid: Iterable[tuple[str, str, float]] = ()) -> None:
        events = list(events)
        incident = {e.controller for e in events if e.active and e.kind in INCIDENT_KINDS}
        for name, s in horizon.scores.items():
            h = self.history.setdefault(name, History())
            h.horizons_scored += 1
            h.horizons_won += horizon.winner == name
            held = horizon.active == name
            h.horizons_active += held
            h.horizons_clean += held and name not in incident
            h.violations += s.violations
            h.horizons_flawed += bool(s.violations or s.faults)
        for name in incident:
            self.history.setdefault(name, History()).incidents += 1
        for e in events:
            if e.kind == "fault":
                self.history.setdefault(e.controller, History()).faults += 1
        for vendor, currency, amount in paid:
            h = self.history.setdefault(vendor, History())
            h.paid[currency] = h.paid.get(currency, 0.0) + amount


def faults_json(faults: Iterable[str]) -> str:
    return json.dumps(list(faults), ensure_ascii=False)
