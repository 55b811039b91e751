"""The kit's real plant: the nominal model the plugin is handed, with an input-gain mismatch
drawn for each kit run, as a competition's plant differs from its model.

The seed's case study runs a plant with +10 % gain on the water flow (section 4; the scenario's
``[mismatch]``, ``Scenario.input_gains``). A kit run draws every input's gain error from a
seeded generator: a size between :data:`GAIN_ERROR` (half the case study's, and the case study's)
and a sign, each input its own. So the real observations a plugin gets differ from its shadow
ones as they do in a competition, and no plugin can tell the kit by their being equal. The seed
is in the kit's report; ``cloudapc-conformance --seed N`` runs the same plant again.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass

import numpy as np

from cloudapc.model import PlantModel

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


def new_seed() -> int:
    """A fresh seed for a kit run (not predictable by the plugin: from the OS)."""
    return secrets.randbelow(SEED_RANGE)
