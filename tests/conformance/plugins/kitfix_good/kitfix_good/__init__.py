"""Conformance fixture: the well-behaved PI itself; it passes every check of the kit."""

from kitfix_base import GoodPI

from cloudapc.protocol import Controller, hookimpl


@hookimpl
def cloudapc_controller() -> Controller:
    return GoodPI()
