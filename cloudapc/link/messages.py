"""What crosses the link between a site and the cloud, one message a sample each way
(docs/deployment.md). Every message names its sample ``k`` and carries a sequence number
``seq`` counting up from 1 on each connection in each direction: a message for another sample,
or one whose number is not above the last one taken (replayed, reordered), is refused.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator

from cloudapc.records import Acted, CloudMove, Event, EventKind, SiteReport

Vector = tuple[float, ...]
Name = Annotated[str, Field(min_length=1, max_length=200)]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def _finite(v: Vector | None) -> Vector | None:
    if v is not None and not all(math.isfinite(x) for x in v):
        raise ValueError("every value must be finite")
    return v


class Hello(_Message):
    """The site's first message on a connection: who it is (its certificate must say the
    same), the scenario it runs, the next sample it will report, the controller it runs
    alone (None: the competition), and its plant's pace (the cloud replays horizons on the
    true plant, docs/oracle.md, only where the plant waits for it)."""

    kind: Literal["hello"] = "hello"
    site: Name
    scenario: Name
    k: int = Field(ge=0)
    alone: Name | None = None
    pace: Literal["stepped", "realtime"] = "stepped"


class Welcome(_Message):
    """The cloud's answer to a hello: the sample it wants reported next (the site sends what it
    kept from there on: the samples the cloud missed while the link was down)."""

    kind: Literal["welcome"] = "welcome"
    k: int = Field(ge=0)


class WireEvent(_Message):
    """One of the site's events (``cloudapc.records.Event``)."""

    k: int = Field(ge=0)
    kind: EventKind
    controller: Name
    detail: str = Field(default="", max_length=2000)
    verdict: str | None = Field(default=None, max_length=40)
    active: bool = False


class WireActed(_Message):
    """What the site did over sample ``k`` (``cloudapc.records.Acted``)."""

    k: int = Field(ge=0)
    controller: Name
    fallback: Literal["site", "vendor"] | None = None
    clamped: bool = False
    faulty: tuple[Name, ...] = ()
    events: tuple[WireEvent, ...] = Field(default=(), max_length=100)
    resumed: bool = False


class Report(_Message):
    """The site's report of sample ``k`` (``cloudapc.records.SiteReport``): the checked
    outputs (the site's stand-in where a sensor is faulty), which signals are faulty, the input
    applied over the last sample, the measured disturbance (None where none is measured),
    whether the site lived the sample with the link down, the truth behind the readings (a
    simulated plant's only), the events of its checks and what it did over the sample
    before."""

    kind: Literal["report"] = "report"
    seq: int = Field(ge=1)
    k: int = Field(ge=0)
    y: Vector
    faulty: tuple[Name, ...] = ()
    u_prev: Vector
    d: Vector | None = None
    link_down: bool = False
    truth_x: Vector | None = None
    truth_y: Vector | None = None
    events: tuple[WireEvent, ...] = Field(default=(), max_length=100)
    acted: WireActed | None = None

    _check = field_validator("y", "u_prev", "d", "truth_x", "truth_y")(_finite)

    @classmethod
    def of(cls, seq: int, r: SiteReport) -> Report:
        """The message of ``r``; ValidationError where the site's own values are not sound."""
        a = r.acted
        return cls(seq=seq, k=r.k, y=r.y, faulty=tuple(sorted(r.faulty)), u_prev=r.u_prev,
                   d=r.d, link_down=r.link_down, truth_x=r.truth_x, truth_y=r.truth_y,
                   events=_wire(r.events),
                   acted=None if a is None else WireActed(
                       k=a.k, controller=a.controller, fallback=a.fallback, clamped=a.clamped,
                       faulty=tuple(sorted(a.faulty)), events=_wire(a.events),
                       resumed=a.resumed))

    def site_report(self, dt: float) -> SiteReport:
        """The record the cloud's loop takes; ``dt``: the plant's sample time."""
        a = self.acted
        return SiteReport(self.k, self.y, frozenset(self.faulty), self.u_prev, self.d,
                          self.link_down, self.truth_x, self.truth_y, _events(self.events, dt),
                          None if a is None else Acted(a.k, a.controller, a.fallback,
                                                       a.clamped, frozenset(a.faulty),
                                                       _events(a.events, dt), a.resumed))


def _wire(events: tuple[Event, ...]) -> tuple[WireEvent, ...]:
    return tuple(WireEvent(k=e.k, kind=e.kind, controller=e.controller, detail=e.detail[:2000],
                           verdict=e.verdict, active=e.active) for e in events)


def _events(events: tuple[WireEvent, ...], dt: float) -> tuple[Event, ...]:
    return tuple(Event(e.k, e.k * dt, e.kind, e.controller, e.detail, e.verdict, e.active)
                 for e in events)


class Move(_Message):
    """The cloud's answer for sample ``k`` (``cloudapc.records.CloudMove``): the controller it
    wants in control, for a vendor its move (None: the site's local PI is to keep or take the
    plant), and why the site should take the plant from it."""

    kind: Literal["move"] = "move"
    seq: int = Field(ge=1)
    k: int = Field(ge=0)
    controller: Name
    u: Vector | None = None
    fallback: str | None = Field(default=None, max_length=2000)

    _check = field_validator("u")(_finite)

    def cloud_move(self) -> CloudMove:
        return CloudMove(self.k, self.controller, self.u, self.fallback)


Message = Annotated[Hello | Welcome | Report | Move, Field(discriminator="kind")]
_ADAPTER: TypeAdapter[Hello | Welcome | Report | Move] = TypeAdapter(Message)


class Refused(ValueError):
    """A message that is not taken; the text is the logged reason."""


def parse(raw: str | bytes) -> Hello | Welcome | Report | Move:
    """One message from its JSON text; :class:`Refused` for anything else (garbage)."""
    try:
        return _ADAPTER.validate_json(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "message"
        raise Refused(f"garbage: {where}: {first['msg']}"[:300]) from None


class Numbering:
    """The sequence numbers of one connection: those sent, and the last one taken."""

    def __init__(self) -> None:
        self.sent = 0
        self.seen = 0

    def next(self) -> int:
        self.sent += 1
        return self.sent

    def accept(self, seq: int) -> None:
        """``seq`` must be above every one taken before (a gap is messages lost or refused);
        Refused otherwise, as a replay (and the count does not move)."""
        if seq <= self.seen:
            raise Refused(f"sequence number {seq}, {self.seen} was taken already (replayed "
                          f"or reordered)")
        self.seen = seq
