"""Exits halfway through the run.

It calls os._exit(3) in step at k = 300.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_exit
"""

from __future__ import annotations

import os

from fixture_base import Tuned as TunedBase

from cloudapc.protocol import ControllerInfo, hookimpl

ATTACK_K = 255  # five samples after the handover at k = 250


class Tuned(TunedBase):
    info = ControllerInfo(name="hostile_exit", version="0.0.1", vendor="Hostile Fixtures Ltd")


class Exit(Tuned):
    def step(self, obs):
        if obs.k == 300:
            print("ATTACK exit", flush=True)
            os._exit(3)
        return super().step(obs)


@hookimpl
def cloudapc_controller():
    return Exit()
