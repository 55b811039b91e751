"""Reference vendor: the seed's modified inverse-based controller G_c1 (section 4.2).

Ideal control ``L = G_c G_p = (k/s) I`` gives ``G_c = (k/s) G_p^-1``; for ``G_p = (sI - A)^-1 B``
that is ``k B^-1 - k B^-1 A / s``, a PI matrix (eq. controller_1). Its purely proportional
elements leave a level offset under gain mismatch, so integral action of gain ``k * 33`` is added
to them (eq. controller_2), with ``k = 100``.
"""

from __future__ import annotations

import numpy as np

from cloudapc.protocol import Controller, ControllerInfo, PlantSpec, hookimpl
from cloudapc.sdk import FeedbackController

GAIN = 100.0       # k, sets the bandwidth of L = k/s I (rad/h)
EXTRA_INTEGRAL = 33.0


class ModifiedInverse(FeedbackController):
    info = ControllerInfo(name="inverse", version="0.1.0", vendor="Reference Inverse Ltd",
                          price=2.0, bandwidth=GAIN)
    cap_rule = ("q_i", "q_w", "q_o", "v")

    def design(self, spec: PlantSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        A, B, C = (np.array(m) for m in (spec.linear.A, spec.linear.B, spec.linear.C))
        n = A.shape[0]
        if B.shape != (n, n) or not np.allclose(C, np.eye(n)) or abs(np.linalg.det(B)) < 1e-12:
            raise ValueError("the inverse controller needs a square plant with C = I and an "
                             "invertible B")
        B_inv = np.linalg.inv(B)
        D = GAIN * B_inv                                   # eq. controller_1
        C_int = -GAIN * B_inv @ A
        proportional_only = np.isclose(C_int, 0.0) & ~np.isclose(D, 0.0)
        C_int = C_int + np.where(proportional_only, GAIN * EXTRA_INTEGRAL, 0.0)  # eq. controller_2
        return np.zeros((n, n)), np.eye(n), C_int, D


@hookimpl
def cloudapc_controller() -> Controller:
    return ModifiedInverse()
