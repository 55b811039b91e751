"""The kit's real plant: the nominal model the plugin is handed, with an input-gain mismatch
drawn for each kit run, as a competition's plant differs from its model.

The seed's case study runs a plant with +10 % gain on the water flow (section 4; the scenario's
``[mismatch]``, ``Scenario.input_gains``). A kit run draws every input's gain error from a
seeded generator: a size between :data:`GAIN_ERROR` (half the case study's, and the case study's)
and a sign, each input its own. So the real observations a plugin gets differ from its shadow
ones as they do in a competition, and no plugin can tell the kit by their being equal. The seed
is in the kit's report; ``cloudapc-conformance --seed N`` runs the same plant again.

:class:`KitPlant` holds both with the spec the plugin is handed and the limits its moves are
held to.
"""

from __future__ import annotations

import secrets
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cloudapc.model import PlantModel
from cloudapc.model.spec import plant_spec
from cloudapc.protocol import PlantSpec
from cloudapc.site.safety import SafetyLayer

#: the smallest and largest gain error drawn for each input: the case study's 10 %, and half
GAIN_ERROR = (0.05, 0.10)
#: seeds are drawn below this (any non-negative integer is accepted)
SEED_RANGE = 2**31


@dataclass(frozen=True, slots=True)
class Mismatch:
    """One kit run's real plant: ``gains (n_u,)`` multiply the inputs, drawn from ``seed``
    (None: the nominal model itself, for measurements that want it: the stability guard's
    local PI)."""

    seed: int | None
    gains: tuple[float, ...]

    @classmethod
    def draw(cls, model: PlantModel, seed: int) -> Mismatch:
        if seed < 0:
            raise ValueError(f"seed {seed}: a seed is a non-negative integer")
        rng = np.random.default_rng(seed)
        size = rng.uniform(*GAIN_ERROR, size=model.n_u)
        sign = rng.choice([-1.0, 1.0], size=model.n_u)
        return cls(seed, tuple(float(g) for g in 1.0 + sign * size))

    @classmethod
    def none(cls, model: PlantModel) -> Mismatch:
        return cls(None, (1.0,) * model.n_u)

    def plant(self, model: PlantModel) -> PlantModel:
        """The real plant: ``model`` with these input gains."""
        return model if self.seed is None else model.with_input_gains(self.gains)

    def describe(self, model: PlantModel) -> str:
        if self.seed is None:
            return "the nominal model (no mismatch)"
        gains = ", ".join(f"{s.name} {100 * (g - 1):+.1f} %"
                          for s, g in zip(model.inputs, self.gains, strict=True))
        return f"seed {self.seed}: input gains {gains}"


class KitPlant:
    """The plant a kit run drives and the limits it holds moves to: the nominal ``model`` (the
    plugin's spec, and its shadow loop's plant), the ``real`` plant under the run's
    ``mismatch``, and the spec's input bounds ``u_min``, ``u_max`` and rates ``du_max``
    ``(n_u,)``. ``seed``: the mismatch (None: the nominal model itself)."""

    def __init__(self, model: PlantModel, W_e: Sequence[float] | None = None,
                 seed: int | None = None) -> None:
        self.model = model
        #: the real plant's input gains, drawn from ``seed`` (None: the nominal model)
        self.mismatch = Mismatch.none(model) if seed is None else Mismatch.draw(model, seed)
        self.real = self.mismatch.plant(model)
        self.spec: PlantSpec = plant_spec(
            model, tuple(W_e) if W_e is not None else (1.0,) * model.n_y)
        #: the states the outputs are
        self.out = list(model.output_states)
        self.du_max = np.asarray(model.rate_limits, dtype=float)
        self.u_min = model.u_min.astype(float)
        self.u_max = model.u_max.astype(float)

    def y_of(self, x: Sequence[float] | np.ndarray) -> list[float]:
        """The outputs at state ``x``."""
        return [float(x[i]) for i in self.out]

    def steady_input(self, x: Sequence[float] | np.ndarray,
                     d: Sequence[float] | np.ndarray) -> np.ndarray:
        """An input that holds ``x`` on the real plant (least squares on the linearisation
        around it): a steady state of the plant itself, which the nominal model does not
        hold under a mismatch."""
        plant = self.real
        u = self.model.u_nominal.astype(float)
        for _ in range(5):  # Newton steps (one suffices for a plant affine in its inputs)
            lin = plant.linearise(x0=list(x), u0=u.tolist(), d0=list(d))
            xdot = np.asarray(plant._rhs(list(x), u.tolist(), list(d)), dtype=float)
            du, *_ = np.linalg.lstsq(lin.B, -xdot, rcond=None)
            u = u + du
            if np.max(np.abs(du)) < 1e-12:
                break
        return np.clip(u, self.u_min, self.u_max)

    def safety(self) -> SafetyLayer:
        """A fresh safety layer on the spec's limits, as a site starts with."""
        return SafetyLayer(self.u_min.tolist(), self.u_max.tolist(), self.du_max.tolist())

    def at_spec(self, safety: SafetyLayer) -> bool:
        """Whether ``safety`` still holds the spec's limits (no update changed them)."""
        held = (np.asarray(safety.u_min), np.asarray(safety.u_max), np.asarray(safety.du_max))
        return all(np.array_equal(a, b)
                   for a, b in zip(held, (self.u_min, self.u_max, self.du_max), strict=True))


def new_seed() -> int:
    """A fresh seed for a kit run (not predictable by the plugin: from the OS)."""
    return secrets.randbelow(SEED_RANGE)
