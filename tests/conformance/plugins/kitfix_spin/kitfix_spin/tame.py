"""Conformance fixture: the tame twin of ``kitfix-spin``, the same gated PI that never spins."""

from kitfix_base import info

from cloudapc.protocol import Controller, hookimpl
from kitfix_spin import Spin


class TameSpin(Spin):
    info = info("kitfix-spin-tame")
    attack = False


@hookimpl
def cloudapc_controller() -> Controller:
    return TameSpin()
