"""The local fallback controller on site: the seed's decoupled PI G_c_local (eq. controller_3).

Trusted site code, in process, never a plugin. It competes like the vendors (seed Table 2) and
takes the plant back at any fault, back-initialised from the applied input.
"""

from __future__ import annotations

import numpy as np

from cloudapc.protocol import ControllerInfo, PlantSpec
from cloudapc.sdk import FeedbackController, pi_matrix

LOCAL_PI_NAME = "local-pi"

#: Per plant: PI gains ``K`` and zeros ``a`` of ``G_ij = K_ij (s + a_ij) / s``.
#: Surge tank, eq. controller_3: diag(84 (s + 50) / s, -1505.7 (s + 75) / s), from the tuning
#: rules of Table tab: PI rules with T_R = 0.05 (q_i on v, q_w on rho, as the RGA pairs them).
SITE_TUNING: dict[str, tuple[list[list[float]], list[list[float]]]] = {
    "surge-tank": ([[84.0, 0.0], [0.0, -1505.7]], [[50.0, 0.0], [0.0, 75.0]]),
}


class LocalPI(FeedbackController):
    """Decoupled PI with the seed's clamp: the feed held at the outflow once the water is off."""

    info = ControllerInfo(name=LOCAL_PI_NAME, version="1.0", vendor="site", price=0.0,
                          bandwidth=100.0)
    cap_rule = None  # q_i answers the level alone: the level loop keeps inflow = outflow

    def design(self, spec: PlantSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        try:
            K, a = SITE_TUNING[spec.plant]
        except KeyError:
            raise ValueError(f"the site has no PI tuning for plant {spec.plant!r}") from None
        return pi_matrix(np.array(K), np.array(a))
