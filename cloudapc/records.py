"""The records a run leaves and the ledger, the runtime and the reports share: events and
evaluation horizons. They sit low in the house (below the ledger and the runtime, above the
selector whose scores they carry), so that the ledger does not import the runtime."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:  # the cloud's horizon records name them; the site, which shares the rest,
    from cloudapc.selector import Judgement, Score  # imports nothing of the selector

#: what can happen on site or in the cloud at a sample (docs/ledger.md, table ``events``)
EventKind = Literal[
    "handover", "handover-held", "fault", "fallback", "restart", "retired", "clamp",
    "output-bound", "underperformed", "constraints", "site-fault", "fault-cleared", "unscored",
    "late",
]


@dataclass(frozen=True, slots=True)
class Event:
    """Something that happened at sample ``k``: a handover, fault, fallback, clamp, restart or
    retirement. A fault carries its verdict: timeout, crash, protocol, non-finite or shape.
    ``active``: the controller was driving the real plant when it happened."""

    k: int
    t: float
    kind: EventKind
    controller: str
    detail: str = ""
    verdict: str | None = None
    active: bool = False


@dataclass(frozen=True, slots=True)
class OracleRecord:
    """A horizon replayed on the true plant (``runtime/oracle.py``, docs/oracle.md): every
    controller's score there, the oracle's winner, and the controllers it could not replay
    (``missing``: why). ``agrees``: the shadow's winner is the oracle's, or within the
    selector's switching margin of it (None: a controller the shadows scored is missing).
    ``real``: the platform's real index over the horizon; ``regret`` that less the oracle
    winner's; ``miss`` what the shadows' winner did on the true plant less the oracle winner's,
    the cost of their choice (all without the price term)."""

    scores: dict[str, Score]
    winner: str
    missing: dict[str, str]
    agrees: bool | None
    real: float
    regret: float | None
    miss: float | None = None


@dataclass(frozen=True, slots=True)
class HorizonRecord:
    """One evaluation horizon: the controller that ran most of it, every score, the winner,
    every vendor that drove the real plant judged on it (selector/judge.py), the oracle's
    replay of it (None where no oracle ran), and the input gains as the selector had calibrated
    them at its end (input name: estimate and standard deviation; None: not calibrated)."""

    index: int
    start: float
    end: float
    active: str
    scores: dict[str, Score]
    winner: str
    judged: tuple[Judgement, ...] = ()
    oracle: OracleRecord | None = None
    gains: dict[str, tuple[float, float]] | None = None


Vector = tuple[float, ...]


@dataclass(frozen=True, slots=True)
class Acted:
    """What the site did over sample ``k``: the controller that drove the plant (after any
    fallback), the fallback it made and for whose fault (``"site"``: its own checks or the
    link; ``"vendor"``: the cloud said so), whether the safety layer clamped the move, the
    signals still faulty afterwards, and the events of it (fallback, clamp, actuator faults, an
    output past a hard bound); ``resumed``: the local PI, in control after it (after a fallback in
    it too), started again from the readings in it after the site had held its move."""

    k: int
    controller: str
    fallback: Literal["site", "vendor"] | None
    clamped: bool
    faulty: frozenset[str]
    events: tuple[Event, ...]
    resumed: bool = False


@dataclass(frozen=True, slots=True)
class SiteReport:
    """What the site tells the cloud at sample ``k`` (docs/deployment.md): the checked outputs
    (its stand-in where a sensor is faulty) and which are faulty, the input applied over the
    last sample, the measured disturbance (None where none is measured), whether the link was
    down while the site lived this sample, the truth behind the readings (a simulation's only),
    the events of its checks at ``k`` and what it did over the sample before (None at the
    first)."""

    k: int
    y: Vector
    faulty: frozenset[str]
    u_prev: Vector
    d: Vector | None
    link_down: bool
    truth_x: Vector | None
    truth_y: Vector | None
    events: tuple[Event, ...]
    acted: Acted | None


@dataclass(frozen=True, slots=True)
class CloudMove:
    """The cloud's answer for sample ``k``: the controller it wants in control, that
    controller's move (None: none, or the site's local PI), and why the site should take the
    plant from it (a fault of the vendor, or its judgement on the real plant; None: no
    reason)."""

    k: int
    controller: str
    u: Vector | None
    fallback: str | None = None
