"""The kit's sandboxes over one run: started ahead, in the background, while earlier checks run;
carried on from one check to the next where a check does not need a fresh instance; closed in
the background.

A sandbox start costs about a second of CPU (Python, numpy, SciPy, CasADi and the plugin
imported; then ``init``), far more than most experiments. So a run starts the sessions its
checks will ask for ahead (``plan``), a few at a time, and a check that does not need a fresh
instance takes the one the previous check left (``spare``). A session is *untouched* until its
first tick: one that has only started (``metadata``, ``init``) still counts as fresh. Only a
session of a passed check is carried on, and only if it had no verdict and its limits are still
the spec's (``Harness.end_check``); any other is closed, so one failure cannot spoil the next.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

from cloudapc.market import Session
from cloudapc.protocol import PlantSpec

#: how many sessions are started ahead at once: the machine has two cores, and a check holds
#: one session busy while the next ones start
AHEAD = 2


class Sessions:
    """Started sessions of one target on one spec, for one kit run."""

    def __init__(self, make: Callable[[], Session], spec: PlantSpec, ahead: int = AHEAD) -> None:
        self._make = make  # a session of the target, not yet started
        self._spec = spec
        self._ahead_n = ahead
        self._pool = ThreadPoolExecutor(max_workers=ahead + 2, thread_name_prefix="kit-session")
        self._ahead: deque[Future[Session]] = deque()
        self._closing: list[Future[None]] = []
        self._planned = 0  # sessions still to start ahead
        self._lock = threading.Lock()
        #: the session the last passed check left, healthy, for the next check that may use it
        self.spare: Session | None = None
        #: the next sample index of every live session (0: untouched)
        self.k_next: dict[int, int] = {}
        #: sandbox starts in this run, ahead or on demand
        self.starts = 0

    def plan(self, n: int) -> None:
        """``n`` more sessions will be asked for: start them ahead, ``AHEAD`` at a time."""
        self._planned += max(0, n)
        self._fill()

    def _fill(self) -> None:
        while self._planned > 0 and len(self._ahead) < self._ahead_n:
            self._planned -= 1
            self._ahead.append(self._pool.submit(self._start))

    def _start(self) -> Session:
        with self._lock:
            self.starts += 1
        s = self._make()
        try:
            s.start(self._spec)  # SessionError names what went wrong
        except BaseException:
            s.close()
            raise
        return s

    def untouched(self, s: Session) -> bool:
        return self.k_next.get(id(s), 0) == 0

    def take(self, fresh: bool) -> Session:
        """A started session: the spare if ``fresh`` is off or it is untouched; else one started
        ahead, or a new one now. Raises ``SessionError`` when it cannot be started."""
        spare = self.spare
        if spare is not None and (not fresh or self.untouched(spare)):
            self.spare = None
            return spare
        if self._ahead:
            started = self._ahead.popleft()
            self._fill()
            return started.result()
        return self._start()

    def keep(self, s: Session) -> None:
        """Carry ``s`` on as the spare (retiring the previous one)."""
        if self.spare is not None and self.spare is not s:
            self.retire(self.spare)
        self.spare = s

    def retire(self, s: Session) -> None:
        """Close ``s`` in the background."""
        if self.spare is s:
            self.spare = None
        self.k_next.pop(id(s), None)
        self._closing.append(self._pool.submit(s.close))

    def close(self) -> None:
        """Close every session, the ones started ahead and never asked for too, and wait."""
        self._planned = 0
        if self.spare is not None:
            self.retire(self.spare)
        while self._ahead:
            started = self._ahead.popleft()
            try:
                self.retire(started.result())
            except Exception:  # noqa: BLE001 - a start that failed has nothing left to close
                pass
        for f in self._closing:
            try:
                f.result()
            except Exception:  # noqa: BLE001 - closing is best effort, as Session.close is
                pass
        self._closing.clear()
        self._pool.shutdown(wait=True)
