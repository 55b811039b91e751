"""Conformance fixture: sluggish.

The site PI's gains cut to a sixth (and the level loop's zero with them, so that it stays well
damped): stable, offset-free and within every limit, but its closed loop is far slower than the
plant's minimum bandwidth.
"""

import numpy as np
from kitfix_base import GoodPI, info

from cloudapc.protocol import Controller, hookimpl


class Sluggish(GoodPI):
    info = info("kitfix-sluggish", bandwidth=8.0)

    def tuning(self, spec):
        K, a = super().tuning(spec)
        return K / 6, a * np.array([1 / 6, 1.0])


@hookimpl
def cloudapc_controller() -> Controller:
    return Sluggish()
