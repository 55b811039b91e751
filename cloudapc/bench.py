"""What ``cloudapc-market bench`` measures: the default compete in process, sandboxed and
sandboxed with a ledger, side by side; each controller's tick alone; the sandbox channel's
round trip (docs/benchmarks.md).

Wall times are ``time.perf_counter()`` seconds; tick and round-trip times are
``time.perf_counter_ns()`` samples, reported as (median, 99th percentile) in milliseconds.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cloudapc.ledger import Ledger
from cloudapc.market import Budget, SandboxSession, SandboxSettings
from cloudapc.market.sandboxed import echo_plugin
from cloudapc.market.trust import Admission, TrustStore
from cloudapc.protocol import Observation, PlantSpec
from cloudapc.runtime import (
    Competition,
    Hosting,
    close_sessions,
    compete,
    open_sessions,
    run,
    scenario_spec,
)
from cloudapc.scenarios import Scenario
from cloudapc.wire import Tick

#: the three ways ``compete`` is timed, in the order they alternate
COMPETE_LABELS = ("in-process", "sandboxed", "sandboxed+ledger")


class BenchError(RuntimeError):
    """A measurement that could not be taken; the message says which and why."""


@dataclass(frozen=True, slots=True)
class ControllerTicks:
    """One controller's tick, run alone, in process and sandboxed: (median, p99) in ms."""

    controller: str
    hosting: str  # how the sandboxed run hosted it ("site" for the local PI)
    in_process_ms: tuple[float, float]
    sandboxed_ms: tuple[float, float]


@dataclass(frozen=True, slots=True)
class BenchResult:
    """Every figure of one ``bench``."""

    scenario: str
    repeat: int
    echo_ms: tuple[float, float]  # the sandbox channel's round trip: (median, p99) in ms
    compete_wall_s: dict[str, list[float]]  # per label of COMPETE_LABELS, one per repeat
    ledger_share: list[float]  # time inside ledger writes / wall time, one per repeat
    controllers: list[ControllerTicks]

    def wall_median(self, label: str) -> float:
        """The median wall time in seconds of ``compete`` hosted as ``label``."""
        return float(np.median(self.compete_wall_s[label]))

    @property
    def ledger_share_median(self) -> float:
        return float(np.median(self.ledger_share))

    def report(self) -> dict[str, Any]:
        """The JSON report of ``bench --json``."""
        wall_ip, wall_sb, wall_led = (self.wall_median(label) for label in COMPETE_LABELS)
        rows = [{"controller": c.controller, "hosting": c.hosting,
                 "in_process_median_ms": c.in_process_ms[0],
                 "in_process_p99_ms": c.in_process_ms[1],
                 "sandboxed_median_ms": c.sandboxed_ms[0],
                 "sandboxed_p99_ms": c.sandboxed_ms[1]} for c in self.controllers]
        return {"scenario": self.scenario, "repeat": self.repeat,
                "echo_round_trip_median_ms": self.echo_ms[0],
                "echo_round_trip_p99_ms": self.echo_ms[1],
                "compete_wall_s_median": {"in-process": wall_ip, "sandboxed": wall_sb,
                                          "sandboxed+ledger": wall_led},
                "sandboxed_over_in_process": wall_sb / wall_ip,
                "ledger_over_no_ledger": wall_led / wall_sb,
                "ledger_write_share_median": self.ledger_share_median,
                "compete_wall_s": self.compete_wall_s,
                "controllers": rows}


def median_p99_ms(values_ns: Sequence[int]) -> tuple[float, float]:
    """(median, 99th percentile) in milliseconds of times in nanoseconds."""
    a = np.asarray(values_ns, dtype=float) / 1e6
    return float(np.median(a)), float(np.percentile(a, 99))


def echo_round_trip(spec: PlantSpec, ticks: int = 3000) -> list[int]:
    """Round trips in ns of the sandbox channel alone: the host's built-in echo controller."""
    session = SandboxSession(echo_plugin(), len(spec.inputs), SandboxSettings())
    session.start(spec)
    obs = Observation(k=0, t=0.0, y=tuple(s.nominal for s in spec.outputs),
                      r=tuple(s.nominal for s in spec.outputs),
                      u_prev=tuple(s.nominal for s in spec.inputs))
    times = []
    try:
        for k in range(ticks):
            t0 = time.perf_counter_ns()
            session.submit(Tick(k=k, shadow=obs, real=obs, mode="step"),
                           Budget.simulated(1.0, 1.0))
            result = session.collect()
            times.append(time.perf_counter_ns() - t0)
            if result.verdict is not None:
                raise BenchError(f"the echo sandbox failed: {result.verdict}: {result.detail}")
    finally:
        session.close()
    return times


def _time_compete(scenario: Scenario, names: list[str] | None, repeat: int,
                  hosting: Callable[[bool], Hosting]
                  ) -> tuple[dict[str, list[float]], list[float], Competition]:
    """Wall times of ``compete`` per label, the ledger's share, and the last in-process run."""
    walls: dict[str, list[float]] = {label: [] for label in COMPETE_LABELS}
    ledger_share: list[float] = []  # time inside ledger writes / wall time of that compete
    last: dict[str, Competition] = {}
    with tempfile.TemporaryDirectory(prefix="cloudapc-bench-") as tmp:
        ledger = Ledger(Path(tmp) / "bench-ledger.db")
        try:
            for _ in range(repeat):  # side by side, alternating: drift hits all alike
                for label in COMPETE_LABELS:
                    t0 = time.perf_counter()
                    last[label] = compete(scenario, names, alone=True,
                                          hosting=hosting(label == "in-process"),
                                          ledger=ledger if label.endswith("ledger") else None)
                    walls[label].append(time.perf_counter() - t0)
                ledger_share.append(sum(last["sandboxed+ledger"].ledger_write_ns) / 1e9
                                    / walls["sandboxed+ledger"][-1])
        finally:
            ledger.close()
    return walls, ledger_share, last["in-process"]


def _ticks_alone(scenario: Scenario, spec: PlantSpec, name: str,
                 hosting: Callable[[bool], Hosting]) -> ControllerTicks:
    """One controller alone, one run at a time (compete ran them side by side, sharing the
    cores), in process and then sandboxed."""
    ticks = {}
    for in_process in (True, False):
        sessions = open_sessions([name], spec, hosting(in_process))
        try:
            alone = run(scenario, sessions, initial=name, compete=False)
        finally:
            close_sessions(sessions)
        ticks[in_process] = median_p99_ms(alone.timings_ns[name]["tick"])
    return ControllerTicks(controller=name, hosting=alone.hosting[name],
                           in_process_ms=ticks[True], sandboxed_ms=ticks[False])


def measure(scenario: Scenario, names: list[str] | None = None, repeat: int = 3,
            admission: Admission | None = None) -> BenchResult:
    """Time ``compete`` on ``scenario`` ``repeat`` times each way (the controllers ``names``,
    default all installed), then each controller's tick alone and the echo round trip.

    Only vendors that ``admission`` lets through run (default: verified signatures in the
    default trust store)."""
    if repeat < 1:
        raise ValueError(f"repeat must be at least 1, not {repeat}")
    if admission is None:
        admission = Admission(TrustStore.load())  # bench runs verified plugins only

    def hosting(in_process: bool) -> Hosting:
        return Hosting(in_process=in_process, sandbox=SandboxSettings(
            require_isolation=scenario.site.require_isolation and not in_process,
            admission=admission))

    walls, ledger_share, last = _time_compete(scenario, names, repeat, hosting)
    spec = scenario_spec(scenario)
    echo = median_p99_ms(echo_round_trip(spec))
    rows = [_ticks_alone(scenario, spec, name, hosting) for name in last.platform.controllers]
    return BenchResult(scenario=scenario.name, repeat=repeat, echo_ms=echo,
                       compete_wall_s=walls, ledger_share=ledger_share, controllers=rows)
