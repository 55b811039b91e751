"""Reference vendor: the seed's linear MPC G_c2 (section 4.2), its QP by DAQP.

Predictions from the discretised linearisation, the input-disturbance estimates of the Kalman
observer added to the inputs (eq. ss_aug), the seed's Q, R, Psi, Q_w and R_n, stated free of the
spec's units. Horizons: see ``docs/controllers.md``.
"""

from __future__ import annotations

import numpy as np

from cloudapc.protocol import Controller, ControllerInfo, PlantSpec, hookimpl
from cloudapc.sdk import (
    MPCLoop,
    MPCTuning,
    ObserverMPC,
    Ranges,
    blocking_matrix,
    linear_prediction,
)

#: The seed's Q, R, Psi and R_n = 1e-5 I, in the units it tuned them in: the surge tank's v
#: spans 17 m3 and rho 0.5 t/m3, q_i 900 and q_w 750 m3/h. The seed gives Q_w = I without units;
#: read in m3/h it makes the observer far slower than the seed reports, and Q_w = 30 I meets the
#: seed's own design goal (a density response like G_c1's, largest moves near its 38.7 and
#: 46.3 m3/h; docs/controllers.md). Converted to the spec's units at init, so the controller is
#: the same on a scaled spec (docs/scaling.md).
TUNING = MPCTuning(N_p=30, N_c=5, N_b=6, Q=(1e-3, 1.0), R=(0.5e-7, 0.5e-7), Psi=(1e7, 1e7),
                   Q_w=(30.0, 30.0), R_n=(1e-5, 1e-5),
                   ranges=Ranges(outputs=(17.0, 0.5), inputs=(900.0, 750.0)))


class LinearMPC(ObserverMPC):
    info = ControllerInfo(name="lmpc", version="0.1.0", vendor="Reference Linear MPC Ltd",
                          price=5.0, bandwidth=100.0)
    tuning = TUNING

    def setup(self, spec: PlantSpec) -> None:
        s = self.settings
        n_u = self.Gamma.shape[1]
        self.F, H = linear_prediction(self.Phi, self.Gamma, self.arr.C, s.N_p)
        self.G = H @ blocking_matrix(s.N_p, s.N_c, s.N_b, n_u)
        self.H_hold = H @ np.tile(np.eye(n_u), (s.N_p, 1))   # response to a held input
        self.y0_stack = np.tile(self.y0, s.N_p)

    def initial_sensitivity(self) -> np.ndarray:
        return self.G

    def predict(
        self, loop: MPCLoop, x: np.ndarray, v: np.ndarray, u_prev: np.ndarray
    ) -> tuple[np.ndarray, None]:
        y_free = (self.y0_stack + self.F @ (x - self.arr.x0)
                  + self.H_hold @ (u_prev - self.arr.u0 + v))
        return y_free, None


@hookimpl
def cloudapc_controller() -> Controller:
    return LinearMPC()
