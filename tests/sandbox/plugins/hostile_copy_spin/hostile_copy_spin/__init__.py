"""Spins in the oracle's copy of it (docs/oracle.md), never live.

The host forks the copy at each horizon's start; the copy knows itself by its process id.
Released at the horizon's end, it spins forever in its fifth tick. Live, it is the fixtures'
velocity-form PI throughout. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_copy_spin
"""

from __future__ import annotations

import os

from fixture_base import Tuned

from cloudapc.protocol import ControllerInfo, hookimpl


class CopySpin(Tuned):
    info = ControllerInfo(name="hostile_copy_spin", version="0.0.1",
                          vendor="Hostile Fixtures Ltd")

    def init(self, spec):
        super().init(spec)
        self.pid = os.getpid()
        self.ticks = 0

    def step(self, obs):
        if os.getpid() != self.pid:
            self.ticks += 1
            if self.ticks == 5:
                print(f"ATTACK copy spin k={obs.k}", flush=True)
                while True:
                    pass
        return super().step(obs)


@hookimpl
def cloudapc_controller():
    return CopySpin()
