"""The cloud's copy of what the site said of itself and of its plant, report by report. The site
owns this state (``cloudapc/site/loop.py``); the cloud keeps its copy to shadow, judge and hand
over by, and as its record of the run's plant."""

from __future__ import annotations

import math

import numpy as np

from cloudapc.protocol import Observation
from cloudapc.records import SiteReport
from cloudapc.scenarios import Scenario


class SiteView:
    """The site of a run of ``scenario`` as its reports from sample ``start`` say."""

    def __init__(self, scenario: Scenario, start: int) -> None:
        sc, model = scenario, scenario.model
        N = sc.n_samples
        self.outputs_named = [s.name for s in model.outputs]
        self.d_measured = sc.disturbance_measured
        #: the true outputs where a simulation says, else the checked readings (NaN where the
        #: site stood its estimate in), the inputs applied, what the site used as measurements,
        #: and who drove each sample ("": a sample before this cloud's)
        self.Y = np.full((N + 1, model.n_y), np.nan)
        self.U = np.full((N, model.n_u), np.nan)
        self.Y_site = np.full((N + 1, model.n_y), np.nan)
        self.active: list[str] = [""] * start
        self.u_applied = model.u_nominal.tolist()
        self.link_down = False
        self.faulty: frozenset[str] = frozenset()
        self.pause = False  # the last sample's shadows were not scored
        self.paused = 0  # samples of this horizon the shadows were not scored
        self.obs: Observation | None = None  # the last sample's real observation

    def first(self, rep: SiteReport) -> None:
        """The run's first report: the outputs and the inputs it starts from."""
        self.Y[rep.k] = self.outputs(rep)
        self.u_applied = list(rep.u_prev)

    def outputs(self, rep: SiteReport) -> list[float]:
        """The outputs a report says the plant had: a simulation's truth, else the checked
        readings (NaN where the site stood its estimate in: no figure counts an estimate)."""
        if rep.truth_y is not None:
            return list(rep.truth_y)
        return [math.nan if name in rep.faulty else v
                for name, v in zip(self.outputs_named, rep.y, strict=True)]

    def read(self, rep: SiteReport, scored: bool) -> bool:
        """Sample ``rep.k`` as the site read it: whether an output's reading is faulty. The
        shadows pause (are not scored) while the link is down, and while a sensor is faulty
        where the disturbance is estimated from the readings; ``scored``: shadows run."""
        self.link_down, self.faulty = rep.link_down, rep.faulty
        self.Y_site[rep.k] = rep.y
        sensor_fault = not rep.faulty.isdisjoint(self.outputs_named)
        self.pause = rep.link_down or (not self.d_measured and sensor_fault)
        if self.pause and scored:
            self.paused += 1
        return sensor_fault

    def acted(self, rep: SiteReport) -> None:
        """What the site did over the sample before ``rep``'s, and the outputs after it."""
        a = rep.acted
        assert a is not None
        self.faulty = a.faulty
        self.u_applied = list(rep.u_prev)
        self.U[a.k] = rep.u_prev
        self.Y[a.k + 1] = self.outputs(rep)
        self.active.append(a.controller)

    def fault(self) -> str | None:
        """The site fault that holds a handover back (None: none)."""
        if self.faulty or self.link_down:
            return ", ".join(sorted(self.faulty)) or "link to the cloud"
        return None
