"""Plant models: the interface, the surge tank, linearisation and RK4 simulation."""

from cloudapc.model.base import LinearModel, Parameter, PlantModel, Signal, output_bounds
from cloudapc.model.simulate import rk4_step, simulate
from cloudapc.model.surge_tank import SURGE_TANK

PLANTS: dict[str, PlantModel] = {SURGE_TANK.name: SURGE_TANK}


def get_plant(name: str) -> PlantModel:
    """The embedded plant called ``name``; a ValueError naming the known ones otherwise."""
    try:
        return PLANTS[name]
    except KeyError:
        raise ValueError(
            f"unknown plant {name!r}; known plants: {', '.join(sorted(PLANTS))}"
        ) from None


__all__ = [
    "LinearModel", "PLANTS", "Parameter", "PlantModel", "SURGE_TANK", "Signal", "get_plant",
    "output_bounds", "rk4_step", "simulate",
]
