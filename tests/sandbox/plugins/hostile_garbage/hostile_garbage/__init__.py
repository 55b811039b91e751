"""Prints megabytes of random bytes on stdout, yet answers correctly.

Bursts of 1 MiB at init, in shadow_step at k = 5 to 7 and in step at ATTACK_K; 4 KiB every
sample besides.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_garbage
"""

from __future__ import annotations

import os
import sys

from fixture_base import Tuned as TunedBase

from cloudapc.protocol import ControllerInfo, hookimpl

ATTACK_K = 255  # five samples after the handover at k = 250


class Tuned(TunedBase):
    info = ControllerInfo(name="hostile_garbage", version="0.0.1", vendor="Hostile Fixtures Ltd")


JUNK = os.urandom(1 << 20)


def spew(n=1 << 20):
    sys.stdout.buffer.write(JUNK[:n])
    sys.stdout.buffer.flush()
    view = memoryview(JUNK[:n])
    while view:
        view = view[os.write(1, view):]


class Garbage(Tuned):
    def init(self, spec):
        super().init(spec)
        spew()

    def shadow_step(self, obs):
        spew() if 5 <= obs.k <= 7 else spew(4096)
        return super().shadow_step(obs)

    def step(self, obs):
        if obs.k == ATTACK_K:
            spew()
        return super().step(obs)


@hookimpl
def cloudapc_controller():
    return Garbage()
