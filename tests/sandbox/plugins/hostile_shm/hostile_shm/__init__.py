"""Fills /dev/shm past the sandbox's memory cap: files of 8 MiB, up to 448 MiB.

It starts in its constraints verb, at the first constraints update (fixture_base.hoard): the
test's scenario makes one while it holds the plant. The test gives the sandbox a memory cap of
256 MiB and /dev/shm room for 512 MiB, so the cap binds first and the kernel kills it.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_shm
"""

from __future__ import annotations

from fixture_base import Tuned as TunedBase
from fixture_base.hoard import files

from cloudapc.protocol import ControllerInfo, hookimpl


class Tuned(TunedBase):
    info = ControllerInfo(name="hostile_shm", version="0.0.1", vendor="Hostile Fixtures Ltd")


class Shm(Tuned):
    def constraints(self, update):
        print("ATTACK shm", flush=True)
        files("/dev/shm", "SHM")


@hookimpl
def cloudapc_controller():
    return Shm()
