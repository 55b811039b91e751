"""A plant gateway's clock (docs/faults.md, "Pace"): how the site keeps its plant's time, and
what each sample cost on it. A plant served stepped has no clock: the site steps it. One in real
time keeps its own: the site follows its sample counter, and finds the samples it came to too
late (``behind``). A real plant has neither: the site keeps the time by its own clock, a sample
every ``period_s`` from the first (``t0``). The costs (each read and each write, and the site's
busy time from seeing a sample to its move written) are what the site process reports.
"""

from __future__ import annotations

import time


class PlantClock:
    """The time of a plant kept at ``pace`` (``stepped``, ``realtime`` or ``site``: the site's
    own), ``period_s`` a sample in real time."""

    def __init__(self, pace: str = "stepped", period_s: float = 0.0) -> None:
        self.pace, self.period_s = pace, period_s
        self.k = 0  # the sample the site last saw the plant at (a plant with a counter)
        self.sensed = -1  # the plant's sample the site's last readings were of (-1: none yet)
        self.seen_at = 0.0  # when the site first saw it there, or began it (time.monotonic())
        self.t0: float | None = None  # the site's own clock: when sample 0 began
        #: real time: the samples the site found the plant already past (it fell behind)
        self.behind: list[int] = []
        self.read_ns: list[int] = []  # what each read and each write of the plant took
        self.write_ns: list[int] = []
        self.busy_s: list[float] = []  # real time: from seeing a sample to its move written

    def start(self, pace: str, period_s: float, k: int) -> None:
        """The plant, first read: it runs at ``pace``, and is at sample ``k`` now."""
        self.pace, self.period_s, self.k = pace, period_s, k
        self.seen_at = time.monotonic()

    def saw(self, k: int, started: float) -> None:
        """The plant read at sample ``k``; where it has moved on, the sample began at the latest
        when the read ``started``."""
        if k != self.k:
            self.seen_at = started
        self.k = k

    def sensing(self) -> bool:
        """The site reads the plant at its sample ``k`` now: whether it read this very sample
        of the plant's for its last readings too (it fell behind in between)."""
        repeat, self.sensed = self.k == self.sensed, self.k
        return repeat

    def due(self, k: int) -> float:
        """When the plant's clock reaches sample ``k`` (``time.monotonic()``)."""
        return self.seen_at + (k - self.k) * self.period_s

    def begin(self, k: int) -> None:
        """The site's own clock: sample ``k`` begins ``k`` sample times after the first, waited
        for. A sample the site comes to late begins now and moves the clock on with it (counted
        in ``behind`` where it is a whole sample late)."""
        now = time.monotonic()
        if self.t0 is None:
            self.t0 = now
        due = self.t0 + k * self.period_s
        if now > due:
            if now > due + self.period_s:
                self.behind.append(k)
            self.t0 += now - due
        else:
            time.sleep(due - now)
        self.seen_at = time.monotonic()

    def idle(self, k: int) -> None:
        """The site's own clock, the plant away: asleep until sample ``k`` is due (at once where
        the clock has not started)."""
        if self.t0 is not None:
            time.sleep(max(0.0, self.t0 + k * self.period_s - time.monotonic()))

    def read(self, t0_ns: int) -> None:
        """A read of the plant, begun at ``t0_ns`` (``time.perf_counter_ns()``), is done."""
        self.read_ns.append(time.perf_counter_ns() - t0_ns)

    def wrote(self, t0_ns: int) -> None:
        """A move, its write begun at ``t0_ns``, is written: what the write took, and how long
        the site was busy with this sample."""
        self.write_ns.append(time.perf_counter_ns() - t0_ns)
        self.busy_s.append(time.monotonic() - self.seen_at)

    def keep(self, other: PlantClock) -> None:
        """What ``other`` (a connection now closed) measured, added to this clock's."""
        self.behind += other.behind
        self.read_ns += other.read_ns
        self.write_ns += other.write_ns
        self.busy_s += other.busy_s
