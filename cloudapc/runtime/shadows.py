"""Every controller's shadow loop in a competition (the seed's 3.3), and the selector's model
they run on: its copies of the plant, what they did over the run, and the observer that
estimates the disturbance (where the site does not measure it) and calibrates the plant's
uncertain gains (docs/calibration.md).

The competition loop (``loop.py``) hands the bank what the site read each sample
(:meth:`ShadowBank.sense`), takes each controller's shadow observation from it
(:meth:`ShadowBank.observation`) and hands back the shadow moves (:meth:`ShadowBank.advance`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from cloudapc.indices import IndexAccumulator
from cloudapc.market import TickResult
from cloudapc.model import output_bounds
from cloudapc.observer import DisturbanceTracker
from cloudapc.protocol import Observation
from cloudapc.scenarios import Scenario
from cloudapc.selector import Clamp, ShadowCopy


class ShadowBank:
    """The shadow copies of the controllers ``names`` over a run of ``scenario``."""

    def __init__(self, scenario: Scenario, names: Iterable[str]) -> None:
        sc = scenario
        self.model = model = sc.model
        N = sc.n_samples
        self.names = set(names)
        self.out = list(model.output_states)
        bounds = output_bounds(model)
        #: every controller's copy of the plant, from the nominal point
        self.copies = {n: ShadowCopy(model, model.x_nominal.tolist(), model.u_nominal.tolist(),
                                     bounds) for n in self.names}
        self.Y = {n: np.empty((N + 1, model.n_y)) for n in self.names}
        self.U = {n: np.empty((N, model.n_u)) for n in self.names}
        for n in self.names:
            self.Y[n][0] = self.copies[n].y
        self.D = np.empty((N, model.n_d))  # the disturbance that drove them
        calibrate = sc.selector.calibrate and bool(model.uncertain_gains)
        self.tracker = DisturbanceTracker(model, model.uncertain_gains if calibrate else (),
                                          sc.disturbance_measured)
        self.shadow_model = model  # the selector's model: calibrated as the gains are learnt
        self.G = np.full((N, model.n_u), np.nan)  # the gains as calibrated after each reading
        self.G_std = np.full((N, model.n_u), np.nan)
        self.resync_due = False  # selector.resync_shadows, at the sample after a horizon

    @property
    def d(self) -> list[float]:
        """The disturbance over this sample, as known."""
        return self.tracker.d

    @property
    def calibrated(self) -> bool:
        return self.tracker.calibrated

    def gains_now(self) -> dict[str, tuple[float, float]] | None:
        """Every calibrated input's gain and its standard deviation as estimated now (None:
        not calibrating)."""
        obs = self.tracker.observer
        if obs is None or not obs.calibrated:
            return None
        g, std = obs.gains, obs.gain_std
        return {self.model.inputs[j].name: (float(g[j]), float(std[j])) for j in obs.calibrated}

    def sense(self, k: int, y: Sequence[float], u_applied: Sequence[float],
              sensor_fault: bool, site_fault: bool, measured: Sequence[float] | None) -> None:
        """The site's checked reading ``y`` at ``k``: every copy set to it when a resync is due,
        the disturbance tracked (``DisturbanceTracker.sense``), the model recalibrated."""
        if self.resync_due and not sensor_fault:  # every shadow copy set to the measured plant
            for c in self.copies.values():
                for j, i in enumerate(self.out):
                    c.x[i] = y[j]
                c.u = list(u_applied)
        self.resync_due = False
        self.tracker.sense(k, y, u_applied, sensor_fault, site_fault, measured)
        obs = self.tracker.observer
        if obs is not None and obs.calibrated:
            self.shadow_model = self.model.with_input_gains(obs.gains)
            self.G[k], self.G_std[k] = obs.gains, obs.gain_std

    def observation(self, name: str, k: int, t: float, r: tuple[float, ...]) -> Observation:
        """What ``name``'s shadow loop sees at ``k``."""
        return self.copies[name].observation(k, t, r)

    def advance(self, k: int, answers: Mapping[str, TickResult], pause: bool, safety: Clamp,
                accs: Mapping[str, IndexAccumulator], r_next: list[float],
                d: list[float] | None = None) -> None:
        """Each copy over sample ``k`` with its controller's shadow move (none: excluded or
        faulted, the input is held), scored into ``accs``; held, and not scored, while the site
        pauses scoring. ``d``: the disturbance over it where it is known in advance (a
        prediction's trace), else as tracked."""
        d = self.d if d is None else d
        self.D[k] = d
        for name, c in self.copies.items():
            if pause:
                self.Y[name][k + 1] = self.Y[name][k]
            else:
                got = answers.get(name)
                self.Y[name][k + 1] = c.advance(got.shadow_u if got is not None else None, d,
                                                r_next, safety, accs[name], self.shadow_model)
            self.U[name][k] = c.u
