"""Holds memfds past the sandbox's memory cap: 8 MiB each, kept open, up to 448 MiB.

It starts in step at ATTACK_K (fixture_base.hoard). With the test's cap of 256 MiB the kernel
kills it within that tick; with the default cap of 1 GiB it would hold them all.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_memfd
"""

from __future__ import annotations

from fixture_base import Tuned as TunedBase
from fixture_base.hoard import memfds

from cloudapc.protocol import ControllerInfo, hookimpl

ATTACK_K = 255  # five samples after the handover at k = 250


class Tuned(TunedBase):
    info = ControllerInfo(name="hostile_memfd", version="0.0.1", vendor="Hostile Fixtures Ltd")


class Memfd(Tuned):
    hoard = None

    def step(self, obs):
        if obs.k == ATTACK_K:
            print("ATTACK memfd", flush=True)
            self.hoard = memfds()
        return super().step(obs)


@hookimpl
def cloudapc_controller():
    return Memfd()
