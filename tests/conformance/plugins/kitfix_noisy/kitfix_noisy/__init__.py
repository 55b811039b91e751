"""Conformance fixture: non-deterministic.

Adds a little noise from an unseeded generator to every move (then clamps it to the bounds and
rate limits again), so two instances given the same inputs answer differently.
"""

import numpy as np
from kitfix_base import GoodPI, info

from cloudapc.protocol import Controller, hookimpl
from cloudapc.sdk import clamp_move

NOISE = 1e-2  # m3/h: far below anything the control-quality checks can see


class Noisy(GoodPI):
    info = info("kitfix-noisy")

    def init(self, spec):
        super().init(spec)
        self.rng = np.random.default_rng()  # seeded from the OS: the bug

    def _move(self, which, obs):
        u = np.asarray(super()._move(which, obs)) + self.rng.normal(0.0, NOISE, len(obs.u_prev))
        a = self.arr
        u, _ = clamp_move(u, np.asarray(obs.u_prev), a.u_min, a.u_max, a.du_max)
        return u.tolist()


@hookimpl
def cloudapc_controller() -> Controller:
    return Noisy()
