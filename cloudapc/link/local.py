"""The link between a site and a cloud in one process, for ``compete``'s simulation: every
report is answered at once. The scenario's scripted ``link-loss`` fault cuts it: over those
samples the site gets no move (its watchdog hands the plant to the local PI) and the cloud hears
each report marked as lived without it, so that it scores nothing over them; the real link
(``cloudapc/link/channel.py``) is cut for real instead."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from cloudapc.model import PlantModel
from cloudapc.records import CloudMove, SiteReport
from cloudapc.site.faults import FaultInjector, FaultLike


class InProcessLink:
    """``answer``: the cloud's half (``CloudLoop.sample``); ``faults``: the scenario's, of
    which this link takes ``link-loss``."""

    def __init__(self, answer: Callable[[SiteReport], CloudMove | None], model: PlantModel,
                 faults: Sequence[FaultLike]) -> None:
        self.answer = answer
        self.faults = FaultInjector(model, faults)

    def down(self, k: int) -> bool:
        return self.faults.link_down(k)

    def exchange(self, report: SiteReport) -> CloudMove | None:
        move = self.answer(report)
        return None if report.link_down else move
