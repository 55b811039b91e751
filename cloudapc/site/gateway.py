"""The plant gateway. Here the plant is simulated; a real site talks an industrial protocol."""

from __future__ import annotations

import numpy as np

from cloudapc.model import PlantModel, rk4_step


class SimulatedPlant:
    """The real plant of a scenario: the model with its true input gains and disturbance trace.

    ``d (N, n_d)`` is the disturbance at every sample; the site measures it (the selector's
    copy) but never passes it to vendors.
    """

    def __init__(self, model: PlantModel, d: np.ndarray, x0: np.ndarray | None = None) -> None:
        self.model = model
        self.d = np.asarray(d, dtype=float)
        self.x = (model.x_nominal if x0 is None else np.asarray(x0, float)).tolist()
        self._out = list(model.output_states)

    def measure(self) -> list[float]:
        """The measured outputs now."""
        return [self.x[i] for i in self._out]

    def disturbance(self, k: int) -> list[float]:
        """The measured disturbance over sample ``k``."""
        return self.d[k].tolist()

    def apply(self, u: list[float], k: int) -> None:
        """Hold ``u`` over sample ``k`` and advance the plant by one sample time."""
        self.x = rk4_step(self.model, self.x, u, self.d[k].tolist(), self.model.dt)
