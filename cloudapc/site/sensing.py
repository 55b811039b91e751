"""What the site knows of its plant from its readings (docs/faults.md): every reading checked
before use (``monitor.py``), the measured disturbance checked for numbers, the one not measured
tracked (the disturbance tracker), the move held while the readings are gone (``hold.py``), and
the plant's hard bounds watched.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from cloudapc.model import output_bounds
from cloudapc.observer import DisturbanceTracker
from cloudapc.scenarios import Scenario
from cloudapc.site.hold import HoldRule
from cloudapc.site.monitor import Reading, SiteMonitor


class Sensing:
    """The readings of a run of ``scenario``, sample by sample, on its (nominal) model."""

    def __init__(self, scenario: Scenario) -> None:
        sc, model = scenario, scenario.model
        self.monitor = SiteMonitor(model, sc.site.sensor_tolerance, sc.site.clear_samples)
        calibrate = bool(sc.site.calibrate) and bool(model.uncertain_gains)
        self.tracker = DisturbanceTracker(model, model.uncertain_gains if calibrate else (),
                                          sc.disturbance_measured)
        self.hold = HoldRule(sc.site.estimate_samples)
        self.bounds = output_bounds(model)
        self.output_names = {s.name for s in model.outputs}
        self.measured = sc.disturbance_measured
        self.d_sound = True  # the measured disturbance reads as numbers
        self.seen: Reading | None = None  # the last sample's checked readings, for its move

    @property
    def faulty(self) -> frozenset[str]:
        """Every signal (output or input) not trusted now."""
        return self.monitor.faulty

    @property
    def d(self) -> list[float]:
        """The disturbance as the site knows it now (the tracker's)."""
        return self.tracker.d

    def read(self, k: int, y: Sequence[float], u_applied: Sequence[float],
             repeat: bool = False) -> Reading:
        """Sample ``k``'s readings ``y`` of the outputs, checked (at the start against the
        nominal point, after it against the model driven by ``u_applied``); ``repeat``: of the
        plant's sample the last ones were of (``Sensed.repeat``)."""
        self.hold.read(y)
        mon = self.monitor
        self.seen = (mon.first(y) if k == 0 else
                     mon.sensors(y, u_applied, self.tracker.d, repeat))
        return self.seen

    def last(self, y: Sequence[float], u_applied: Sequence[float],
             repeat: bool = False) -> Reading:
        """The final readings, after the last sample, checked (no move follows them)."""
        return self.monitor.sensors(y, u_applied, self.tracker.d, repeat)

    def disturbance(self, d: Sequence[float] | None
                    ) -> tuple[list[float] | None, bool | None]:
        """The measured disturbance (None where none is measured): a reading that is not a
        number replaced by the last one known; and whether the readings turned to numbers
        (True) or away from them (False) now (None: neither)."""
        if not self.measured or d is None:
            return None, None
        sound = all(math.isfinite(v) for v in d)
        turned = None
        if sound != self.d_sound:
            self.d_sound = turned = sound
        return (list(d) if sound else list(self.tracker.d)), turned

    def track(self, k: int, seen: Reading, u_applied: Sequence[float], link_down: bool,
              d: Sequence[float] | None) -> None:
        """The tracker's sample ``k``: the checked readings, the input applied over the last
        sample and the measured disturbance ``d``; it holds its estimate where the site does
        not trust what it sees."""
        self.tracker.sense(k, seen.y, u_applied, bool(seen.faulty & self.output_names),
                           bool(seen.faulty) or link_down, d)

    def outside(self, y: Sequence[float]) -> bool:
        """Whether the outputs ``y`` are outside a hard bound."""
        return not all(lo <= v <= hi for v, lo, hi in zip(y, *self.bounds, strict=True))

    def held(self) -> tuple[bool, str | None]:
        """Whether the move is held this sample, and what changed (``hold.py``)."""
        return self.hold.decide(self.monitor.estimated)

    def actuators(self, command: Sequence[float], actual: Sequence[float]) -> Reading:
        """The actuators' positions read back after ``command``, checked."""
        return self.monitor.actuators(command, actual)
