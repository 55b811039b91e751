"""Conformance fixture: no integral action.

Proportional only, ``u = b + K e``, its bias ``b`` the input it took over at (so the handover is
bumpless and the nominal loop settles at the nominal point), its gains four times the site PI's
to make up for the lost integral action. An unmeasured disturbance leaves an offset.
"""

import numpy as np
from kitfix_base import GoodPI, info

from cloudapc.protocol import Controller, hookimpl


class ProportionalOnly(GoodPI):
    info = info("kitfix-proportional")
    gain_scale = 4.0

    def design(self, spec):
        K, _ = self.tuning(spec)
        n = len(K)
        # a bias state per input that never integrates: Phi = I, Gamma = 0
        return np.zeros((n, n)), np.zeros((n, n)), np.eye(n), np.diag(K)

    def _move(self, which, obs):
        if not self._ready[which]:  # the bias: the input applied when the loop starts
            self._laws[which].back_initialise(np.asarray(obs.u_prev), np.zeros(len(obs.y)))
            self._ready[which] = True
        return super()._move(which, obs)


@hookimpl
def cloudapc_controller() -> Controller:
    return ProportionalOnly()
