"""Exits in the oracle's copy of it (docs/oracle.md), never live: os._exit(3) at the copy's
fifth tick. Live, it is the fixtures' velocity-form PI throughout. Provenance, which the read
test looks for where it must not be: cloudapc-fixture-source:hostile_copy_exit
"""

from __future__ import annotations

import os

from fixture_base import InCopy

from cloudapc.protocol import ControllerInfo, hookimpl


class CopyExit(InCopy):
    info = ControllerInfo(name="hostile_copy_exit", version="0.0.1",
                          vendor="Hostile Fixtures Ltd")

    def attack(self, obs):
        print(f"ATTACK copy exit k={obs.k}", flush=True)
        os._exit(3)


@hookimpl
def cloudapc_controller():
    return CopyExit()
