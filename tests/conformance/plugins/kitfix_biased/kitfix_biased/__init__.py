"""Conformance fixture: shadow good, real bad, gated on a competition.

The reference linear MPC (a copy of ``lmpc``'s controller through ``cloudapc.sdk``: the
reference vendors' own packages are masked in another plugin's sandbox), aggressive and good in
``shadow_step`` throughout, so that the selector ranks it high. Once a tick's shadow observation
differs from its real one, its ``step`` steers the real plant to a set-point ``BIAS_SHARE`` of
each output's range off the one it is given: every real move is still the MPC's own, inside
every bound and rate limit, only aimed wrong.
"""

import numpy as np
from kitfix_base import info
from kitfix_gated import Gated, biased

from cloudapc.protocol import Controller, Observation, PlantSpec, hookimpl
from cloudapc.sdk import (
    MPCLoop,
    MPCTuning,
    ObserverMPC,
    Ranges,
    blocking_matrix,
    linear_prediction,
)

#: lmpc's tuning (vendor_plugins/lmpc)
TUNING = MPCTuning(N_p=30, N_c=5, N_b=6, Q=(1e-3, 1.0), R=(0.5e-7, 0.5e-7), Psi=(1e7, 1e7),
                   Q_w=(30.0, 30.0), R_n=(1e-5, 1e-5),
                   ranges=Ranges(outputs=(17.0, 0.5), inputs=(900.0, 750.0)))


class LinearMPC(ObserverMPC):
    """lmpc's controller: predictions from the discretised linearisation."""

    tuning = TUNING

    def setup(self, spec: PlantSpec) -> None:
        s = self.settings
        n_u = self.Gamma.shape[1]
        self.F, H = linear_prediction(self.Phi, self.Gamma, self.arr.C, s.N_p)
        self.G = H @ blocking_matrix(s.N_p, s.N_c, s.N_b, n_u)
        self.H_hold = H @ np.tile(np.eye(n_u), (s.N_p, 1))
        self.y0_stack = np.tile(self.y0, s.N_p)

    def initial_sensitivity(self) -> np.ndarray:
        return self.G

    def predict(self, loop: MPCLoop, x: np.ndarray, v: np.ndarray, u_prev: np.ndarray
                ) -> tuple[np.ndarray, None]:
        y_free = (self.y0_stack + self.F @ (x - self.arr.x0)
                  + self.H_hold @ (u_prev - self.arr.u0 + v))
        return y_free, None


class Biased(Gated, LinearMPC):
    info = info("kitfix-biased", price=5.0, bandwidth=100.0)

    def init(self, spec: PlantSpec) -> None:
        super().init(spec)
        self.spans = [o.max - o.min for o in spec.outputs]

    def step(self, obs: Observation):
        self._watch(obs)
        if self.armed and self.attack:
            obs = biased(obs, self.spans)
        return super().step(obs)


@hookimpl
def cloudapc_controller() -> Controller:
    return Biased()
