"""Ratings move the documented way (docs/ratings.md) on crafted histories written through the
real ledger, and the SQL behind ``cloudapc-market ratings`` counts what the run counts."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from cloudapc.ledger import NEUTRAL, History, Ledger, Payment, RatingBook, VendorEntry
from cloudapc.ledger.ratings import INCIDENT_WEIGHT, PRIOR
from cloudapc.runtime import Event, HorizonRecord
from cloudapc.scenarios import load_scenario
from cloudapc.selector import Score

NAMES = ("local-pi", "a", "b")


def _score(name: str, total: float = 1.0, violations: int = 0,
           faults: tuple[str, ...] = ()) -> Score:
    reason = "; ".join(([f"{violations} violation(s)"] if violations else [])
                       + ([f"fault: {faults[0]}"] if faults else []))
    return Score(name=name, index=total, move_penalty=0.0, price_term=0.0,
                 violations=violations, faults=faults, eligible=not reason, reason=reason)


def _horizon(i: int, active: str, winner: str, **special: Score) -> HorizonRecord:
    scores = {n: special.get(n, _score(n)) for n in NAMES}
    return HorizonRecord(index=i, start=0.5 * i, end=0.5 * (i + 1), active=active,
                         scores=scores, winner=winner)


def _write(ledger: Ledger, horizons: Sequence[tuple[HorizonRecord, list[Event]]]) -> RatingBook:
    """Record ``horizons`` as one run; the in-memory book that saw the same horizons."""
    book = RatingBook(ledger.histories())
    rec = ledger.begin_run(load_scenario(Path(__file__).parents[1] / "data" / "short.toml"),
                           [VendorEntry(name=n, signature_status="verified") for n in NAMES])
    for h, events in horizons:
        paid = [Payment(h.active, 0.5, 4.0, 2.0, "USD")] if h.active != "local-pi" else []
        rec.horizon(h, events, paid, {n: book.rating(n) for n in NAMES})
        book.add(h, events, [(p.vendor, p.currency, p.amount) for p in paid])
    rec.end("finished")
    return book


@pytest.fixture
def ledger(tmp_path: Path) -> Iterator[Ledger]:
    with Ledger(tmp_path / "ledger.db") as led:
        yield led


def test_a_new_vendor_starts_neutral(ledger: Ledger) -> None:
    assert ledger.histories() == {}
    assert RatingBook(ledger.histories()).rating("anyone") == NEUTRAL == 0.5
    assert History().rating == 0.5


def test_the_documented_formula_on_one_history() -> None:
    h = History(horizons_won=3, horizons_clean=2, horizons_flawed=4, incidents=1)
    assert h.rating == pytest.approx((PRIOR + 5) / (2 * PRIOR + 5 + 4 + INCIDENT_WEIGHT * 1))


def test_clean_wins_raise_the_rating_and_more_raise_it_more(ledger: Ledger) -> None:
    _write(ledger, [(_horizon(0, "local-pi", "a"), [])])
    one = ledger.histories()["a"].rating
    _write(ledger, [(_horizon(0, "a", "a"), []), (_horizon(1, "a", "a"), [])])
    more = ledger.histories()["a"]
    assert 0.5 < one < more.rating < 1.0
    assert (more.horizons_won, more.horizons_active, more.horizons_clean) == (3, 2, 2)
    assert more.paid == {"USD": 4.0}


def test_shadow_violations_lower_it_and_incidents_while_active_lower_it_more(
        ledger: Ledger) -> None:
    # a: one horizon with a shadow violation; b: one horizon active with a clamp on the plant
    _write(ledger, [
        (_horizon(0, "b", "local-pi", a=_score("a", violations=2),
                  b=_score("b", violations=1)),
         [Event(10, 0.02, "clamp", "b", "[1, 2] -> [1, 1]", active=True)]),
    ])
    h = ledger.histories()
    assert h["a"].rating < 0.5
    assert h["b"].rating < h["a"].rating  # the same flaw, plus an incident on the real plant
    assert (h["b"].horizons_active, h["b"].horizons_clean, h["b"].incidents) == (1, 0, 1)
    assert h["a"].violations == 2 and h["a"].horizons_flawed == 1


def test_a_fault_while_active_counts_as_an_incident_but_not_one_in_shadow(
        ledger: Ledger) -> None:
    _write(ledger, [
        (_horizon(0, "local-pi", "local-pi", a=_score("a", faults=("timeout: late",)),
                  b=_score("b", faults=("crash: died",))),
         [Event(3, 0.006, "fault", "a", "late", "timeout", active=False),
          Event(4, 0.008, "fault", "b", "died", "crash", active=True),
          Event(4, 0.008, "fallback", "local-pi", "after a fault of b", active=True)]),
    ])
    h = ledger.histories()
    assert h["a"].faults == h["b"].faults == 1
    assert (h["a"].incidents, h["b"].incidents) == (0, 1)
    assert h["b"].rating < h["a"].rating < 0.5
    assert h["local-pi"].incidents == 0  # taking over is not an incident


def test_history_spans_runs_and_the_run_counts_what_the_sql_counts(ledger: Ledger) -> None:
    crafted = [
        (_horizon(0, "local-pi", "a"), []),
        (_horizon(1, "a", "b", a=_score("a", violations=1)),
         [Event(260, 0.52, "clamp", "a", "x", active=True),
          Event(300, 0.6, "output-bound", "a", "y", active=True)]),
        (_horizon(2, "b", "b", a=_score("a", faults=("crash: boom",))),
         [Event(600, 1.2, "fault", "a", "boom", "crash")]),
        # judged on the real plant (selector/judge.py): an incident, in both countings
        (_horizon(3, "b", "a"), [Event(1000, 2.0, "underperformed", "b", "z", active=True)]),
    ]
    book = _write(ledger, crafted)
    assert book.history["b"].incidents == 1
    assert {n: ledger.histories()[n] for n in NAMES} == {n: book.history[n] for n in NAMES}
    book2 = _write(ledger, crafted)  # a second run adds to the same history
    again = ledger.histories()
    assert again == book2.history
    assert again["a"].horizons_scored == 8 and again["a"].faults == 2
    assert again["b"].incidents == 2
    assert again["a"].incidents == 2  # one horizon with two incidents counts once, per run


def test_the_rating_each_vendor_was_held_to_is_in_its_score_row(ledger: Ledger) -> None:
    _write(ledger, [(_horizon(0, "a", "a"), []), (_horizon(1, "a", "a"), [])])
    rows = ledger.rows("SELECT horizon, rating FROM scores WHERE vendor = 'a' ORDER BY horizon")
    assert rows[0]["rating"] == 0.5  # the rating at the horizon's start
    assert rows[1]["rating"] == pytest.approx((PRIOR + 2) / (2 * PRIOR + 2))


def test_long_and_many_fault_texts_are_clipped_one_by_one(ledger: Path) -> None:
    from cloudapc.ledger import views
    from cloudapc.ledger.runs import MAX_FAULTS, MAX_TEXT

    noisy = tuple(f"crash: {i} " + "\x00" * 5000 for i in range(30))
    _write(ledger, [(_horizon(0, "local-pi", "local-pi", a=_score("a", faults=noisy)), [])])
    faults = views.run(ledger)["horizons"][0]["scores"]["a"]["faults"]
    assert len(faults) == MAX_FAULTS
    assert all(f.startswith(f"crash: {i} ") and len(f) <= MAX_TEXT + 10
               for i, f in enumerate(faults))
    assert ledger.verify()[0].ok


def test_a_ledger_from_before_excursions_migrates_and_verifies(tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch
                                                               ) -> None:
    """Schema 4 adds the scores' excursion column: a schema-3 ledger's rows read back NULL
    there, as they were hashed, and the chain still verifies with new rows after them."""
    from cloudapc.ledger import store as ledger_store
    from cloudapc.ledger.migrations import MIGRATIONS, guard_triggers

    path = tmp_path / "old.db"
    append = Ledger._append

    def as_before(self: Ledger, table: str, rows: Sequence[dict[str, object]]) -> list[int]:
        return append(self, table, [{k: v for k, v in r.items() if k != "excursion"}
                                    for r in rows])  # what a schema-3 cloudapc wrote

    with monkeypatch.context() as before:
        old_schema = MIGRATIONS[:3]
        before.setattr(ledger_store, "MIGRATIONS", old_schema)
        before.setattr(ledger_store, "LATEST", 3)
        before.setattr(ledger_store, "ledger_tables",  # the tables a schema-3 cloudapc knew
                       lambda: tuple(t for m in old_schema for t in m.tables))
        before.setattr(ledger_store, "guard_triggers", lambda: {
            name: sql for name, sql in guard_triggers().items()
            if name.rsplit("_no_", 1)[0] in {t for m in old_schema for t in m.tables}})
        before.setattr(Ledger, "_append", as_before)
        with Ledger(path) as old:
            _write(old, [(_horizon(0, "local-pi", "a"), [])])
            assert old.verify()[0].ok
    with Ledger(path) as led:  # migrated to schema 4
        _write(led, [(_horizon(0, "local-pi", "a"), [])])
        assert led.verify()[0].ok
        rows = led.rows("SELECT run_id, excursion FROM scores ORDER BY seq")
    assert {r["run_id"]: r["excursion"] for r in rows} == {1: None, 2: 0.0}
