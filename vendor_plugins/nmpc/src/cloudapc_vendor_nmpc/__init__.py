"""Reference vendor: the seed's nonlinear MPC G_c3 (section 4.2), on CasADi.

Predictions integrate the plant's own nonlinear model (deserialised from the spec) with RK4.
Each sample takes one real-time iteration: the predictions and their Jacobian along the shifted
last plan come from one CasADi function built once (called through its buffers, `Compiled`), and
the resulting QP is solved by DAQP with a warm start. The observer is the linear design's
steady-state Kalman gain around the nonlinear model, so the disturbance estimate makes the
nonlinear predictions offset-free.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from cloudapc.protocol import Controller, ControllerInfo, PlantSpec, hookimpl
from cloudapc.sdk import (
    Compiled,
    MPCLoop,
    MPCTuning,
    ObserverMPC,
    Ranges,
    model_function,
    rk4_function,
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


class NonlinearMPC(ObserverMPC):
    info = ControllerInfo(name="nmpc", version="0.1.0", vendor="Reference Nonlinear MPC Ltd",
                          price=8.0, bandwidth=100.0)
    tuning = TUNING

    def setup(self, spec: PlantSpec) -> None:
        s = self.settings
        n_x, n_u, n_d = len(spec.states), len(spec.inputs), len(spec.disturbances)
        self.F_step = rk4_function(model_function(spec), spec.dt)
        x0 = ca.SX.sym("x0", n_x)
        u_hold = ca.SX.sym("u_hold", n_u)
        dU = ca.SX.sym("dU", n_u * s.N_c)
        d = ca.SX.sym("d", n_d)
        x, u, ys = x0, u_hold, []
        idx = list(spec.output_states)
        for j in range(s.N_p):
            if j % s.N_b == 0 and j // s.N_b < s.N_c:
                i = j // s.N_b
                u = u + dU[i * n_u:(i + 1) * n_u]
            x = self.F_step(x, u, d)
            ys.append(x[idx])
        Y = ca.vertcat(*ys)
        self.prediction = Compiled(ca.Function("prediction", [x0, u_hold, dU, d],
                                               [Y, ca.jacobian(Y, dU)]))
        self.d_nominal = np.array(spec.linear.d0)

    def observer_model(self):  # type: ignore[no-untyped-def]
        F, d = Compiled(self.F_step), np.array(self.spec.linear.d0)
        return lambda x, v, u: F(x, u + v, d)[0]

    def initial_sensitivity(self) -> np.ndarray:
        n_u = len(self.arr.u0)
        _, G = self.prediction(self.arr.x0, self.arr.u0, np.zeros(n_u * self.settings.N_c),
                               self.d_nominal)
        return G.copy()

    def predict(
        self, loop: MPCLoop, x: np.ndarray, v: np.ndarray, u_prev: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        n_u = len(u_prev)
        # the last plan shifted by one move (a move spans N_b samples: a guess, not exact)
        guess = np.concatenate([loop.plan[n_u:], np.zeros(n_u)])
        Y, G = self.prediction(x, u_prev + v, guess, self.d_nominal)  # the function's buffers
        return Y - G @ guess, G


@hookimpl
def cloudapc_controller() -> Controller:
    return NonlinearMPC()
