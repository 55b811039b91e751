"""Whether the site keeps its plant's clock (docs/faults.md, "Pace"). A plant in real time moves
on every period whatever the site does; a site that falls behind writes its moves late, or not
in the sample they were for.

Each sample the site began late (the plant's gateway counts them: ``behind``) is an event. Past
``site.late_share`` of a horizon's samples late within the last horizon's worth of samples, the
pace alarm stands: the vendor in control loses the plant to the local PI (no vendor is judged on
moves the plant did not get in time, and the site's own loop is the cheapest one to keep), and
the cloud hands the plant over to no vendor while it stands. It clears once a whole horizon's
worth of samples has passed with none late. A simulated plant in stepped time has no clock:
nothing is ever late.
"""

from __future__ import annotations

from collections import deque
from typing import Any

#: the pseudo-signal a standing pace alarm adds to the site's faulty signals
PACE = "pace"


class PaceWatch:
    """The pace of a site on ``plant`` (a gateway; ``behind``: the samples it found the site
    late for, where it has a clock) over windows of ``window`` samples, alarmed past
    ``share`` of them late."""

    def __init__(self, plant: Any, window: int, share: float) -> None:
        self.plant = plant
        self.window, self.share = window, share
        self.recent: deque[int] = deque()  # the late samples within the last window
        self.seen = 0  # of the gateway's late samples, those already counted
        self.late: list[int] = []
        self.alarm = False
        self.alarms = 0  # how many times it was raised

    def _behind(self) -> list[int]:
        behind = getattr(self.plant, "behind", None)  # a simulated plant keeps no clock
        return behind if isinstance(behind, list) else []

    def sample(self, k: int) -> tuple[list[int], bool | None]:
        """At sample ``k`` (after it began): the samples found late since the last call, and
        whether the alarm was raised (True) or cleared (False) now (None: neither)."""
        behind = self._behind()
        new = behind[self.seen:]
        self.seen = len(behind)
        self.late.extend(new)
        self.recent.extend(new)
        while self.recent and self.recent[0] <= k - self.window:
            self.recent.popleft()
        if not self.alarm and len(self.recent) > self.share * self.window:
            self.alarm = True
            self.alarms += 1
            return new, True
        if self.alarm and not self.recent:
            self.alarm = False
            return new, False
        return new, None

    def text(self) -> str:
        return (f"{len(self.recent)} of the last {self.window} samples began late, past "
                f"{self.share:.0%} of a horizon")
