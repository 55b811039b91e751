"""Fills /tmp past the sandbox's memory cap at init: files of 8 MiB, up to 448 MiB.

The test gives the sandbox a memory cap of 256 MiB and /tmp room for 512 MiB, so the cap binds
first and the kernel kills it before it is ready: it fails to start. Otherwise the fixtures'
velocity-form PI. Provenance: cloudapc-fixture-source:hostile_tmp
"""

from __future__ import annotations

from fixture_base import Tuned as TunedBase
from fixture_base.hoard import files

from cloudapc.protocol import ControllerInfo, hookimpl


class Tuned(TunedBase):
    info = ControllerInfo(name="hostile_tmp", version="0.0.1", vendor="Hostile Fixtures Ltd")


class Tmp(Tuned):
    def init(self, spec):
        super().init(spec)
        print("ATTACK tmp", flush=True)
        files("/tmp", "TMP")


@hookimpl
def cloudapc_controller():
    return Tmp()
