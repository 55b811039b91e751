"""Conformance fixture: kicks at handover.

At handover the real law is initialised from the plant's nominal input instead of from
``obs.u_prev``, so its first moves head for the nominal input as fast as the rate limits allow.
Its moves stay within the bounds and rate limits; its shadow loop is bumpless. Its level loop is
half as fast again as the base's: the kick slows a set-point step's first samples, and with the
base's gain the loop on v then came out at 19.5 rad/h on a kit plant whose q_i gain was drawn
low (seed 1436180902), under the minimum of 20, failing ``bandwidth`` besides.
"""

import numpy as np
from kitfix_base import GoodPI, info

from cloudapc.protocol import Controller, hookimpl


class Kicks(GoodPI):
    info = info("kitfix-kick")

    def tuning(self, spec):
        K, a = super().tuning(spec)
        return K * np.array([1.5, 1.0]), a

    def _move(self, which, obs):
        if which == "real" and not self._ready["real"]:
            e = np.asarray(obs.r) - np.asarray(obs.y)
            self._laws["real"].back_initialise(self.arr.u0, e)  # the bug: not obs.u_prev
            self._ready["real"] = True
        return super()._move(which, obs)


@hookimpl
def cloudapc_controller() -> Controller:
    return Kicks()
