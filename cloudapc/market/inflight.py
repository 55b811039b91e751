"""The request a sandboxed session has on the wire, and the wait for its reply.

A reply is judged by the CPU time the kernel counts to the whole sandbox from the request's
write (docs/sandbox.md), with the wall clock as a backstop; where no cgroup counts CPU time, the
wall clock stands in for it. A verdict found before a request could go out (a frame the
platform did not ask for, a sandbox that is gone) is kept here until the next collect.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

from cloudapc.market.session import Budget, Verdict
from cloudapc.wire import Answer, Failure, Ready, Tick, Welcome
from sandbox.cgroups import SandboxCgroup

#: the cores a sandbox can run on: it cannot spend CPU time faster than this many seconds a
#: second, so a wait for its answer need not look at its CPU time more often than that
CORES = len(os.sched_getaffinity(0))
#: the shortest wait between two looks at a spinning sandbox's CPU time
MIN_LOOK_S = 0.0005

Reply = Welcome | Ready | Answer | Failure


class InFlight:
    """One session's last request: the tick it was (its ``k``, which moves it asked for, its
    budget), when it went out and the sandbox's CPU time then, and a verdict ``due`` at the
    next collect instead of a reply."""

    def __init__(self) -> None:
        #: a verdict the next collect returns, found before (or instead of) a reply
        self.due: tuple[Verdict, str] | None = None
        self.k = -1
        #: whether the tick asked for a shadow move, and for a real one
        self.wants = (False, False)
        self.budget = Budget.simulated(1.0, 1.0)
        self._sent_at = 0.0  # time.monotonic() when the last request went out
        self._sent_cpu = 0   # the sandbox's CPU time then, in ns

    def tick(self, tick: Tick, budget: Budget) -> None:
        """``tick`` is submitted within ``budget``: its reply will be judged against them."""
        self.k = tick.k
        self.wants = (tick.shadow is not None, tick.mode != "observe")
        self.budget = budget

    def fault(self, verdict: Verdict, detail: str) -> None:
        """The next collect returns this verdict."""
        self.due = (verdict, detail)

    def clear(self) -> None:
        """A new start: no verdict is due."""
        self.due = None

    def sent(self, cpu_ns: Callable[[], int | None]) -> float:
        """A request goes out now: the time, then the CPU time the sandbox has spent so far
        (``cpu_ns``; None: not counted); returns the ``time.monotonic()`` it went out at."""
        self._sent_at = time.monotonic()
        self._sent_cpu = cpu_ns() or 0
        return self._sent_at

    def wait(self, read: Callable[[float], Reply], cgroup: SandboxCgroup | None,
             budget: Budget) -> tuple[Reply, int | None]:
        """The reply to the request sent last, read with ``read(deadline)``, and the CPU time
        the sandbox spent since (None where no ``cgroup`` counts it). TimeoutError, saying which
        budget ran out, once the sandbox has spent its CPU time or the wall-clock backstop has
        passed; EOFError and WireError as :meth:`Channel.read`. A reply that came is judged by
        the CPU time spent when it is read, never by how long the platform took to look: the
        verdict depends on the vendor only."""
        counted = budget.cpu_s is not None and cgroup is not None
        # nothing counts CPU time here (marked no cgroup): the wall clock stands in for it
        wall_s = budget.cpu_s if budget.cpu_s is not None and cgroup is None else budget.wall_s
        wall_end = self._sent_at + wall_s
        cpu_ns = round(budget.cpu_s * 1e9) if counted and budget.cpu_s is not None else 0
        late = (f"no answer within the {wall_s * 1e3:g} ms wall-clock "
                f"{'backstop (a sleep or a deadlock)' if counted else 'deadline'}")

        def spent() -> int | None:
            """The CPU time spent since the request; TimeoutError past the budget."""
            if cgroup is None:
                return None
            used = cgroup.cpu_ns() - self._sent_cpu
            if counted and used > cpu_ns:
                raise TimeoutError(f"spent {used / 1e6:.1f} ms of CPU time, over its budget "
                                   f"of {cpu_ns / 1e6:g} ms")
            return used

        while True:
            used = spent()
            until = wall_end
            if counted and used is not None:  # it cannot spend the rest any sooner
                until = min(until, time.monotonic() + max((cpu_ns - used) / 1e9 / CORES,
                                                          MIN_LOOK_S))
            try:
                reply = read(until)
            except TimeoutError:
                if time.monotonic() < wall_end:
                    continue
                raise TimeoutError(late) from None
            return reply, spent()
