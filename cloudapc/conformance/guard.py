"""The stability guard: the platform hands the plant over no faster than its slowest closed loop
settles (seed 3.6, "System Stability"; docs/stability.md).

Switching between controllers that each give a stable closed loop can still destabilise the
switched system; it stays stable if the intervals between switches are longer than the slowest
closed loop's dynamics (Leith 2003). The selector hands over only at a horizon's end, and no
sooner than ``site.min_dwell_h`` after the previous handover, so the shortest interval between
two handovers is ``horizon_h * max(1, ceil(min_dwell_h / horizon_h))``. The guard holds it
against ``K_DWELL`` times the longest settling time (2 % band) of every admitted controller's
step response on every output, the local PI's included, and refuses the run when it is shorter.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from cloudapc.conformance.harness import Harness, Target
from cloudapc.conformance.response import Loop, measure_loops, step_time
from cloudapc.model import get_plant
from cloudapc.scenarios import Scenario, ScenarioError
from cloudapc.scenarios.schema import DEFAULT_W_E
from cloudapc.site import LOCAL_PI_NAME

#: the least interval between handovers, as a multiple of the slowest loop's settling time:
#: the seed's "longer than the slowest closed loop dynamics", twice over (docs/stability.md)
K_DWELL = 2.0


class SwitchingTooFast(ScenarioError):
    """The scenario lets the selector switch faster than its slowest closed loop settles; the
    message names the loop and what to change."""


def switching_interval(horizon_h: float, min_dwell_h: float) -> float:
    """The shortest time between two handovers of the selector: they come only at a horizon's
    end, and not within ``min_dwell_h`` of the previous one (the plant's time unit)."""
    if not horizon_h > 0 or not min_dwell_h >= 0:
        raise ValueError(f"horizon_h = {horizon_h} must be positive and min_dwell_h = "
                         f"{min_dwell_h} not negative")
    horizons = math.ceil(min_dwell_h / horizon_h - 1e-9)  # 1.0 / 0.5 is two horizons, not 3
    return horizon_h * max(1, horizons)


@dataclass(frozen=True, slots=True)
class Slowest:
    """The admitted loop that settles last: ``settling`` None when it did not settle at all."""

    controller: str
    output: str
    settling: float | None


@dataclass(frozen=True, slots=True)
class Stability:
    """What the guard found for one run: the figures of every admitted controller's loops and
    the verdict, or why it was not checked (nothing measured)."""

    checked: bool
    #: one line: the verdict, or why the guard was not checked
    detail: str
    loops: Mapping[str, tuple[Loop, ...]] = field(default_factory=dict)
    time_unit: str = "h"
    #: the shortest interval between handovers, and the least it must be (K_DWELL x slowest)
    interval: float | None = None
    required: float | None = None
    slowest: Slowest | None = None
    K: float = K_DWELL

    @property
    def ok(self) -> bool:
        """Checked and switching slowly enough (False when not checked: nothing is known)."""
        return (self.checked and self.interval is not None and self.required is not None
                and self.interval >= self.required)

    @property
    def margin(self) -> float | None:
        """The interval over what it must be (above 1: admitted)."""
        if self.interval is None or self.required is None or self.required <= 0:
            return None
        return self.interval / self.required

    def as_json(self) -> dict[str, Any]:
        finite = self.required is not None and math.isfinite(self.required)
        return {
            "checked": self.checked, "ok": self.ok, "detail": self.detail, "K": self.K,
            "time_unit": self.time_unit, "interval": self.interval,
            "required": self.required if finite else None,
            "margin": self.margin if finite else None,
            "slowest": None if self.slowest is None else {
                "controller": self.slowest.controller, "output": self.slowest.output,
                "settling": self.slowest.settling},
            "loops": {name: [lp.as_json() for lp in loops]
                      for name, loops in self.loops.items()},
        }


def not_checked(reason: str) -> Stability:
    """The guard was not run (``reason`` says why): the run is not known to switch stably."""
    return Stability(False, f"stability guard NOT CHECKED ({reason}): the closed loops were "
                            f"not measured, so the horizon was not held against them")


def _slowest(loops: Mapping[str, Sequence[Loop]]) -> Slowest:
    worst: Slowest | None = None
    for name, those in loops.items():
        if not those:  # admitted without figures: nothing vouches for it
            return Slowest(name, "", None)
        for lp in those:
            if lp.settling is None:
                return Slowest(name, lp.output, None)
            if worst is None or worst.settling is None or lp.settling > worst.settling:
                worst = Slowest(name, lp.output, lp.settling)
    if worst is None:
        raise ValueError("no controller to hold the horizon against")
    return worst


def assess(loops: Mapping[str, Sequence[Loop]], horizon_h: float, min_dwell_h: float,
           time_unit: str = "h", K: float = K_DWELL) -> Stability:
    """The guard on measured figures (``loops`` by controller, every admitted one): admitted
    when the shortest interval between handovers is at least ``K`` times the slowest settling
    time. Times in the plant's ``time_unit``."""
    if not K >= 1:
        raise ValueError(f"K = {K}: the interval must be at least the slowest settling time")
    interval = switching_interval(horizon_h, min_dwell_h)
    slow = _slowest(loops)
    u = time_unit
    required = math.inf if slow.settling is None else K * slow.settling
    figures = {n: tuple(v) for n, v in loops.items()}
    setting = f"horizon_h = {horizon_h:g}, site.min_dwell_h = {min_dwell_h:g}"
    if slow.settling is None:
        what = (f"{slow.controller} has no measured closed loop" if not slow.output else
                f"the closed loop of {slow.controller} on {slow.output} did not settle within "
                f"{step_time(u)} of a set-point step")
        detail = (f"switching cannot be shown stable: {what}, so no interval between "
                  f"handovers is known to be long enough ({setting}; docs/stability.md); "
                  f"run without {slow.controller}")
    elif interval >= required:
        detail = (f"stability guard passed: handovers come at least {interval:g} {u} apart "
                  f"({setting}), {interval / required:.2g} times the {required:.3g} {u} "
                  f"needed ({K:g} x the slowest settling time, {slow.controller} on "
                  f"{slow.output}: {slow.settling:.3g} {u})")
    else:
        detail = (f"switching too fast for the slowest closed loop: handovers may come as "
                  f"little as {interval:g} {u} apart ({setting}), but {slow.controller} on "
                  f"{slow.output} settles in {slow.settling:.3g} {u} (2 % band) and handovers "
                  f"must be at least {K:g} x that = {required:.3g} {u} apart "
                  f"(docs/stability.md); raise horizon_h or site.min_dwell_h to at least "
                  f"{required:.3g}")
    return Stability(True, detail, figures, time_unit, interval, required, slow, K)


@functools.cache
def local_pi_loops(plant: str) -> tuple[Loop, ...]:
    """The site's local PI measured like a vendor (in process: it is site code), once per
    process and plant."""
    model = get_plant(plant)
    h = Harness(Target(LOCAL_PI_NAME, None), model, W_e=DEFAULT_W_E.get(model.name))
    try:
        return measure_loops(h)
    finally:
        h.close()


def guard_horizon(scenario: Scenario, vendors: Mapping[str, Sequence[Loop]]) -> Stability:
    """Hold ``scenario``'s switching interval against its admitted controllers: the vendors'
    figures (measured at admission) and the local PI's. Raises :class:`SwitchingTooFast`
    unless it is long enough; the :class:`Stability` found otherwise."""
    loops = {LOCAL_PI_NAME: local_pi_loops(scenario.plant),
             **{n: tuple(v) for n, v in vendors.items() if n != LOCAL_PI_NAME}}
    found = assess(loops, scenario.horizon_h, scenario.site.min_dwell_h,
                   scenario.model.time_unit)
    if not found.ok:
        raise SwitchingTooFast(f"scenario {scenario.name!r}: {found.detail}")
    return found
