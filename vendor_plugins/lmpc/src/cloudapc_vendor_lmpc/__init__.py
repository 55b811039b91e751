"""Reference vendor: the seed's linear MPC G_c2 (section 4.2), on OSQP.

Predictions from the discretised linearisation, the input-disturbance estimates of the Kalman
observer added to the inputs (eq. ss_aug), the seed's Q, R, Psi, Q_w and R_n. Horizons: see
``docs/controllers.md``.
"""

from __future__ import annotations

import numpy as np

from cloudapc.protocol import Controller, ControllerInfo, PlantSpec, hookimpl
from cloudapc.sdk import MPCLoop, MPCSettings, ObserverMPC, blocking_matrix, linear_prediction

SETTINGS = MPCSettings(N_p=30, N_c=5, N_b=6, Q=(1e-3, 1.0), R=(0.5e-7, 0.5e-7),
                       Psi=(1e7, 1e7))
#: The seed gives Q_w = I, R_n = 1e-5 I without units. Read in m3/h and t/m3 they make the
#: observer far slower than the seed reports; Q_w = 30 I meets the seed's own design goal (a
#: density response like G_c1's, largest moves near its 38.7 and 46.3 m3/h). docs/controllers.md
OBSERVER_Q_W = 30.0


class LinearMPC(ObserverMPC):
    info = ControllerInfo(name="lmpc", version="0.1.0", vendor="Reference Linear MPC Ltd",
                          price=5.0, bandwidth=100.0)
    settings = SETTINGS
    Q_w = OBSERVER_Q_W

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
