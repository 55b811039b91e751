"""The records a run leaves and the ledger, the runtime and the reports share: events and
evaluation horizons. They sit low in the house (below the ledger and the runtime, above the
selector whose scores they carry), so that the ledger does not import the runtime."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from cloudapc.selector import Judgement, Score

#: what can happen on site or in the cloud at a sample (docs/ledger.md, table ``events``)
EventKind = Literal[
    "handover", "handover-held", "fault", "fallback", "restart", "retired", "clamp",
    "output-bound", "underperformed", "constraints", "site-fault", "fault-cleared", "unscored",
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
