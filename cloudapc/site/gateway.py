"""The plant gateway: what the site reads from and writes to a plant, one sample at a time.

The site loop sees a plant only through :class:`PlantGateway`. Three make one:

- :class:`SimulatedGateway`: a scenario's plant, simulated here (the model with its true input
  gains, the scenario's disturbance trace);
- :class:`FaultyGateway`: any gateway with a scenario's sensor and actuator faults injected into
  what the site reads and what the actuators do (``faults.py``);
- :class:`~cloudapc.site.opcua.OpcUaGateway`: a plant on OPC UA; for now the simulated one
  ``cloudapc-market plant serve --stepped`` serves (docs/deployment.md).

Only a simulation knows the truth behind the readings (:meth:`PlantGateway.truth`): the
platform's figures of a simulated run are of the true outputs, and the oracle starts from the
true state. The competition loop runs on a simulated plant only, for now; on a real plant the
readings are all there is, and the site process will score on its checked ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cloudapc.model import PlantModel, rk4_step
from cloudapc.site.faults import FaultInjector, FaultLike


@dataclass(frozen=True, slots=True)
class Sensed:
    """One sample's readings: every measured output as its sensor reads it, and the measured
    disturbance over the sample (None where the plant measures none). ``repeat``: the plant had
    not moved on since the last sample's readings (a plant in real time the site fell behind:
    it read one of the plant's samples twice), so that a reading frozen since then is no sign of
    a stuck sensor."""

    y: list[float]
    d: list[float] | None
    repeat: bool = False


@dataclass(frozen=True, slots=True)
class Truth:
    """What a simulated plant really is now: its state and its outputs, before any sensor."""

    x: list[float]
    y: list[float]


class PlantGateway(Protocol):
    """A plant, sample by sample: :meth:`sense` at ``k``, then :meth:`act` for ``k``."""

    def sense(self, k: int) -> Sensed:
        """The readings at sample ``k``."""
        ...

    def act(self, k: int, u: Sequence[float]) -> list[float]:
        """Command ``u`` over sample ``k``; returns where the actuators really were over it
        (their positions read back). The plant has then moved to sample ``k + 1``."""
        ...

    def truth(self) -> Truth | None:
        """The plant's true state and outputs now; None on a real plant."""
        ...

    def close(self) -> None:
        ...


class SimulatedGateway:
    """The real plant of a scenario: ``model`` with its true input gains, driven by the
    disturbance ``d (N, n_d)`` at every sample, measured by the site where ``measured`` (the
    selector's copy; vendors never see it)."""

    def __init__(self, model: PlantModel, d: np.ndarray, measured: bool = True) -> None:
        self.model = model
        self.d = np.asarray(d, dtype=float)
        self.measured = measured
        self.x = model.x_nominal.tolist()
        self._out = list(model.output_states)

    def _y(self) -> list[float]:
        return [self.x[i] for i in self._out]

    def sense(self, k: int) -> Sensed:
        return Sensed(self._y(), self.d[k].tolist() if self.measured and k < len(self.d)
                      else None)

    def act(self, k: int, u: Sequence[float]) -> list[float]:
        """Hold ``u`` over sample ``k`` and advance the plant by one sample time."""
        self.x = rk4_step(self.model, self.x, list(u), self.d[k].tolist(), self.model.dt)
        return list(u)

    def truth(self) -> Truth:
        return Truth(list(self.x), self._y())

    def close(self) -> None:
        pass


class FaultyGateway:
    """``inner`` with ``injector``'s sensor and actuator faults: a reading frozen, NaN or
    spiked, an actuator that stops following its command. The link's faults are not the
    plant's (the site loop's link has them)."""

    def __init__(self, inner: PlantGateway, injector: FaultInjector,
                 u0: Sequence[float]) -> None:
        """``u0``: where the actuators stand before the first sample."""
        self.inner, self.injector = inner, injector
        self.u_prev = list(u0)

    def sense(self, k: int) -> Sensed:
        got = self.inner.sense(k)
        return Sensed(self.injector.read(k, got.y), got.d, got.repeat)

    def act(self, k: int, u: Sequence[float]) -> list[float]:
        moved = self.injector.actuate(k, list(u), self.u_prev)
        self.u_prev = self.inner.act(k, moved)
        return list(self.u_prev)

    def truth(self) -> Truth | None:
        return self.inner.truth()

    def close(self) -> None:
        self.inner.close()


def simulated(model: PlantModel, true_plant: PlantModel, d: np.ndarray, measured: bool,
              faults: Sequence[FaultLike]) -> PlantGateway:
    """A scenario's simulated plant with its faults: what ``compete`` runs on, and what
    ``plant serve`` serves. ``model``: the nominal model (where the actuators stand)."""
    return FaultyGateway(SimulatedGateway(true_plant, d, measured),
                         FaultInjector(model, faults), model.u_nominal.tolist())
