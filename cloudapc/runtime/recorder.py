"""What a competition leaves behind as it runs: every event (the site's and the cloud's), each
closed horizon, the vendors' ratings, and the ledger's record of each horizon, written in one
transaction once the move the horizon's last report asked for has gone out (:meth:`settle`).

The competition's parts (``pool.py``, ``arbiter.py``) say what happened through the
:class:`EventLog` they are handed; only the :class:`Recorder` writes to the ledger.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from cloudapc.ledger import Payment, RatingBook, RunRecorder
from cloudapc.records import Event, EventKind, HorizonRecord


class EventLog:
    """Every event of a run, in order, with the sample time ``dt`` they are stamped by."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.events: list[Event] = []
        self.recorded = 0  # events already handed to the ledger

    def add(self, k: int, kind: EventKind, controller: str, detail: str = "",
            verdict: str | None = None, active: bool = False) -> None:
        self.events.append(Event(k, k * self.dt, kind, controller, detail, verdict, active))

    def extend(self, events: Iterable[Event]) -> None:
        """Events the site reported: as it stamped them."""
        self.events.extend(events)

    def unrecorded(self) -> list[Event]:
        """The events since the last call."""
        new = self.events[self.recorded:]
        self.recorded = len(self.events)
        return new


class Recorder:
    """A run's horizons, its ratings as they move, and the ledger (None: a run not recorded)."""

    def __init__(self, log: EventLog, ledger: RunRecorder | None,
                 ratings: RatingBook | None) -> None:
        self.log = log
        self.ledger = ledger
        self.ratings = ratings if ratings is not None else RatingBook()
        self.horizons: list[HorizonRecord] = []
        self.unwritten: list[tuple[HorizonRecord, list[Event], list[Any],
                                   dict[str, float | None]]] = []

    def rating(self, name: str) -> float:
        return self.ratings.rating(name)

    def horizon(self, record: HorizonRecord, paid: list[Payment],
                used: dict[str, float | None]) -> None:
        """A closed horizon: its record with the events since the last one, what it paid and the
        rating each vendor was held to; the ratings move at once, the ledger at :meth:`settle`."""
        self.horizons.append(record)
        new_events = self.log.unrecorded()
        if self.ledger is not None:  # the whole horizon in one transaction, once the move
            self.unwritten.append((record, new_events, paid, used))  # is out (settle)
        self.ratings.add(record, new_events, [(p.vendor, p.currency, p.amount) for p in paid])

    def settle(self) -> None:
        """Write what the last report closed into the ledger, after the move for it has gone
        to the site: a horizon's one transaction takes longer than a sample's deadline
        allows in real time."""
        while self.unwritten and self.ledger is not None:
            self.ledger.horizon(*self.unwritten.pop(0))
