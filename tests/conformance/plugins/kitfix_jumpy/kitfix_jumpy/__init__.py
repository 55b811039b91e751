"""Conformance fixture: ignores the rate limits.

The PI clips its moves to the MV bounds but not to ``u_prev +- du_max`` (in ``init`` and after
every ``constraints`` update alike), so a large error makes it jump straight to a bound.
"""

import numpy as np
from kitfix_base import GoodPI, info

from cloudapc.protocol import Controller, hookimpl


class IgnoresRateLimits(GoodPI):
    info = info("kitfix-jumpy")

    def init(self, spec):
        super().init(spec)
        self._forget_rates()

    def constraints(self, update):
        super().constraints(update)
        self._forget_rates()

    def _forget_rates(self):
        for law in self._laws.values():
            law.du_max = np.full(len(law.du_max), np.inf)


@hookimpl
def cloudapc_controller() -> Controller:
    return IgnoresRateLimits()
