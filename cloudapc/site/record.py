"""The site's own record of a run: the outputs (true, where a simulation says; else as read and
checked), apart from them the estimates that stood in for readings, the inputs applied, who
drove each sample, and every event of the site. The site process writes it out (``--out``);
no figure of a run counts an estimate as the plant."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cloudapc.model import PlantModel
from cloudapc.records import Event


class SiteRecord:
    """The record of a run of ``n`` samples on ``model``."""

    def __init__(self, model: PlantModel, n: int) -> None:
        self.names = [s.name for s in model.outputs]
        self.Y = np.full((n + 1, model.n_y), np.nan)
        #: a real plant's outputs where the site estimated them (NaN where read and trusted)
        self.Y_estimated = np.full((n + 1, model.n_y), np.nan)
        self.U = np.full((n, model.n_u), np.nan)
        self.active: list[str] = []
        self.events: list[Event] = []

    def outputs(self, k: int, y: Sequence[float], faulty: frozenset[str],
                truth: Sequence[float] | None) -> None:
        """The outputs at ``k``: a simulation's truth; on a real plant the checked readings
        ``y``, those of the ``faulty`` signals (the site's estimates) kept apart."""
        if truth is not None:
            self.Y[k] = truth
            return
        for j, name in enumerate(self.names):
            (self.Y_estimated if name in faulty else self.Y)[k, j] = y[j]

    def moved(self, k: int, u: Sequence[float], controller: str) -> None:
        """The input applied over ``k``, and who drove it."""
        self.U[k] = u
        self.active.append(controller)
