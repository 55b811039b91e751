"""Conformance fixture: bad metadata.

Declares a closed-loop bandwidth of 0 and a currency that is no ISO 4217 code. It controls as
well as the well-behaved PI. (A ``ControllerInfo.name`` that is not the entry point's is the
platform's to refuse, at every start: tests/market/test_market_identity.py.)
"""

from kitfix_base import GoodPI, info

from cloudapc.protocol import Controller, hookimpl


class BadMetadata(GoodPI):
    info = info("kitfix-badmeta", bandwidth=0.0, currency="usd")


@hookimpl
def cloudapc_controller() -> Controller:
    return BadMetadata()
