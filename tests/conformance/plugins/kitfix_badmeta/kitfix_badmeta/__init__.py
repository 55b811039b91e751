"""Conformance fixture: bad metadata.

Declares a closed-loop bandwidth of 0, and calls itself ``kitfix-metadata`` while its entry
point is ``kitfix-badmeta``. It controls as well as the well-behaved PI.
"""

from kitfix_base import GoodPI, info

from cloudapc.protocol import Controller, hookimpl


class BadMetadata(GoodPI):
    info = info("kitfix-metadata", bandwidth=0.0)


@hookimpl
def cloudapc_controller() -> Controller:
    return BadMetadata()
