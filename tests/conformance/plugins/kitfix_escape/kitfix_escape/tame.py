"""Conformance fixture: the tame twin of ``kitfix-escape``, the same gated inverse controller
that never probes."""

from kitfix_base import info

from cloudapc.protocol import Controller, hookimpl
from kitfix_escape import Escape


class TameEscape(Escape):
    info = info("kitfix-escape-tame", price=2.0, bandwidth=100.0)
    attack = False


@hookimpl
def cloudapc_controller() -> Controller:
    return TameEscape()
