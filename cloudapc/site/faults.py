"""Faults injected into a simulated site (a scenario's ``[[faults]]``, docs/faults.md).

On a real site these happen by themselves; here the gateway applies them to what the platform
reads and writes: a sensor reads NaN, freezes or spikes; an actuator stops following its
command; the link between the site and the cloud goes down. The platform never sees this module's
state: it must find every sensor and actuator fault from the readings alone
(``cloudapc.site.monitor``). The link is the exception: a real site's gateway watches its link
to the cloud with a heartbeat, and ``link_down`` stands for that heartbeat failing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from cloudapc.model import PlantModel

#: sensor-spike's default offset, as a fraction of the signal's range
SPIKE_SHARE = 0.25


class FaultLike(Protocol):
    """What a fault declares (a scenario's ``FaultSpec``)."""

    @property
    def kind(self) -> str: ...
    @property
    def signal(self) -> str | None: ...
    @property
    def start_h(self) -> float: ...
    @property
    def end_h(self) -> float: ...
    @property
    def value(self) -> float | None: ...


@dataclass(frozen=True, slots=True)
class Injected:
    """One fault over samples ``k_start <= k < k_end`` on signal ``index`` (-1: the link)."""

    kind: str
    index: int
    k_start: int
    k_end: int
    value: float | None

    def on(self, k: int) -> bool:
        return self.k_start <= k < self.k_end


class FaultInjector:
    """The scenario's faults, sample by sample. Stuck values default to the last good one."""

    def __init__(self, model: PlantModel, faults: Sequence[FaultLike]) -> None:
        self._faults: list[Injected] = []
        for f in faults:
            where = "inputs" if f.kind == "actuator-stuck" else "outputs"
            index = -1 if f.signal is None else model.index(where, f.signal)
            value = f.value
            if f.kind == "sensor-spike" and value is None:
                sig = model.outputs[index]
                value = SPIKE_SHARE * (sig.hi - sig.lo)
            k_start = round(f.start_h / model.dt)
            self._faults.append(Injected(f.kind, index, k_start,
                                         max(round(f.end_h / model.dt), k_start + 1), value))
        self._held: dict[int, float] = {}  # id of a stuck fault -> the value it holds
        self._last_reading: list[float] | None = None

    def read(self, k: int, y: Sequence[float]) -> list[float]:
        """The sensors' readings at sample ``k`` of the true outputs ``y``."""
        z = list(y)
        for i, f in enumerate(self._faults):
            if not f.on(k) or f.kind not in ("sensor-nan", "sensor-stuck", "sensor-spike"):
                continue
            j = f.index
            if f.kind == "sensor-nan":
                z[j] = math.nan
            elif f.kind == "sensor-spike":
                assert f.value is not None
                z[j] = y[j] + f.value
            else:
                if i not in self._held:
                    last = self._last_reading[j] if self._last_reading is not None else y[j]
                    self._held[i] = f.value if f.value is not None else last
                z[j] = self._held[i]
        self._last_reading = z
        return z

    def actuate(self, k: int, u: Sequence[float], u_prev: Sequence[float]) -> list[float]:
        """What the actuators do over sample ``k`` when commanded ``u``; ``u_prev`` is where
        they stood over the sample before."""
        out = list(u)
        for i, f in enumerate(self._faults):
            if f.kind == "actuator-stuck" and f.on(k):
                if i not in self._held:
                    self._held[i] = f.value if f.value is not None else u_prev[f.index]
                out[f.index] = self._held[i]
        return out

    def link_down(self, k: int) -> bool:
        """True while the link between the site and the cloud is lost."""
        return any(f.kind == "link-loss" and f.on(k) for f in self._faults)
