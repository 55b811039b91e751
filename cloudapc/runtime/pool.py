"""The controllers of a run (DESIGN.md): their started sessions, which of them are live, the
tick fan-out, the MV limits broadcast to them, and their restarts.

Every tick goes out before any answer is awaited (:func:`fan_out`), and each answer is judged by
its own budget, however long another one took: the competition, the oracle's replay and the
predictive selection tick their controllers through it. A vendor with a verdict is *excluded*
(stopped, no more ticks) until :meth:`ControllerPool.restart_excluded` at the horizon's end;
one out of restarts, or whose restart fails, is *retired* for the rest of the run. The site's
local PI is never stopped: its faults are the site's to handle.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

from cloudapc.market import Budget, Session, SessionError, TickResult
from cloudapc.protocol import ConstraintsUpdate, Observation, PlantSpec
from cloudapc.runtime.recorder import EventLog
from cloudapc.site import LOCAL_PI_NAME
from cloudapc.wire import Tick


class CallTimes:
    """Per-controller call times in ns (``tick``: the round trip; ``cpu``: what the kernel
    counted to its sandbox), for the benchmark."""

    def __init__(self) -> None:
        self.ns: dict[str, dict[str, list[int]]] = {}

    def add(self, name: str, verb: str, ns: int) -> None:
        self.ns.setdefault(name, {}).setdefault(verb, []).append(ns)


def fan_out(ticks: Mapping[Session, Tick], budget: Budget, times: CallTimes | None = None
            ) -> dict[str, TickResult]:
    """Every tick submitted, then every answer collected, by session name."""
    sent: dict[str, int] = {}
    for s, tick in ticks.items():
        sent[s.name] = time.perf_counter_ns()
        s.submit(tick, budget)
    answers: dict[str, TickResult] = {}
    for s in ticks:
        answers[s.name] = res = s.collect()
        if times is not None:
            times.add(s.name, "tick", time.perf_counter_ns() - sent[s.name])
            if res.cpu_ns is not None:
                times.add(s.name, "cpu", res.cpu_ns)
    return answers


def broadcast(sessions: Sequence[Session], limits: ConstraintsUpdate, budget: Budget
              ) -> dict[str, str]:
    """New MV limits to each of ``sessions``; the faults of those that failed to take them,
    by name."""
    faults = {}
    for s in sessions:
        fault = s.constraints(limits, budget)
        if fault is not None:
            faults[s.name] = fault
    return faults


class ControllerPool:
    """The started ``sessions`` of a run (the local PI among them), restarted on ``spec``, at
    most ``max_restarts`` times each, ticked within ``budget``."""

    def __init__(self, sessions: Sequence[Session], spec: PlantSpec, budget: Budget,
                 max_restarts: int, log: EventLog) -> None:
        self.sessions = list(sessions)
        self.by_name = {s.name: s for s in self.sessions}
        if LOCAL_PI_NAME not in self.by_name:
            raise ValueError("the local PI must be among the sessions: it is the fallback")
        self.spec, self.budget, self.max_restarts, self.log = spec, budget, max_restarts, log
        self.excluded: set[str] = set()  # a verdict this horizon: no more ticks until restart
        self.retired: set[str] = set()   # out of restarts, or failed to restart: out for the run
        self.restarts = dict.fromkeys(self.by_name, 0)
        self.limits: ConstraintsUpdate | None = None  # None: the spec's own limits
        self.times = CallTimes()

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.sessions]

    def live(self, name: str) -> bool:
        return name not in self.excluded and name not in self.retired

    def absent(self) -> dict[str, str]:
        """The sessions not running now, and why."""
        return {n: "stopped after a fault" if n in self.excluded else "retired"
                for n in self.by_name if not self.live(n)}

    def exclude(self, name: str, stop: bool = True) -> None:
        """A verdict against ``name``: a vendor is stopped and ticks no more until its
        restart. ``stop`` False: its session broke its wire already (the oracle's copy), and
        is restarted at the horizon's end whoever it is, the local PI's included."""
        if not stop:
            self.excluded.add(name)
        elif name != LOCAL_PI_NAME:
            self.by_name[name].stop()
            self.excluded.add(name)

    def constraints(self, limits: ConstraintsUpdate) -> dict[str, str]:
        """New MV limits to every live controller; the faults of those that failed to take
        them, by name."""
        self.limits = limits
        return broadcast([s for s in self.sessions if self.live(s.name)], limits, self.budget)

    def tick(self, ticks: Mapping[str, Tick]) -> dict[str, TickResult]:
        """``ticks`` by name (live controllers only) out at once; the answers."""
        return fan_out({self.by_name[n]: t for n, t in ticks.items()}, self.budget, self.times)

    def follow_site(self, k: int, real: Observation) -> None:
        """The site's local PI drove sample ``k`` from ``real``: the cloud's copy of it follows,
        handed the plant as the site's was, so that its shadow and the oracle's copy of it
        start from the controller that really moved the plant (the site owns the PI; the cloud
        keeps this copy to shadow and replay it)."""
        local = self.by_name[LOCAL_PI_NAME]
        local.submit(Tick(k=k, shadow=None, real=real, mode="handover"), self.budget)
        local.collect()

    def restart_excluded(self, k: int, restart: bool = True) -> list[str]:
        """At a horizon's end (``restart`` False: the run's), restart every vendor excluded
        this horizon, retiring one out of restarts or whose restart fails (whatever a restart
        raises retires only that vendor); the restarted. Every one is live again afterwards
        but for the retired."""
        restarted = []
        for name in sorted(self.excluded) if restart else ():
            if self.restarts[name] >= self.max_restarts:
                self.retired.add(name)
                self.log.add(k, "retired", name, f"{self.restarts[name]} restarts used")
                continue
            self.restarts[name] += 1
            session = self.by_name[name]
            try:
                session.start(self.spec)
                if self.limits is not None:  # the spec's limits no longer hold
                    fault = session.constraints(self.limits, self.budget)
                    if fault is not None:
                        raise SessionError(fault)
                self.log.add(k, "restart", name, f"restart {self.restarts[name]}")
                restarted.append(name)
            except Exception as exc:
                session.stop()
                self.retired.add(name)
                self.log.add(k, "retired", name, str(exc)[:500])
        self.excluded.clear()
        return restarted
