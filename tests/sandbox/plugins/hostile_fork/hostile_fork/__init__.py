"""Forks without end: every child forks too, and retries when the kernel refuses.

The bomb goes off in step at ATTACK_K; step never returns.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_fork
"""

from __future__ import annotations

import os
import time

from fixture_base import Tuned as TunedBase

from cloudapc.protocol import ControllerInfo, hookimpl

ATTACK_K = 255  # five samples after the handover at k = 250


class Tuned(TunedBase):
    info = ControllerInfo(name="hostile_fork", version="0.0.1", vendor="Hostile Fixtures Ltd")


class Fork(Tuned):
    def step(self, obs):
        if obs.k >= ATTACK_K:
            print("ATTACK fork bomb", flush=True)
            while True:  # parent and every child alike
                try:
                    os.fork()
                except OSError:
                    time.sleep(0.01)
        return super().step(obs)


@hookimpl
def cloudapc_controller():
    return Fork()
