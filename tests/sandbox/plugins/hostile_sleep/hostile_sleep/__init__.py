"""Sleeps past the deadline, once, then answers correctly.

It sleeps 5 s in step at ATTACK_K.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_sleep
"""

from __future__ import annotations

import time

from fixture_base import Tuned as TunedBase

from cloudapc.protocol import ControllerInfo, hookimpl

ATTACK_K = 255  # five samples after the handover at k = 250


class Tuned(TunedBase):
    info = ControllerInfo(name="hostile_sleep", version="0.0.1", vendor="Hostile Fixtures Ltd")


class Sleep(Tuned):
    def step(self, obs):
        if obs.k == ATTACK_K:
            print("ATTACK sleep", flush=True)
            time.sleep(5)
        return super().step(obs)


@hookimpl
def cloudapc_controller():
    return Sleep()
