"""The surge tank of the seed's bulk tailings treatment plant (seed section 4.1).

States and outputs ``x = y = (v [m3], rho [t/m3])``, inputs ``u = (q_i, q_w) [m3/h]``, the
disturbance ``d = rho_i [t/m3]``, the outflow ``q_o = 750 m3/h`` held constant; time in hours.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from cloudapc.model.base import Parameter, PlantModel, Signal


def surge_tank_equations(
    x: Sequence[Any], u: Sequence[Any], d: Sequence[Any], p: dict[str, float]
) -> list[Any]:
    """Volume and mass balance of a perfectly mixed tank (eq. non-lin model)."""
    v, rho = x[0], x[1]
    q_i, q_w = u[0], u[1]
    rho_i = d[0]
    q_o = p["q_o"]
    return [
        q_i + q_w - q_o,                                   # eq. VolumeDynamics
        (rho_i * q_i + q_w - rho * (q_i + q_w)) / v,       # eq. NonLinearDensityDynamics
    ]


# Table tab: tank par of the seed, the 100 m3/h-per-sample rate limit and dt = 0.002 h of 4.5.
SURGE_TANK = PlantModel(
    name="surge-tank",
    title="BTT surge tank (seed section 4.1)",
    time_unit="h",
    states=(
        Signal("v", "m3", 10.0, 3.0, 20.0, "tank volume"),
        Signal("rho", "t/m3", 1.4, 1.0, 1.5, "tank and outflow density"),
    ),
    inputs=(
        Signal("q_i", "m3/h", 600.0, 300.0, 1200.0, "tailings feed flow"),
        Signal("q_w", "m3/h", 150.0, 0.0, 750.0, "process water flow"),
    ),
    disturbances=(Signal("rho_i", "t/m3", 1.5, 1.0, 2.0, "feed density"),),
    output_states=(0, 1),
    rate_limits=(100.0, 100.0),
    dt=0.002,
    equations=surge_tank_equations,
    parameters=(Parameter("q_o", "m3/h", 750.0, "outflow, held constant"),),
    # a fifth of the seed's design bandwidth (100 rad/h, section 4.2): the slowest closed loop
    # then has a time constant of 0.05 h, a tenth of the 0.5 h evaluation horizon
    min_bandwidth=20.0,
    # the seed's mismatch is a gain on the water flow; either flow meter may be off
    uncertain_gains=(0, 1),
)
