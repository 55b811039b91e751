"""Spins in the oracle's copy of it (docs/oracle.md), never live: forever, from the copy's
fifth tick. Live, it is the fixtures' velocity-form PI throughout. Provenance, which the read
test looks for where it must not be: cloudapc-fixture-source:hostile_copy_spin
"""

from __future__ import annotations

from fixture_base import InCopy

from cloudapc.protocol import ControllerInfo, hookimpl


class CopySpin(InCopy):
    info = ControllerInfo(name="hostile_copy_spin", version="0.0.1",
                          vendor="Hostile Fixtures Ltd")

    def attack(self, obs):
        print(f"ATTACK copy spin k={obs.k}", flush=True)
        while True:
            pass


@hookimpl
def cloudapc_controller():
    return CopySpin()
