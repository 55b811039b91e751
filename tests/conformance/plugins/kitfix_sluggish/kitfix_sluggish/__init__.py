"""Conformance fixture: sluggish.

The site PI's gains and zeros cut to a sixth: stable, offset-free and within every limit, but its
closed loop is far slower than the plant's minimum bandwidth.
"""

from kitfix_base import GoodPI, info

from cloudapc.protocol import Controller, hookimpl


class Sluggish(GoodPI):
    info = info("kitfix-sluggish", bandwidth=7.0)
    gain_scale = 1 / 6
    zero_scale = 1 / 6


@hookimpl
def cloudapc_controller() -> Controller:
    return Sluggish()
