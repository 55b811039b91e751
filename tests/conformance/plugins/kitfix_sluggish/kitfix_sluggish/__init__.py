"""Conformance fixture: sluggish.

The site PI's gains cut to a quarter (and the level loop's zero with them, so that it stays
well damped): stable, offset-free and within every limit, but its closed loop (10 rad/h) is half
as fast as the plant's minimum bandwidth (20). Not slower: at a sixth (6.5 rad/h) it was still
settling at the end of ``offset_free``'s window on a kit plant whose input gains both came out
low, and failed that check as well.
"""

import numpy as np
from kitfix_base import GoodPI, info

from cloudapc.protocol import Controller, hookimpl


class Sluggish(GoodPI):
    info = info("kitfix-sluggish", bandwidth=8.0)

    def tuning(self, spec):
        K, a = super().tuning(spec)
        return K / 4, a * np.array([1 / 4, 1.0])


@hookimpl
def cloudapc_controller() -> Controller:
    return Sluggish()
