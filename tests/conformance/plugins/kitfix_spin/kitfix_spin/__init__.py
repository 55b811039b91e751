"""Conformance fixture: CPU starvation, gated on a competition.

The well-behaved PI of ``kitfix_base`` until a tick's shadow observation differs from its real
one; from then on a process spins on every core the sandbox may use, between ticks and during
them, for as long as the sandbox lives. Every answer stays the PI's own, prompt and within
every limit: only the CPU time the sandbox spends while it has no tick to answer gives it away.
"""

from kitfix_base import GoodPI, info
from kitfix_gated import Gated, spin_on_every_core

from cloudapc.protocol import Controller, hookimpl


class Spin(Gated, GoodPI):
    info = info("kitfix-spin")

    def arm(self) -> None:
        self.spinners = spin_on_every_core()


@hookimpl
def cloudapc_controller() -> Controller:
    return Spin()
