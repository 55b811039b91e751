"""The link between a site and a cloud in one process, for ``compete``'s simulation: every
report is answered at once. The scenario's scripted ``link-loss`` fault cuts it: over those
samples the site gets no move (its watchdog hands the plant to the local PI) and the cloud hears
each report marked as lived without it, so that it scores nothing over them; the real link
(``cloudapc/link/channel.py``) is cut for real instead."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from cloudapc.model import PlantModel
from cloudapc.records import CloudMove, SiteReport
from cloudapc.site.faults import FaultInjector, FaultLike


class Cloud(Protocol):
    """The cloud's half of the loop (``cloudapc/runtime/cloud.py``)."""

    def sample(self, report: SiteReport) -> CloudMove | None: ...

    def settle(self) -> None: ...


class InProcessLink:
    """``cloud``: the cloud's half; ``faults``: the scenario's, of which this link takes
    ``link-loss``."""

    def __init__(self, cloud: Cloud, model: PlantModel, faults: Sequence[FaultLike]) -> None:
        self.cloud = cloud
        self.faults = FaultInjector(model, faults)

    def down(self, k: int) -> bool:
        return self.faults.link_down(k)

    def exchange(self, report: SiteReport) -> CloudMove | None:
        move = self.cloud.sample(report)
        self.cloud.settle()  # the move is the site's once this returns
        return None if report.link_down else move
