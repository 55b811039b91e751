"""The site's end of the real link (``SiteLoop``'s ``CloudLink``, docs/deployment.md): the
connection of ``channel.py`` kept up, its reports kept until the cloud answers them.

The site never waits for the link. The first connection is made before the run starts (a run
begins with the cloud); after a loss the site dials again in the background, once every
``redial_s``, while its local PI keeps the plant. A dial takes at most its link's
``open_timeout_s``, the cloud's welcome included; one that is still under way past that (hung
where no timeout reaches) is given up, whatever it gets closed unused, and the next one starts.
Every report is kept until a move for it (or a later sample) arrives: when the link is back,
the cloud says where it stopped and the site sends what it missed first (a cloud that restarted
has lost its run and wants none of them).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable

from cloudapc.link.channel import LinkDown, SiteLink
from cloudapc.records import CloudMove, SiteReport

log = logging.getLogger("cloudapc.link")


class CloudDialer:
    """The background dials of ``link``: one at a time, one started every ``redial_s`` at most;
    one still under way past the link's ``open_timeout_s`` and ``redial_s`` (hung where no
    timeout reaches) is given up, and what it gets is not used. ``failed``: told why a dial
    failed."""

    def __init__(self, link: SiteLink, redial_s: float, failed: Callable[[str], None]) -> None:
        self.link, self.redial_s, self.failed = link, redial_s, failed
        self.thread: threading.Thread | None = None
        #: a dial got through: its generation, and the sample the cloud wants
        self.welcomed: tuple[int, int] | None = None
        self.generation = 0  # bumped when a dial is given up: an older one's result is not used
        self.last = -float("inf")  # when the last dial started

    def welcome(self) -> int | None:
        """The sample the cloud wants from, where a dial got through since the last call (None:
        none did, or the one that did was given up: its connection is closed by its link)."""
        got, self.welcomed = self.welcomed, None
        if got is None or got[0] != self.generation:
            return None
        return got[1]

    def give_up(self) -> None:
        """The dial under way is given up: whatever it gets is not used."""
        self.generation += 1
        self.link.give_up()

    def redial(self, k: int) -> None:
        """The link down at sample ``k``: a dial hung past its time given up, and a new one
        started unless one is under way or began less than ``redial_s`` ago."""
        now = time.monotonic()
        dialling = self.thread is not None and self.thread.is_alive()
        if dialling and now - self.last > self.link.open_timeout_s + self.redial_s:
            self.give_up()  # hung past its own timeouts: the next dial starts now
            dialling = False
            log.warning("site: a dial to the cloud still under way after %.3g s given up; "
                        "dialling again", now - self.last)
        if not dialling and now - self.last >= self.redial_s:
            self.last = now
            self.thread = threading.Thread(target=self._dial, args=(k, self.generation),
                                           daemon=True, name="cloudapc-site-dial")
            self.thread.start()

    def _dial(self, k: int, generation: int) -> None:
        try:
            self.welcomed = (generation, self.link.dial(k))
        except LinkDown as exc:  # a dial given up ends here too, its connection closed
            self.failed(str(exc))

    def end(self, timeout_s: float) -> None:
        """The dial under way, if any, waited for up to ``timeout_s``; given up if it hangs
        (the caller dials from then on)."""
        if self.thread is not None:
            self.thread.join(timeout=max(0.0, timeout_s))
            if self.thread.is_alive():
                self.give_up()


class RemoteLink:
    """``link``, with a watchdog ``deadline_s`` for each sample's move. ``last_k``: the run's
    last report (after its last sample), whose answer is the cloud's word that the run is over:
    waited for up to ``end_wait_s``, for no sample is lived meanwhile."""

    def __init__(self, link: SiteLink, deadline_s: float, redial_s: float = 1.0,
                 last_k: int | None = None, end_wait_s: float = 30.0) -> None:
        self.link, self.deadline_s, self.redial_s = link, deadline_s, redial_s
        self.last_k, self.end_wait_s = last_k, end_wait_s
        self.up = False
        self.kept: list[SiteReport] = []  # not yet answered by the cloud
        self.sent = 0  # how many of them went out on this connection
        self.dials = CloudDialer(link, redial_s, self._failed)
        self.why = ""  # why the link is down, the last time it was
        self.losses = 0
        self.round_ns: list[int] = []  # each sample's report-to-move round trip

    def _failed(self, why: str) -> None:
        self.why = why

    def connect(self, k: int, timeout_s: float) -> None:
        """The first connection, at sample ``k``: dialled until it is up or ``timeout_s`` has
        passed (LinkDown, with the last reason)."""
        end = time.monotonic() + timeout_s
        while True:
            try:
                self.link.dial(k)
                self.up, self.sent = True, 0
                return
            except LinkDown as exc:
                if time.monotonic() + self.redial_s > end:
                    raise
                log.info("site: %s; dialling again", exc)
                time.sleep(self.redial_s)

    def _adopt(self, k: int) -> None:
        """A background dial that got through, taken up: from the sample the cloud wants."""
        want = self.dials.welcome()
        if want is None:
            return
        self.kept = [r for r in self.kept if r.k >= want]
        self.up, self.sent = True, 0
        log.warning("site: the link to the cloud is back at sample %d (the cloud wants "
                    "sample %d on)", k, want)

    def down(self, k: int) -> bool:
        self._adopt(k)
        if self.up:
            return False
        self.dials.redial(k)
        return True

    def exchange(self, report: SiteReport) -> CloudMove | None:
        self.kept.append(report)
        if not self.up or report.link_down:
            return None
        try:
            while self.sent < len(self.kept) - 1:  # what the cloud missed, first
                self.link.send(self.kept[self.sent])
                self.sent += 1
            self.sent += 1
            t0 = time.perf_counter_ns()
            deadline = self.deadline_s if report.k != self.last_k else max(self.deadline_s,
                                                                            self.end_wait_s)
            move = self.link.exchange(report, deadline)
            if move is not None:
                self.round_ns.append(time.perf_counter_ns() - t0)
        except LinkDown as exc:
            self.lost(str(exc))
            return None
        if move is not None:  # the cloud has answered every report up to this one
            self.kept.clear()
            self.sent = 0
        return move

    def flush(self, timeout_s: float) -> bool:
        """After the run: the reports the cloud has not answered, the last one included,
        delivered if the cloud still holds the run and can be reached within ``timeout_s``;
        whether it took them."""
        end = time.monotonic() + timeout_s
        self.dials.end(timeout_s)  # a background dial owns the connection until it ends
        if self.kept:
            self._adopt(self.kept[-1].k)  # a connection that background dial made
        while self.kept and time.monotonic() < end:
            last = self.kept[-1]
            if not self.up:
                try:
                    want = self.link.dial(last.k)
                except LinkDown as exc:
                    self.why = str(exc)
                    time.sleep(min(self.redial_s, max(0.0, end - time.monotonic())))
                    continue
                self.kept = [r for r in self.kept if r.k >= want]
                self.up, self.sent = True, 0
            self.kept.pop()  # sent again, as lived with the link up to the end
            if self.exchange(dataclasses.replace(last, link_down=False)) is not None:
                return True
        return not self.kept

    def lost(self, why: str) -> None:
        self.up, self.why = False, why
        self.losses += 1
        self.link.close()
        log.warning("site: %s; the local PI keeps the plant, dialling again", why)

    def close(self) -> None:
        self.link.close()
        self.up = False
